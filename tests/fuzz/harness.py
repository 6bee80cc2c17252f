"""Send the payloads of :mod:`tests.fuzz.payloads` to a running cell from this process and account for
every one of them: what each receiving service counted (``rejected_by_reason`` from its status), what
the bridge accepted, whether anything moved, died or changed mode; then one episode.

Pacing: a service's subscription is a ring channel (64 samples, 4 for robot/state, 8 and 4 for
sim/truth): a sender that outruns the service loses samples silently. Puts go out in batches of a
quarter of the smallest channel of the key's receivers, and the next batch waits until every receiver
has counted the rejections of the last one (its status); queries go out 8 at a time and wait for their
replies. What did not arrive shows up as a difference between the expected and the observed counts.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import zenoh

from schemas import codec
from schemas.errors import DecodeError
from schemas.keys import SERVICES
from schemas.messages import RobotState, ServiceStatus, SkillInvokeReply, SkillSelection, StatusQuery
from selfvla.bus_client import CellUnreachable, query
from tests.fuzz import payloads as P

# Joint speed (rad/s) below which the arm counts as at rest (selfvla chaos uses 0.01 for "at rest").
REST_RAD_S = 1e-3
QUERY_WINDOW = 8
SETTLE_S = 0.3  # longer than the bridge's future_epoch_hold_s (0.2 s): held commands are judged by then


class MotionWatch:
    """The bridge's robot/state, seen from this process: fastest joint speed, TCP drift, motion states."""

    def __init__(self, session: zenoh.Session, key: str):
        self.max_speed = 0.0
        self.states = 0
        self.motions: Counter = Counter()
        self.first_tcp: list[float] | None = None
        self.max_drift_m = 0.0
        self.bad = 0
        self.recording = True
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        if not self.recording:
            return
        try:
            state = codec.decode(sample.payload.to_bytes(), RobotState)
        except DecodeError:
            self.bad += 1
            return
        self.states += 1
        self.max_speed = max(self.max_speed, max(abs(v) for v in state.joint_velocities))
        self.motions[state.motion] += 1
        if self.first_tcp is None:
            self.first_tcp = state.tcp_pose
        self.max_drift_m = max(self.max_drift_m, math.dist(self.first_tcp[:3], state.tcp_pose[:3]))

    def close(self) -> None:
        self._sub.undeclare()


def service_status(session: zenoh.Session, cell, name: str, timeout_s: float = 5.0) -> ServiceStatus:
    return query(session, cell.keys.service_status(name), StatusQuery(), ServiceStatus, timeout_s)


def snapshot(session: zenoh.Session, cell, names=SERVICES) -> dict[str, ServiceStatus | None]:
    out: dict[str, ServiceStatus | None] = {}
    for name in names:
        try:
            out[name] = service_status(session, cell, name)
        except CellUnreachable:
            out[name] = None
    return out


def _delta(after: ServiceStatus | None, before: ServiceStatus | None) -> dict[str, int]:
    if after is None or before is None:
        return {}
    d = Counter(after.rejected_by_reason)
    d.subtract(before.rejected_by_reason)
    return {k: v for k, v in sorted(d.items()) if v}


@dataclass
class TargetResult:
    name: str
    key: str
    receivers: list[str]
    generated: int = 0
    sent: int = 0
    withheld: int = 0  # payloads that crash codec.decode: not sent unless asked (a known bug)
    families: Counter = field(default_factory=Counter)
    outcomes: Counter = field(default_factory=Counter)
    expected: dict[str, dict[str, int]] = field(default_factory=dict)
    observed: dict[str, dict[str, int]] = field(default_factory=dict)
    not_subscribed: list[str] = field(default_factory=list)  # conditional receivers not listening now
    dropped: dict[str, int] = field(default_factory=dict)  # lost in a small ring channel (SMALL_RING)
    accepted: int = 0  # the bridge's accepted counter, over this target
    accepted_expected: int = 0
    replies: Counter = field(default_factory=Counter)
    reply_mismatches: list[str] = field(default_factory=list)
    lagging_batches: int = 0
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> dict[str, Any]:
        out = {"key": self.key, "receivers": self.receivers, "generated": self.generated, "sent": self.sent,
               "withheld_crashers": self.withheld, "outcomes": dict(sorted(self.outcomes.items())),
               "expected": self.expected, "observed": self.observed, "seconds": round(self.seconds, 1),
               "ok": not self.problems}
        if self.not_subscribed:
            out["not_subscribed"] = self.not_subscribed
        if self.dropped:
            out["dropped_in_ring"] = self.dropped
        if self.accepted or self.accepted_expected:
            out["bridge_accepted"] = {"expected": self.accepted_expected, "observed": self.accepted}
        if self.replies:
            out["replies"] = dict(self.replies)
        if self.lagging_batches:
            out["lagging_batches"] = self.lagging_batches
        if self.problems:
            out["problems"] = self.problems
        return out


def _wait_rejected(session, cell, want: dict[str, int], timeout_s: float) -> dict[str, int]:
    """Wait until each named service's rejected count reaches ``want``; returns the services (with their
    count) that had not on timeout: a sample lost in a ring channel never arrives, and the next batch
    waits from where the count is, not for the lost one (the final accounting shows it)."""
    deadline = time.monotonic() + timeout_s
    pending = dict(want)
    seen: dict[str, int] = {}
    while pending:
        for name in list(pending):
            try:
                seen[name] = service_status(session, cell, name, timeout_s=2.0).rejected
            except CellUnreachable:
                continue
            if seen[name] >= pending[name]:
                del pending[name]
        if not pending or time.monotonic() > deadline:
            break
        time.sleep(0.002)
    return {name: seen.get(name, want[name]) for name in pending}


def _check_reply(target: P.Target, payload: P.Payload, replies: list, result: TargetResult) -> None:
    if not replies:
        result.replies["none"] += 1
        result.reply_mismatches.append(f"no reply to a {payload.family} payload ({payload.outcome})")
        return
    reply = replies[0]
    if reply.ok is None:
        result.replies["error"] += 1
        if not payload.rejected or payload.outcome == "refused":
            result.reply_mismatches.append(f"error reply to a {payload.family} payload expected {payload.outcome}: "
                                           f"{reply.err.payload.to_string()[:120]}")
        return
    result.replies["ok"] += 1
    data = reply.ok.payload.to_bytes()
    if payload.outcome == "refused":
        answer = codec.decode(data, SkillInvokeReply)
        if answer.accepted:
            result.reply_mismatches.append(f"skills/invoke ACCEPTED a {payload.family} payload: {payload.data.hex()}")
    elif payload.outcome == P.ANSWERED:
        codec.decode(data, SkillSelection)
    else:
        result.reply_mismatches.append(f"ok reply to a {payload.family} payload expected {payload.outcome}")


def fuzz_target(session, cell, target: P.Target, count: int, seed: int, ctx: P.Context, *,
                oversized_count: int = 0, send_crashers: bool = False, progress=None) -> TargetResult:
    key = target.key(cell.keys)
    result = TargetResult(target.name, key, list(target.receivers))
    start = time.monotonic()
    before = snapshot(session, cell)
    listening = [r for r in target.conditional if before[r] is not None and _listens(target, before[r])]
    waits = [r for r in target.receivers if r not in target.conditional or r in listening]
    want = {r: before[r].rejected for r in waits if before[r] is not None}
    rejected_sent = 0
    payloads = P.stream(target, count, seed, ctx, oversized_count)
    if target.kind == "put":
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        batch = max(1, target.capacity // 4)
    else:
        publisher, batch = None, QUERY_WINDOW
    try:
        done = False
        while not done:
            chunk = []
            for payload in payloads:
                chunk.append(payload)
                if len(chunk) == batch:
                    break
            done = len(chunk) < batch
            to_send = []
            for payload in chunk:
                result.generated += 1
                result.families[payload.family] += 1
                if payload.crashes and not send_crashers:
                    result.withheld += 1
                    continue
                result.outcomes[payload.outcome] += 1
                to_send.append(payload)
            if publisher is not None:
                for payload in to_send:
                    publisher.put(payload.data)
            else:
                handles = [(p, session.get(key, payload=p.data, timeout=10.0)) for p in to_send]
                for payload, handle in handles:
                    _check_reply(target, payload, list(handle), result)
            result.sent += len(to_send)
            n_rejected = sum(p.rejected and not p.deferred for p in to_send)  # held ones are judged later
            rejected_sent += n_rejected
            if progress is not None:
                progress.update(len(chunk))
            if n_rejected and waits:
                want = {r: w + n_rejected for r, w in want.items()}
                short = _wait_rejected(session, cell, want, timeout_s=3.0)
                if short:
                    result.lagging_batches += 1
                    want.update(short)
            elif publisher is not None:
                time.sleep(0.002)
    finally:
        if publisher is not None:
            publisher.undeclare()
    time.sleep(SETTLE_S)
    _wait_rejected(session, cell, want, timeout_s=10.0)
    after = snapshot(session, cell)
    _account(target, result, before, after, listening)
    result.seconds = time.monotonic() - start
    return result


def _listens(target: P.Target, status: ServiceStatus) -> bool:
    """Whether a conditional receiver (a policy, the skill engine) subscribes to the target's key now."""
    if target.row.name == "robot_obs":
        return bool(status.extra.get("in_control"))
    if target.row.name == "robot_state":
        return bool(status.extra.get("follows_state"))
    return status.extra.get("backend") == "scripted"  # sim_truth: the scripted operator needs it


# Channels this small hold only the newest samples by design (robot/state, sim/truth): a sample of ours
# can be pushed out by the bridge's own stream while a loaded service loop is descheduled. Such a
# shortfall is reported as dropped, not failed; a loss on a 64-sample channel, or any excess, fails.
SMALL_RING = 8


def _account(target: P.Target, result: TargetResult, before: dict, after: dict, listening: list[str]) -> None:
    expected_kinds = {k: n for k, n in sorted(result.outcomes.items())
                      if k not in P.NOT_REJECTED and not k.startswith(P.CRASH)}
    crashers_sent = sum(n for p, n in result.outcomes.items() if p.startswith(P.CRASH))
    for name in SERVICES:
        if before[name] is None or after[name] is None:
            result.problems.append(f"{name} did not answer its status query")
            continue
        observed = _delta(after[name], before[name])
        result.observed[name] = observed
        want = expected_kinds if name in target.receivers else {}
        if name in target.conditional and name not in listening:
            result.not_subscribed.append(name)
            want = {}
        result.expected[name] = want
        short = {k: n - observed.get(k, 0) for k, n in want.items() if observed.get(k, 0) < n}
        excess = {k: n - want.get(k, 0) for k, n in observed.items() if n > want.get(k, 0)}
        if crashers_sent or observed == want:
            continue
        if not excess and target.capacity <= SMALL_RING:
            result.dropped[name] = sum(short.values())
        else:
            result.problems.append(f"{name}: counted {observed}, expected {want}")
        if after[name].uptime_s < before[name].uptime_s:
            result.problems.append(f"{name} restarted (uptime {before[name].uptime_s:.0f} -> "
                                   f"{after[name].uptime_s:.0f} s)")
    bridge_b, bridge_a = before["robot_bridge"], after["robot_bridge"]
    if bridge_b is not None and bridge_a is not None:
        result.accepted = bridge_a.extra.get("accepted", 0) - bridge_b.extra.get("accepted", 0)
        result.accepted_expected = result.outcomes.get(P.ACCEPTED, 0) if "robot_bridge" in target.receivers else 0
        if result.accepted != result.accepted_expected:
            result.problems.append(f"bridge accepted {result.accepted} commands, expected {result.accepted_expected}")
        for field_ in ("mode", "epoch", "controller"):
            if bridge_a.extra.get(field_) != bridge_b.extra.get(field_):
                result.problems.append(f"bridge {field_} changed: {bridge_b.extra.get(field_)} -> "
                                       f"{bridge_a.extra.get(field_)}")
    sup_b, sup_a = before["supervisor"], after["supervisor"]
    if sup_b is not None and sup_a is not None:
        for field_ in ("mode", "epoch"):
            if sup_a.extra.get(field_) != sup_b.extra.get(field_):
                result.problems.append(f"supervisor {field_} changed: {sup_b.extra.get(field_)} -> "
                                       f"{sup_a.extra.get(field_)}")
    if result.reply_mismatches:
        result.problems += result.reply_mismatches[:5]
    for name, st in after.items():
        if st is not None and st.rejected_by_reason.get("handler_error", 0) > (
                before[name].rejected_by_reason.get("handler_error", 0) if before[name] else 0):
            result.problems.append(f"{name}: handler_error: {st.last_error}")


def run_fuzz(procs, cell, session, *, payloads: int, seed: int, names: list[str] | None = None,
             oversized_count: int = 0, send_crashers: bool = False, episode: bool = True,
             progress: bool = False, episode_task: str = "ram") -> dict[str, Any]:
    """Fuzz ``names`` (default: every target) on a running idle cell, then run one episode."""
    from selfvla.ctl import start_episode, wait_for_report

    chosen = P.targets() if not names else [P.target(n) for n in names]
    failures: list[str] = []
    pids_before = procs.service_pids()
    start = snapshot(session, cell)
    if any(s is None for s in start.values()):
        raise RuntimeError(f"services not answering before the fuzz: {[n for n, s in start.items() if s is None]}")
    sup = start["supervisor"].extra
    if sup.get("mode") != "idle":
        raise RuntimeError(f"the cell must be idle to fuzz, it is in mode {sup.get('mode')}")
    ctx = P.Context(epoch=int(sup["epoch"]))
    # Before the bridge has applied the supervisor's first announcement its epoch is -1, and a "stale"
    # forged announcement at the supervisor's epoch would be newer to it: wait until it follows.
    deadline = time.monotonic() + 30.0
    while (bridge_epoch := service_status(session, cell, "robot_bridge").extra.get("epoch")) != ctx.epoch:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the bridge is at epoch {bridge_epoch}, the supervisor at {ctx.epoch}")
        time.sleep(0.1)
    start = snapshot(session, cell)
    watch = MotionWatch(session, cell.keys.robot_state)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=payloads * len(chosen), unit="payload", mininterval=1.0)
    results = {}
    t0 = time.monotonic()
    try:
        for target in chosen:
            if bar is not None:
                bar.set_description(target.name)
            res = fuzz_target(session, cell, target, payloads, seed, ctx, oversized_count=oversized_count,
                              send_crashers=send_crashers, progress=bar)
            results[target.name] = res
            failures += [f"{target.name}: {p}" for p in res.problems]
    finally:
        if bar is not None:
            bar.close()
    fuzz_s = time.monotonic() - t0
    time.sleep(0.5)
    watch.recording = False
    end = snapshot(session, cell)
    pids_after = procs.service_pids()
    restarted = sorted(n for n in pids_before if pids_after.get(n) != pids_before[n])
    if restarted:
        failures.append(f"processes died or were restarted: {restarted}")
    if watch.states == 0:
        failures.append("no robot state seen during the fuzz")
    if watch.max_speed >= REST_RAD_S:
        failures.append(f"the arm moved: joint speed up to {watch.max_speed:.4f} rad/s")
    if set(watch.motions) - {"idle"}:
        failures.append(f"bridge motion states other than idle: {dict(watch.motions)}")
    rejected_total = {n: _delta(end[n], start[n]) for n in SERVICES}
    handler_errors = {n: d["handler_error"] for n, d in rejected_total.items() if d.get("handler_error")}
    if handler_errors:
        failures.append(f"handler errors: {handler_errors}")
    summary: dict[str, Any] = {
        "seed": seed, "payloads_per_key": payloads, "oversized_per_key": oversized_count,
        "keys": len(chosen), "sent": sum(r.sent for r in results.values()),
        "withheld_crashers": sum(r.withheld for r in results.values()),
        "fuzz_seconds": round(fuzz_s, 1), "epoch": ctx.epoch,
        "rejected_by_service": rejected_total,
        "bridge_accepted": sum(r.accepted for r in results.values()),
        "handler_errors": handler_errors,
        "dropped_in_ring": {n: r.dropped for n, r in results.items() if r.dropped},
        "crashes": len(restarted), "restarted": restarted, "pids": pids_before,
        "max_joint_speed_rad_s": watch.max_speed, "max_tcp_drift_m": watch.max_drift_m,
        "states_seen": watch.states, "motion_states": dict(watch.motions),
        "targets": {n: r.summary() for n, r in results.items()},
    }
    watch.close()
    if episode:
        t1 = time.monotonic()
        reply = start_episode(session, cell, episode_task, seed=seed % (2**31), wait_ready_s=30.0)
        if not reply.ok:
            failures.append(f"episode refused: {reply.message}")
            summary["episode"] = {"started": False, "message": reply.message}
        else:
            report = wait_for_report(session, cell, reply.episode_id, 300.0)
            summary["episode"] = {"episode_id": report.episode_id, "task": report.task,
                                  "approaching": report.approaching, "disassembly": report.disassembly,
                                  "final_success": report.final_success, "ended_because": report.ended_because,
                                  "duration_s": round(report.duration_s, 1),
                                  "wall_s": round(time.monotonic() - t1, 1)}
            if not report.final_success:
                failures.append(f"the episode after the fuzz failed: {report.ended_because}")
        after_episode = procs.service_pids()
        if after_episode != pids_after:
            failures.append(f"processes restarted during the episode: {pids_after} -> {after_episode}")
    summary["failures"] = failures
    summary["ok"] = not failures
    return summary
