"""Time-parameterisation of a :class:`Path` with ruckig: 1-DoF state-to-state spans, chained.

Each path piece is a span with its own velocity, acceleration and jerk bound. Knots between spans have
zero path acceleration and a velocity chosen by a backward and a forward pass so that every span can
change velocity within its length under its bounds; ruckig then plans each span independently (with
``min_velocity = 0``, so the path parameter never runs backwards). Only plain state-to-state problems
are sent to ruckig: never ``intermediate_positions`` (the community build would call a cloud API).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ruckig import InputParameter, Ruckig, RuckigError, Trajectory

from services.robot_bridge.motion.errors import PlanningFailed
from services.robot_bridge.motion.limits import MotionLimits
from services.robot_bridge.motion.path import (
    SMOOTHSTEP_MAX_CURVE,
    SMOOTHSTEP_MAX_SLOPE,
    BlendPiece,
    LinePiece,
    Path,
    Segment,
)

FEASIBILITY_MARGIN = 1e-6  # relative slack left in each span's velocity change distance
BISECTION_STEPS = 60  # iterations of the knot-velocity and corner-speed bisections
STRAIGHT_GAIN = 1e-9  # direction change per metre below which a corner counts as straight
OVERSHOOT_TOLERANCE = 1e-9  # m, how far a planned span may leave its interval before it is refused


@dataclass(frozen=True)
class Span:
    """One stretch of path between two knots, with the bounds of the path parameter on it."""

    s0: float  # m, start
    s1: float  # m, end
    vmax: float  # m/s
    amax: float  # m/s^2
    jmax: float  # m/s^3


@dataclass(frozen=True)
class TimedSpan:
    t0: float  # s, time at which the span starts
    duration: float  # s
    trajectory: Trajectory  # ruckig 1-DoF trajectory of s, from the span's start state


def spans_of(path: Path, limits: MotionLimits) -> tuple[list[Span], list[bool]]:
    """The path's spans and, for each knot (len(spans) + 1), whether the arm rests there."""
    spans, rests = [], [True]
    for piece in path.pieces:
        if isinstance(piece, LinePiece):
            spans.append(_line_span(piece, limits))
            rests.append(piece.s_end >= piece.seg.s0 + piece.seg.length)
        elif isinstance(piece, BlendPiece):
            spans.append(_blend_span(piece, limits))
            rests.append(False)
    rests[-1] = True
    return spans, rests


def knot_velocities(spans: list[Span], rests: list[bool]) -> list[float]:
    """Knot velocities: the adjacent spans' caps, 0 at rests, lowered until every span is feasible."""
    caps = [min([s.vmax for s in spans[max(k - 1, 0): k + 1]]) for k in range(len(spans) + 1)]
    v = [0.0 if rest else cap for rest, cap in zip(rests, caps, strict=True)]
    for k in reversed(range(len(spans))):
        v[k] = min(v[k], _reachable(v[k + 1], spans[k]))
    for k in range(len(spans)):
        v[k + 1] = min(v[k + 1], _reachable(v[k], spans[k]))
    return v


def plan(spans: list[Span], v: list[float]) -> list[TimedSpan]:
    """Ruckig trajectories of s for every span, chained in time."""
    timed, t0 = [], 0.0
    for k, span in enumerate(spans):
        trajectory = _plan_span(span, v[k], v[k + 1])
        timed.append(TimedSpan(t0, trajectory.duration, trajectory))
        t0 += trajectory.duration
    return timed


def change_distance(v0: float, v1: float, a: float, j: float) -> float:
    """Path length a jerk-limited change from v0 to v1 (rest acceleration at both ends) needs."""
    dv = abs(v1 - v0)
    duration = dv / a + a / j if dv >= a * a / j else 2.0 * math.sqrt(dv / j)
    return 0.5 * (v0 + v1) * duration


def _reachable(v_from: float, span: Span) -> float:
    """The highest velocity up to span.vmax reachable from v_from within the span."""
    length = (span.s1 - span.s0) * (1.0 - FEASIBILITY_MARGIN)
    if change_distance(v_from, span.vmax, span.amax, span.jmax) <= length:
        return span.vmax
    lo, hi = v_from, span.vmax
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if change_distance(v_from, mid, span.amax, span.jmax) <= length else (lo, mid)
    return lo


def _line_span(piece: LinePiece, limits: MotionLimits) -> Span:
    return Span(piece.s_start, piece.s_end, *_segment_bounds(piece.seg, limits))


def _segment_bounds(seg: Segment, limits: MotionLimits) -> tuple[float, float, float]:
    """(v, a, j) of s on a segment: the waypoint's, capped by the linear and angular limits."""
    turn = math.hypot(*seg.ang)  # rad per metre of path
    vmax = min(seg.speed, limits.max_linear_speed, _ratio(limits.max_angular_speed, turn))
    amax = min(seg.accel, limits.max_linear_accel, _ratio(limits.max_angular_accel, turn))
    jmax = min(limits.max_linear_jerk, _ratio(limits.max_angular_jerk, turn))
    return vmax, amax, jmax


def _blend_span(piece: BlendPiece, limits: MotionLimits) -> Span:
    (va, aa, ja), (vb, ab, jb) = _segment_bounds(piece.a, limits), _segment_bounds(piece.b, limits)
    amax = min(aa, ab) * (1.0 - limits.blend_accel_share)
    jmax = min(ja, jb) * (1.0 - limits.blend_jerk_share)
    vmax = min(va, vb, _corner_speed(piece, limits, min(aa, ab), amax))
    return Span(piece.s_start, piece.s_end, vmax, amax, jmax)


def _corner_speed(piece: BlendPiece, limits: MotionLimits, accel: float, tangential: float) -> float:
    """Highest speed at which the window's lateral accel and jerk stay within their shares."""
    dl, da = piece.lateral_gains()
    k1 = SMOOTHSTEP_MAX_SLOPE / (2.0 * piece.r)  # max |d2p/ds2| per unit of direction change
    k2 = SMOOTHSTEP_MAX_CURVE / (2.0 * piece.r) ** 2  # max |d3p/ds3| per unit of direction change
    budgets = [
        (dl, limits.blend_accel_share * accel, limits.blend_jerk_share * limits.max_linear_jerk),
        (da, limits.blend_accel_share * limits.max_angular_accel, limits.blend_jerk_share * limits.max_angular_jerk),
    ]
    return min(_corner_budget_speed(g, k1, k2, tangential, acc, jerk) for g, acc, jerk in budgets)


def _corner_budget_speed(gain: float, k1: float, k2: float, tangential: float, acc: float, jerk: float) -> float:
    if gain <= STRAIGHT_GAIN:
        return math.inf
    v_acc = math.sqrt(acc / (gain * k1))
    lo, hi = 0.0, v_acc
    for _ in range(BISECTION_STEPS):  # jerk: gain * (k2 v^3 + 3 k1 v a_t) <= jerk budget
        mid = 0.5 * (lo + hi)
        ok = gain * (k2 * mid**3 + 3.0 * k1 * mid * tangential) <= jerk
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def _plan_span(span: Span, v0: float, v1: float) -> Trajectory:
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [span.s0], [v0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [span.s1], [v1], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [span.vmax], [span.amax], [span.jmax]
    inp.min_velocity = [0.0]  # the path parameter never runs backwards
    trajectory = Trajectory(1)
    try:
        Ruckig(1).calculate(inp, trajectory)
    except RuckigError as err:
        raise PlanningFailed(f"span {span} from v={v0} to v={v1}: {err}") from err
    extrema = trajectory.position_extrema[0]
    if extrema.min < span.s0 - OVERSHOOT_TOLERANCE or extrema.max > span.s1 + OVERSHOOT_TOLERANCE:
        raise PlanningFailed(f"span {span} leaves its interval: {extrema.min}..{extrema.max}")
    return trajectory


def _ratio(limit: float, gain: float) -> float:
    return limit / gain if gain > 0.0 else math.inf
