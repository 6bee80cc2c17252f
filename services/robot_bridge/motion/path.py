"""Geometry of a blended Cartesian path, parameterised by the path metric ``s``.

Path metric: a straight segment that moves the TCP by ``L`` metres and turns it by ``theta`` radians
has length ``S = max(L, rotation_radius * theta)``. Position and orientation both advance linearly in
``s`` along the segment (lerp and base-frame slerp), so ``|dp/ds| <= 1`` and ``|omega/(ds/dt)| <=
1/rotation_radius``: a path speed ``v`` caps the tool speed at ``v`` and the angular speed at
``v / rotation_radius``, and pure rotations need no special case.

Blends (UR ``moveL`` blend radius, in path-metric metres, clamped to half of each adjacent segment):
over the window ``s_c - r .. s_c + r`` around corner ``c`` the path's derivative crosses from segment
A's to segment B's with the quintic smoothstep ``w``: ``dp/ds = (1 - w) dA + w dB`` (and the same for
the rotation, composed on SO(3)). Integrated, the window starts and ends exactly on A and B, stays
inside the ball of radius ``r`` around the corner, and has continuous curvature (zero at both ends), so
Cartesian acceleration is continuous through a blend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from geometry import pose as P
from services.robot_bridge.motion import _so3
from services.robot_bridge.motion.errors import InvalidPath
from services.robot_bridge.motion.waypoint import PathWaypoint

MIN_SEGMENT_LENGTH = 1e-6  # m of path metric; shorter segments are duplicates and are merged
SMOOTHSTEP_MAX_SLOPE = 1.875  # max of dw/dtau for the quintic smoothstep w(tau)
SMOOTHSTEP_MAX_CURVE = 5.7735  # max of |d2w/dtau2| for the quintic smoothstep

# A path point: position (3,), orientation quaternion, dp/ds (3,), base-frame dtheta/ds (3,).
PathPoint = tuple[_so3.Vec3, _so3.Quat, _so3.Vec3, _so3.Vec3]


@dataclass
class Node:
    """A distinct point of the path: one or more caller waypoints that coincide."""

    s: float  # path-metric coordinate
    pose: np.ndarray  # (6,) the caller's pose, returned exactly when the path rests here
    quat: _so3.Quat  # orientation of pose
    stop: bool  # the arm comes to rest here
    blend: float = 0.0  # clamped blend radius; 0 at stop nodes
    waypoints: list[int] = field(default_factory=list)  # caller waypoint indices merged here
    gripper: list[float] = field(default_factory=list)  # gripper actions, in order


@dataclass(frozen=True)
class Segment:
    """The straight move from one node to the next."""

    s0: float  # path-metric coordinate of the start node
    length: float  # path-metric length S
    start: _so3.Vec3  # start position
    quat: _so3.Quat  # start orientation
    lin: _so3.Vec3  # dp/ds, norm <= 1
    ang: _so3.Vec3  # base-frame dtheta/ds, norm <= 1/rotation_radius
    speed: float  # m/s, the end waypoint's speed
    accel: float  # m/s^2, the end waypoint's accel


class LinePiece:
    """The straight part of a segment, between the blend windows at its ends."""

    def __init__(self, seg: Segment, s_start: float, s_end: float):
        self.seg, self.s_start, self.s_end = seg, s_start, s_end

    def evaluate(self, s: float) -> PathPoint:
        seg = self.seg
        sigma = s - seg.s0
        pos = (seg.start[0] + seg.lin[0] * sigma, seg.start[1] + seg.lin[1] * sigma, seg.start[2] + seg.lin[2] * sigma)
        return pos, _so3.mul(_so3.scaled_exp(seg.ang, sigma), seg.quat), seg.lin, seg.ang


class BlendPiece:
    """The blend window of radius r around the corner between segments a and b."""

    def __init__(self, a: Segment, b: Segment, corner: Node):
        self.a, self.b, self.r = a, b, corner.blend
        self.corner = tuple(corner.pose[:3])
        self.quat = corner.quat
        self.s_start, self.s_end = corner.s - corner.blend, corner.s + corner.blend

    def evaluate(self, s: float) -> PathPoint:
        a, b, r = self.a.lin, self.b.lin, self.r
        tau = min(max((s - self.s_start) / (2.0 * r), 0.0), 1.0)
        w = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        big_w = 2.0 * r * tau**4 * (2.5 + tau * (-3.0 + tau))  # integral of w over the window so far
        off = (s - self.s_start) - big_w - r  # how far along A, relative to the corner
        c = self.corner
        pos = (c[0] + a[0] * off + b[0] * big_w, c[1] + a[1] * off + b[1] * big_w, c[2] + a[2] * off + b[2] * big_w)
        turn_b = _so3.scaled_exp(self.b.ang, big_w)
        quat = _so3.mul(turn_b, _so3.mul(_so3.scaled_exp(self.a.ang, off), self.quat))
        return pos, quat, _mix(a, b, w), _mix(_so3.rotate(turn_b, self.a.ang), self.b.ang, w)

    def lateral_gains(self) -> tuple[float, float]:
        """(|dA - dB| linear, |dA - dB| angular): how sharply the window turns per unit of s."""
        dl = math.dist(self.a.lin, self.b.lin)
        da = math.dist(self.a.ang, self.b.ang)
        return dl, da


class Path:
    """A sequence of line and blend pieces covering ``0 .. length``; :meth:`evaluate` is O(1) amortised."""

    def __init__(self, nodes: list[Node], segments: list[Segment], pieces: list):
        self.nodes, self.segments, self.pieces = nodes, segments, pieces
        self.length = nodes[-1].s
        self._cursor = 0

    def evaluate(self, s: float) -> PathPoint:
        """The path point at s (clamped to the path), for s moving forward in small steps."""
        pieces, i = self.pieces, self._cursor
        while i + 1 < len(pieces) and s > pieces[i].s_end:
            i += 1
        while i > 0 and s < pieces[i].s_start:
            i -= 1
        self._cursor = i
        return pieces[i].evaluate(min(max(s, 0.0), self.length))


def build_path(start_pose: np.ndarray, waypoints: Sequence[PathWaypoint], rotation_radius: float) -> Path:
    """Merge duplicates, clamp blends, and lay out pieces for a path from ``start_pose`` (6,)."""
    if not waypoints:
        raise InvalidPath("a path needs at least one waypoint")
    nodes, segments = _nodes_and_segments(np.asarray(start_pose, dtype=float), waypoints, rotation_radius)
    if not segments:
        return Path(nodes, segments, [_RestPiece(nodes[0])])
    _clamp_blends(nodes, segments)
    return Path(nodes, segments, _pieces(nodes, segments))


def _nodes_and_segments(start: np.ndarray, waypoints: Sequence[PathWaypoint], radius: float):
    nodes = [Node(0.0, start, _quat_of(start), stop=True)]
    segments: list[Segment] = []
    for index, wp in enumerate(waypoints):
        seg = _segment(nodes[-1], wp, radius)
        if seg is None:
            _merge(nodes[-1], wp, index, is_final=index == len(waypoints) - 1)
            continue
        segments.append(seg)
        node = Node(seg.s0 + seg.length, wp.pose, _quat_of(wp.pose), stop=wp.is_stop, blend=wp.blend)
        _merge(node, wp, index, is_final=index == len(waypoints) - 1)
        nodes.append(node)
    return nodes, segments


def _segment(prev: Node, wp: PathWaypoint, radius: float) -> Segment | None:
    move = wp.pose[:3] - prev.pose[:3]  # (3,)
    turn = P.orientation_error(prev.pose, wp.pose)  # (3,) base frame
    length = max(float(np.linalg.norm(move)), radius * float(np.linalg.norm(turn)))
    if length < MIN_SEGMENT_LENGTH:
        return None
    return Segment(
        s0=prev.s, length=length, start=tuple(prev.pose[:3]), quat=prev.quat,
        lin=tuple(move / length), ang=tuple(turn / length), speed=wp.speed, accel=wp.accel,
    )


def _merge(node: Node, wp: PathWaypoint, index: int, is_final: bool) -> None:
    node.waypoints.append(index)
    if wp.gripper is not None:
        node.gripper.append(wp.gripper)
    node.stop = node.stop or wp.is_stop or is_final


def _clamp_blends(nodes: list[Node], segments: list[Segment]) -> None:
    for k in range(1, len(nodes) - 1):
        node = nodes[k]
        half = 0.5 * min(segments[k - 1].length, segments[k].length)
        node.blend = 0.0 if node.stop else min(node.blend, half)
        node.stop = node.stop or node.blend < MIN_SEGMENT_LENGTH
    nodes[-1].blend = 0.0


def _pieces(nodes: list[Node], segments: list[Segment]) -> list:
    pieces: list = []
    for k, seg in enumerate(segments):
        lo = seg.s0 + nodes[k].blend
        hi = seg.s0 + seg.length - nodes[k + 1].blend
        if hi - lo > MIN_SEGMENT_LENGTH or nodes[k + 1].blend == 0.0:
            pieces.append(LinePiece(seg, lo, hi))
        if nodes[k + 1].blend > 0.0:
            pieces.append(BlendPiece(seg, segments[k + 1], nodes[k + 1]))
    return pieces


class _RestPiece:
    """A path that does not move (every waypoint coincides with the start)."""

    def __init__(self, node: Node):
        self.s_start = self.s_end = 0.0
        self._point = (tuple(node.pose[:3]), node.quat, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def evaluate(self, s: float) -> PathPoint:
        return self._point


def _mix(u: _so3.Vec3, v: _so3.Vec3, w: float) -> _so3.Vec3:
    """(1 - w) u + w v."""
    return ((1.0 - w) * u[0] + w * v[0], (1.0 - w) * u[1] + w * v[1], (1.0 - w) * u[2] + w * v[2])


def _quat_of(pose: np.ndarray) -> _so3.Quat:
    q = P.rotvec_to_quat(pose[3:6])
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])
