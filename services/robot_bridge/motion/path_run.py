"""Execution of a planned path in time: the path clock, rests at stop points, gripper waits, braking."""

from __future__ import annotations

import bisect
from dataclasses import dataclass

from services.robot_bridge.motion import _so3
from services.robot_bridge.motion.brake import Brake
from services.robot_bridge.motion.limits import MotionLimits
from services.robot_bridge.motion.path import Node, Path
from services.robot_bridge.motion.timing import knot_velocities, plan, spans_of

KNOT_MATCH = 1e-9  # m, a knot and a node closer than this are the same point


@dataclass(frozen=True)
class PathSample:
    """One tick of a path: where the TCP is commanded to be and how fast it moves there."""

    position: _so3.Vec3  # m
    quat: _so3.Quat  # orientation
    linear: _so3.Vec3  # m/s, base frame
    angular: _so3.Vec3  # rad/s, base frame
    gripper: float | None  # gripper action emitted on this tick


@dataclass(frozen=True)
class Rest:
    """A time at which the path rests exactly on a node, and the gripper actions due there."""

    t: float  # s, path-clock time of the knot
    node: Node


class PathRun:
    """A path and its timing. :meth:`tick` advances by one dt; the clock pauses for gripper actions."""

    def __init__(self, path: Path, limits: MotionLimits, dt: float):
        self.path, self.dt, self._dwell = path, dt, limits.gripper_dwell
        spans, rests = spans_of(path, limits)
        self._spans = plan(spans, knot_velocities(spans, rests)) if spans else []
        self._span_accel = [(s.amax, s.jmax) for s in spans]
        self.duration = sum(s.duration for s in self._spans)
        self._rests = _rest_times(path, self._spans, rests)
        self._t, self._span, self._next_rest, self._node = 0.0, 0, 0, 0
        self._pending: list[float] = []  # gripper actions still to emit at the current rest
        self._waited: float | None = None  # s waited for the gripper, None when not waiting
        self._state = (0.0, 0.0, 0.0)  # s, ds/dt, d2s/dt2
        self._brake: Brake | None = None
        self.waypoint_index = -1
        self._braked = False  # a controlled stop has brought the path to rest

    @property
    def finished(self) -> bool:
        """At rest for good: braked, or past the last rest with no gripper action outstanding."""
        idle = self._waited is None and not self._pending
        return self._braked or (idle and self._next_rest == len(self._rests))

    @property
    def waiting_gripper(self) -> bool:
        return self._waited is not None

    @property
    def progress(self) -> float:
        """Fraction of the path length covered, in [0, 1]."""
        return self._state[0] / self.path.length if self.path.length > 0.0 else 1.0

    def gripper_settled(self) -> None:
        if self._waited is not None:
            self._waited = None

    def brake(self) -> None:
        """Start a controlled stop along the path from the current state."""
        if self.waiting_gripper or self.finished:
            self._braked = True
            return
        amax, jmax = self._span_accel[min(self._span, len(self._span_accel) - 1)]
        s, v, a = self._state
        self._brake = Brake(self.dt, ([s], [v], [a]), [amax], [jmax])

    def tick(self) -> PathSample:
        gripper = self._advance()
        s, v, _ = self._state
        self._update_waypoint(s)
        pos, quat, dlin, dang = self.path.evaluate(s)
        if v == 0.0 and self._at_rest_node(s):
            node = self.path.nodes[self._node]
            pos, quat = tuple(node.pose[:3]), node.quat
        linear = (dlin[0] * v, dlin[1] * v, dlin[2] * v)
        return PathSample(pos, quat, linear, (dang[0] * v, dang[1] * v, dang[2] * v), gripper)

    def _advance(self) -> float | None:
        if self.finished:
            return None
        if self._brake is not None:
            self._step_brake(self._brake)
            return None
        if self._waited is not None:
            self._wait(self._waited)
            return None
        if self._pending:
            return self._emit()
        t = self._t + self.dt
        rest = self._rests[self._next_rest] if self._next_rest < len(self._rests) else None
        if rest is not None and t >= rest.t:
            return self._arrive(rest)
        self._t = t
        self._state = self._sample(t)
        return None

    def _arrive(self, rest: Rest) -> float | None:
        self._t, self._next_rest = rest.t, self._next_rest + 1
        self._state = (rest.node.s, 0.0, 0.0)
        self._pending = list(rest.node.gripper)
        return self._emit() if self._pending else None

    def _emit(self) -> float:
        self._waited = 0.0
        return self._pending.pop(0)

    def _wait(self, waited: float) -> None:
        waited += self.dt
        self._waited = None if self._dwell is not None and waited >= self._dwell else waited

    def _sample(self, t: float) -> tuple[float, float, float]:
        spans, k = self._spans, self._span
        while k + 1 < len(spans) and t > spans[k].t0 + spans[k].duration:
            k += 1
        self._span = k
        p, v, a = spans[k].trajectory.at_time(t - spans[k].t0)
        return p[0], v[0], a[0]

    def _step_brake(self, brake: Brake) -> None:
        p, v, a = brake.step()
        s = min(p[0], self.path.length)
        self._state = (s, v[0] if s < self.path.length else 0.0, a[0])
        if brake.done or s >= self.path.length:
            self._state = (s, 0.0, 0.0)
            self._braked = True

    def _update_waypoint(self, s: float) -> None:
        nodes = self.path.nodes
        while self._node + 1 < len(nodes) and s >= nodes[self._node + 1].s - KNOT_MATCH:
            self._node += 1
        if nodes[self._node].waypoints and s >= nodes[self._node].s - KNOT_MATCH:
            self.waypoint_index = max(self.waypoint_index, nodes[self._node].waypoints[-1])

    def _at_rest_node(self, s: float) -> bool:
        node = self.path.nodes[self._node]
        return node.stop and abs(s - node.s) <= KNOT_MATCH


def _rest_times(path: Path, timed: list, rests: list[bool]) -> list[Rest]:
    """Every knot where the path rests, with its time and node, in order."""
    knot_s = [t.trajectory.at_time(0.0)[0][0] for t in timed] + [path.length]
    knot_t = [t.t0 for t in timed] + [sum(t.duration for t in timed)]
    node_s = [n.s for n in path.nodes]
    out = []
    for s, t, rest in zip(knot_s, knot_t, rests, strict=True):
        if rest:
            i = min(bisect.bisect_left(node_s, s - KNOT_MATCH), len(node_s) - 1)
            out.append(Rest(t, path.nodes[i]))
    return out
