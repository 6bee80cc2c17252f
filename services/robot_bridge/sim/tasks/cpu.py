"""CPU extraction from an LGA-style socket.

Mechanism (fixture frame: origin on the board at the CPU centre, z up; the gripper closes along y):

- Retention lever: a 3 mm bar along y beside the socket's front edge (x = +31 mm), pivoting at its -y
  end about x ("swing", torsion spring toward open; it lies back at 135 deg) and, on that, about its
  own normal ("out", friction only, up to 20 deg). Its middle is held under a hook whose lip hangs 1 mm
  below the bar top: the lever must be pushed *down* below the lip, *out* (+x, ~5 mm) from under the
  hook, and then swings up on its spring. Beyond the hook a flat paddle gives the closed fingertips
  something to press, and a ridge along its far (+x) edge, 9 mm beyond the finger, something to push.
- Load bracket: a frame hinged at the socket's back edge (x = -26 mm) lying over the CPU's edges. Its
  front tab passes 1.5 mm under the lever bar, so while the lever is down the bracket can rise only
  that much (by contact). A wide vertical lift fin at the tab's end is pushed toward the hinge (the
  bracket tips up onto the finger's face) and then along an arc about the hinge to swing it open.
- CPU: a free 40 x 40 x 6 mm plate in a cavity: walls 4 mm high on the +-x sides and on the
  +-y sides only corner posts, 7 mm high (1.5 mm clearance all round), leaving 36 mm wide finger
  notches. A pad that lands on a post slides up it and closes above the CPU. The CPU can leave the
  cavity only once the bracket is out of the way.

Every contact leaves room for a skill that starts a few millimetres and degrees off its pre-grasp pose
(measured: ``CpuTask.tolerance``) and none for one that starts 10 mm off.
"""

from __future__ import annotations

import mujoco
import numpy as np

from geometry import pose as P

from .. import frames
from ..placements import Placement
from ..scene import BOARD_TOP_Z, FINGERTIP_BELOW_TCP_CLOSED
from .base import (
    HARD_CONTACT,
    GraspContacts,
    PregraspTolerance,
    ReferenceSkill,
    Task,
    Waypoint,
    body_pose,
    free_body_at_rest,
    placement_frame,
    set_free_body,
    set_static_body,
)
from .grasp import free_grasp_pose
from .tray import Tray

_BOX = mujoco.mjtGeom.mjGEOM_BOX
MM = 1e-3
STEEL = 7800.0  # kg/m^3 for lever and bracket

CPU_HALF = (20 * MM, 20 * MM, 3 * MM)
CPU_MASS = 0.03
CPU_FRICTION = (0.8, 0.005, 0.0001)
WALL_HEIGHT = 4 * MM
WALL_THICKNESS = 4 * MM
# The CPU has play in its seat, so a gripper closing a little off-centre or turned carries it along
# and turns it (up to ~4 deg) instead of bending the compliant arm, which would then drag the CPU
# across a wall or wedge it on the way out.
CLEARANCE = 1.5 * MM
CLEARANCE_Y = CLEARANCE
POST_HEIGHT = 7 * MM  # taller than the CPU: a pad that misses the notch cannot close on the CPU's top edge
WALL_FRICTION = (0.3, 0.005, 0.0001)  # plastic socket walls; priority over the CPU's own friction
NOTCH_HALF = 18 * MM  # half width of the finger notches between the posts (pads are 22 mm wide): +-7 mm of play

BRACKET_HINGE = (-26 * MM, 0.0, 7.8 * MM)
BRACKET_HALF_THICKNESS = 1.5 * MM  # plates span z = 6.3 .. 9.3 mm: 1.5 mm under the lever bar
BRACKET_OPEN_LIMIT = np.deg2rad(115.0)
BRACKET_DAMPING = 0.002
BRACKET_OPEN_ANGLE = np.deg2rad(75.0)  # truth: open enough for the CPU to leave
FIN_X = (48 * MM, 56 * MM)  # the lift fin on the front tab (fixture x), clear of the lever bar swung fully out
FIN_HALF_Y = 12 * MM  # as wide as the finger pair's travel error at the fin (~1 mm per degree of yaw)
FIN_TOP = 30 * MM

LEVER_PIVOT = (31 * MM, -34 * MM, 12.8 * MM)
LEVER_OUT_LIMIT = np.deg2rad(20.0)  # at the limit the bar still passes 1.3 mm short of the fin (y = -12 .. 12 mm)
LEVER_OUT_DAMPING = 0.01
LEVER_OUT_FRICTIONLOSS = 0.08  # N m: keeps the lever where the finger left it (~1 N at the paddle)
LEVER_DOWN_LIMIT = np.deg2rad(-3.0)
LEVER_OPEN_LIMIT = np.deg2rad(135.0)  # lies back over -y, out of the gripper's way (like a real LGA lever)
LEVER_SPRING = 0.045  # N m / rad, rest at the open limit: ~0.1 N m against the hook
LEVER_DAMPING = 0.02
LEVER_UNLOCKED_ANGLE = np.deg2rad(45.0)
LEVER_MOVED_ANGLE = np.deg2rad(5.0)  # lever pushed out or swung this far: the contact-rich process has begun
# Lever paddle (fixture coordinates): a flat plate beyond the hook, wide enough that a closed finger
# off by several millimetres still lands on it and not on the hook, with a push ridge along its +x edge
# well clear of the finger (a finger on the ridge could not press the lever down).
PADDLE_X = (28 * MM, 53.5 * MM)  # no further -x than the pivot: the raised paddle stays clear of the gripper
PADDLE_Y = (44 * MM, 70 * MM)
PADDLE_HALF_THICKNESS = 1.5 * MM
RIDGE_WIDTH = 3 * MM
RIDGE_HEIGHT = 3 * MM

LEVER_BAR_HALF_WIDTH = 1.5 * MM  # a 3 mm rod: it leaves the hook after ~5 mm of travel
HOOK_Y = (32 * MM, 40 * MM)
HOOK_LIP_DEPTH = 1.0 * MM
HOOK_LIP_GAP = 0.3 * MM  # lip in front of the bar
HOOK_LIP_THICKNESS = 1.5 * MM

# Reference skill geometry (fixture frame, TCP positions). The closed fingertips are 17.6 mm below the
# TCP; on a 40 mm part ~15.5 mm (they travel along the approach axis while closing). The closed finger
# pair is 22 mm along x and 16 mm along y. Every contact below leaves room for a start that is off by
# a few millimetres and degrees: the skill's waypoints are rigid relative to where the planner stopped,
# so a yaw error also moves the far waypoints (~1 mm per degree at the lever and the fin).
PREGRASP = (0.0, 0.0, 70 * MM)
CLEAR_Z = 65 * MM  # TCP height for moves between the lever, the bracket and the CPU (tips above the fin)
PADDLE_TOP = 14.8 * MM
PADDLE_PRESS_DEPTH = 2.5 * MM
# Finger on the paddle 9 mm short of the ridge and 12 mm clear of the hook along y.
PADDLE_PRESS = (33.5 * MM, 56 * MM, PADDLE_TOP + FINGERTIP_BELOW_TCP_CLOSED - PADDLE_PRESS_DEPTH)
PADDLE_PUSH_OUT = 26 * MM  # across the 9 mm gap, then the ridge 17 mm out (lever ~11 deg; the hook needs ~5)
SLIDE_OFF_Y = 90 * MM  # finger clear of the paddle end (70 mm) even 8 mm short, so the lever swings free
FIN_PUSH_START = (73 * MM, 0.0, 31 * MM)  # tips at z = 13.4 mm, finger 6 mm off the fin
FIN_PUSH_IN = 12 * MM  # horizontal push: the fin tips back and its corner rides on the finger's face
FIN_ARC_END_DEG = 108.0
FIN_ARC_POINTS = 4
CPU_PRECLOSE = 0.42  # gripper command: pads ~52 mm apart, 6 mm clear of the CPU, inside the notches
CPU_GRASP_Z = 17 * MM  # TCP: fingertips ~1.5 mm above the board once closed on the CPU
CPU_LIFT_Z = 45 * MM
TRANSIT_Z = 0.15  # base frame
TRAY = Tray(name="cpu_tray", center=(0.40, -0.55))
PLACE_TCP_ABOVE_FLOOR = 22 * MM  # CPU ~4 mm above the tray floor when released
OUT_OF_SEAT_HEIGHT = POST_HEIGHT  # CPU bottom above this: out of the cavity (3 mm above the walls)
SEATED_TILT = np.deg2rad(5.0)  # tilted more than this (leaning on a wall after a drop): not seated either
_SEATED_TILT_COS = float(np.cos(SEATED_TILT))  # out_of_seat runs every physics step while a failure is armed

SLOW = dict(speed=0.02, accel=0.5, blend=0.0001)
MEDIUM = dict(speed=0.08, accel=1.0, blend=0.002)
FAST = dict(speed=0.25, accel=2.0, blend=0.002)


class CpuTask(Task):
    name = "cpu"
    component_body = "cpu"
    # Measured with the 2F-85 drive (sim/gripper_echo.py; `python -m tests.sim.bench_sim --grid cpu
    # --radius 2 --yaw 2`), on paper8 0, 3, 4, 7 and held-out test 1000, 1003, 1007, 1012: every start
    # in {-2, 0, 2} mm (dx) x {-2, 0, 2} mm (dy) x {-2, 0, 2} deg (up to 2.8 mm off on the diagonals),
    # each of dx = +-3 mm and yaw = +-3 deg alone, (0, +-2 mm, +-3 deg) and four (+-2, +-2 mm, +-3 deg)
    # corners succeed: 312/312. From dy = +-2.5 mm (dy closes the fingers) it fails, 0/8: the pad that
    # meets the CPU first pushes it before the other arrives, and the CPU leaves the fingers in the lift
    # (it was caught again, turned, by the Menagerie finger servo's unrealistic 670 mm/s close: so it was
    # measured to 4.5 mm before the drive). From 10 mm off (+-x, +-y) it fails: a pad lands on a corner
    # post or on the CPU's top.
    tolerance = PregraspTolerance(position_mm=2.0, yaw_deg=3.0)

    def build(self, spec: mujoco.MjSpec) -> None:
        socket = spec.worldbody.add_body(name="cpu_socket")
        self._build_cavity(socket)
        self._build_hook(socket)
        self._build_bracket(socket)
        self._build_lever(socket)
        cpu = spec.worldbody.add_body(name=self.component_body)
        cpu.add_freejoint(name="cpu_free")
        cpu.add_geom(name="cpu_plate", type=_BOX, size=list(CPU_HALF), mass=CPU_MASS, rgba=[0.75, 0.7, 0.3, 1],
                     friction=list(CPU_FRICTION), **HARD_CONTACT)
        TRAY.build(spec)

    @staticmethod
    def _build_cavity(socket: mujoco.MjsBody) -> None:
        inner, inner_y = CPU_HALF[0] + CLEARANCE, CPU_HALF[1] + CLEARANCE_Y
        t, h = WALL_THICKNESS / 2.0, WALL_HEIGHT / 2.0
        rgba = [0.15, 0.15, 0.15, 1]
        wall = dict(friction=list(WALL_FRICTION), priority=1, **HARD_CONTACT)
        for sx in (-1, 1):  # full walls on the +-x sides
            socket.add_geom(type=_BOX, size=[t, inner_y + 2 * t, h], pos=[sx * (inner + t), 0, h], rgba=rgba, **wall)
        seg = (inner - NOTCH_HALF) / 2.0
        for sx in (-1, 1):  # corner segments on the +-y sides, leaving the finger notches open
            for sy in (-1, 1):
                socket.add_geom(type=_BOX, size=[seg, t, POST_HEIGHT / 2.0],
                                pos=[sx * (NOTCH_HALF + seg), sy * (inner_y + t), POST_HEIGHT / 2.0], rgba=rgba, **wall)

    @staticmethod
    def _build_hook(socket: mujoco.MjsBody) -> None:
        y0, y1 = HOOK_Y
        yc, hy = (y0 + y1) / 2.0, (y1 - y0) / 2.0
        rgba = [0.6, 0.6, 0.65, 1]
        bar_top = LEVER_PIVOT[2] + 2 * MM
        bar_back, bar_front = LEVER_PIVOT[0] - LEVER_BAR_HALF_WIDTH, LEVER_PIVOT[0] + LEVER_BAR_HALF_WIDTH
        post_x = (bar_back - 5.5 * MM, bar_back - 1.5 * MM)
        lip_x = (bar_front + HOOK_LIP_GAP, bar_front + HOOK_LIP_GAP + HOOK_LIP_THICKNESS)
        socket.add_geom(
            name="cpu_hook_post",
            type=_BOX,
            size=[(post_x[1] - post_x[0]) / 2.0, hy, bar_top / 2.0],
            pos=[(post_x[0] + post_x[1]) / 2.0, yc, bar_top / 2.0],
            rgba=rgba,
            **HARD_CONTACT,
        )
        socket.add_geom(
            name="cpu_hook_top",
            type=_BOX,
            size=[(lip_x[1] - post_x[0]) / 2.0, hy, 1.5 * MM],
            pos=[(post_x[0] + lip_x[1]) / 2.0, yc, bar_top + 1.5 * MM],
            rgba=rgba,
            **HARD_CONTACT,
        )
        socket.add_geom(
            name="cpu_hook_lip",
            type=_BOX,
            size=[HOOK_LIP_THICKNESS / 2.0, hy, HOOK_LIP_DEPTH / 2.0],
            pos=[(lip_x[0] + lip_x[1]) / 2.0, yc, bar_top - HOOK_LIP_DEPTH / 2.0],
            rgba=rgba,
            **HARD_CONTACT,
        )

    @staticmethod
    def _build_bracket(socket: mujoco.MjsBody) -> None:
        bracket = socket.add_body(name="cpu_bracket", pos=list(BRACKET_HINGE))
        bracket.add_joint(
            name="cpu_bracket_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, -1, 0],
            range=[0.0, BRACKET_OPEN_LIMIT],
            damping=BRACKET_DAMPING,
            armature=1e-5,
        )
        rgba = [0.7, 0.72, 0.75, 1]
        hx = -BRACKET_HINGE[0]
        # (centre x, centre y, half x, half y) of the plates, fixture coordinates, mm.
        plates = (
            (-20.5, 0.0, 3.5, 20.5),  # back bar (its ends clear of the corner posts)
            (20.5, 0.0, 3.5, 20.5),  # front bar
            (0.0, 20.5, 17.0, 3.5),  # side bars
            (0.0, -20.5, 17.0, 3.5),
            (40.0, 0.0, 16.0, 12.0),  # front tab, under the lever bar, out to the fin
        )
        for cx, cy, sx, sy in plates:
            bracket.add_geom(type=_BOX, size=[sx * MM, sy * MM, BRACKET_HALF_THICKNESS],
                             pos=[cx * MM + hx, cy * MM, 0.0], density=STEEL, rgba=rgba, **HARD_CONTACT)
        fin_z0, fin_z1 = BRACKET_HINGE[2] + BRACKET_HALF_THICKNESS, FIN_TOP
        bracket.add_geom(
            name="cpu_bracket_fin",
            type=_BOX,
            size=[(FIN_X[1] - FIN_X[0]) / 2.0, FIN_HALF_Y, (fin_z1 - fin_z0) / 2.0],
            pos=[(FIN_X[0] + FIN_X[1]) / 2.0 + hx, 0.0, (fin_z0 + fin_z1) / 2.0 - BRACKET_HINGE[2]],
            density=STEEL,
            rgba=[0.8, 0.3, 0.3, 1],
            **HARD_CONTACT,
        )

    @staticmethod
    def _build_lever(socket: mujoco.MjsBody) -> None:
        # Swing first, then out: the out play is about the lever's own normal, so a lever left pushed out
        # lies back (+x of its pivot line) rather than over the socket once it has swung open.
        swing = socket.add_body(name="cpu_lever_swing_link", pos=list(LEVER_PIVOT))
        swing.add_joint(
            name="cpu_lever_swing",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[1, 0, 0],
            range=[LEVER_DOWN_LIMIT, LEVER_OPEN_LIMIT],
            stiffness=LEVER_SPRING,
            springref=LEVER_OPEN_LIMIT,
            damping=LEVER_DAMPING,
            armature=1e-5,
        )
        swing.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[1 * MM], mass=1e-3, contype=0, conaffinity=0, group=1)
        lever = swing.add_body(name="cpu_lever")
        lever.add_joint(
            name="cpu_lever_out",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, -1],
            range=[0.0, LEVER_OUT_LIMIT],
            damping=LEVER_OUT_DAMPING,
            frictionloss=LEVER_OUT_FRICTIONLOSS,
            armature=1e-5,
        )
        rgba = [0.85, 0.85, 0.9, 1]
        bar_top = 2 * MM  # lever frame: the bar spans z = -2 .. 2 mm about the pivot
        bar_len = PADDLE_Y[0] - LEVER_PIVOT[1]
        lever.add_geom(name="cpu_lever_bar", type=_BOX, size=[LEVER_BAR_HALF_WIDTH, bar_len / 2.0, 2 * MM],
                       pos=[0, bar_len / 2.0, 0], density=STEEL, rgba=rgba, **HARD_CONTACT)
        px = [x - LEVER_PIVOT[0] for x in PADDLE_X]
        py = [y - LEVER_PIVOT[1] for y in PADDLE_Y]
        hy, cy = (py[1] - py[0]) / 2.0, (py[0] + py[1]) / 2.0
        lever.add_geom(
            name="cpu_lever_paddle",
            type=_BOX,
            size=[(px[1] - px[0]) / 2.0, hy, PADDLE_HALF_THICKNESS],
            pos=[(px[0] + px[1]) / 2.0, cy, bar_top - PADDLE_HALF_THICKNESS],
            density=STEEL,
            rgba=rgba,
            **HARD_CONTACT,
        )
        lever.add_geom(
            name="cpu_lever_ridge",
            type=_BOX,
            size=[RIDGE_WIDTH / 2.0, hy, (RIDGE_HEIGHT + 2 * PADDLE_HALF_THICKNESS) / 2.0],
            pos=[px[1] + RIDGE_WIDTH / 2.0, cy, bar_top + RIDGE_HEIGHT / 2.0 - PADDLE_HALF_THICKNESS],
            density=STEEL,
            rgba=[0.9, 0.2, 0.2, 1],
            **HARD_CONTACT,
        )

    def bind(self, model: mujoco.MjModel) -> None:
        self._socket = model.body("cpu_socket").id
        self._cpu = model.body(self.component_body).id
        self._free = model.joint("cpu_free").id
        self._geoms = {model.geom("cpu_plate").id}
        self._joints = {n: model.joint(n) for n in ("cpu_bracket_hinge", "cpu_lever_out", "cpu_lever_swing")}
        self._frame = placement_frame(None, BOARD_TOP_Z)
        self.bind_parking(model, ["cpu_socket", self.component_body])

    @property
    def component_geoms(self) -> set[int]:
        return self._geoms

    def place(self, model: mujoco.MjModel, data: mujoco.MjData, placement: Placement | None) -> None:
        self._frame = placement_frame(placement, BOARD_TOP_Z)
        self.set_parked(model, placement is None)
        set_static_body(model, self._socket, self._frame)
        for joint in self._joints.values():
            data.qpos[joint.qposadr[0]] = 0.0
            data.qvel[joint.dofadr[0]] = 0.0
        set_free_body(model, data, self._free,
                      P.compose(self._frame, np.array([0, 0, CPU_HALF[2] + 0.1 * MM, 0, 0, 0])))

    def _angle(self, data: mujoco.MjData, name: str) -> float:
        return float(data.qpos[self._joints[name].qposadr[0]])

    def out_of_seat(self, data: mujoco.MjData) -> bool:
        local = P.relative(self._frame, body_pose(data, self._cpu))
        in_cavity = max(abs(local[0]), abs(local[1])) < CPU_HALF[0] + max(CLEARANCE, CLEARANCE_Y) + WALL_THICKNESS
        tilted = P.rotvec_to_matrix(local[3:6])[2, 2] < _SEATED_TILT_COS
        return bool(not in_cavity or local[2] - CPU_HALF[2] > OUT_OF_SEAT_HEIGHT or tilted)

    def truth(self, model: mujoco.MjModel, data: mujoco.MjData, grasp: GraspContacts) -> dict:
        pose = body_pose(data, self._cpu)
        out = self.out_of_seat(data)
        return {
            "lever_unlocked": bool(self._angle(data, "cpu_lever_swing") > LEVER_UNLOCKED_ANGLE),
            "bracket_open": bool(self._angle(data, "cpu_bracket_hinge") > BRACKET_OPEN_ANGLE),
            "component_out_of_seat": out,
            "lever_moved": bool(max(self._angle(data, "cpu_lever_out"), self._angle(data, "cpu_lever_swing"))
                                > LEVER_MOVED_ANGLE),
            "component_grasped": grasp.both,
            "component_held": grasp.both and out,
            "component_placed": TRAY.contains(pose) and not grasp.both,
            "component_at_rest": free_body_at_rest(model, data, self._free),
            "component_pose": pose,
            "lever_angle_deg": float(np.rad2deg(self._angle(data, "cpu_lever_swing"))),
            "bracket_angle_deg": float(np.rad2deg(self._angle(data, "cpu_bracket_hinge"))),
        }

    def pregrasp_pose(self, placement: Placement) -> np.ndarray:
        return frames.tool_down(placement_frame(placement, BOARD_TOP_Z), PREGRASP)

    def grasp_pose(self, data: mujoco.MjData) -> np.ndarray:
        if not self.out_of_seat(data):
            return frames.tool_down(self._frame, [0.0, 0.0, CPU_GRASP_Z])
        return free_grasp_pose(body_pose(data, self._cpu), CPU_HALF, frames.tool_down(self._frame, PREGRASP))

    def reference_skill(self, placement: Placement) -> ReferenceSkill:
        frame = placement_frame(placement, BOARD_TOP_Z)

        def at(x: float, y: float, z: float) -> tuple[float, ...]:
            return tuple(frames.tool_down(frame, [x, y, z]))

        px, py, pz = PADDLE_PRESS
        press_top = pz + PADDLE_PRESS_DEPTH
        above = CLEAR_Z
        wps = [
            Waypoint(pose=at(*PREGRASP), gripper=1.0, **MEDIUM),  # 0 close: the fingertips become a pusher
            Waypoint(pose=at(px, py, above), **FAST),  # 1 above the lever paddle
            Waypoint(pose=at(px, py, press_top), **SLOW),  # 2 touch the paddle
            Waypoint(pose=at(px, py, pz), **SLOW),  # 3 press the lever down below the hook lip
            Waypoint(pose=at(px + PADDLE_PUSH_OUT, py, pz), **SLOW),  # 4 push it out from under the hook
            Waypoint(pose=at(px + PADDLE_PUSH_OUT, SLIDE_OFF_Y, pz), **SLOW),  # 5 slide off: the lever swings up
            Waypoint(pose=at(px + PADDLE_PUSH_OUT, SLIDE_OFF_Y, above), **MEDIUM),  # 6 clear
            Waypoint(pose=at(FIN_PUSH_START[0], 0.0, above), **MEDIUM),  # 7 above the bracket's lift fin
            Waypoint(pose=at(*FIN_PUSH_START), **SLOW),  # 8 beside the fin
            Waypoint(pose=at(*_fin_push_end()), **SLOW),  # 9 push it in: the bracket tips up onto the finger
        ]
        wps += [Waypoint(pose=at(*p), **SLOW) for p in _fin_arc()]  # 10-13 swing the bracket open
        arc_end = _fin_arc()[-1]
        wps += [
            Waypoint(pose=at(arc_end[0], 0.0, arc_end[2] + 30 * MM), **MEDIUM),  # 14 retreat up
            Waypoint(pose=at(*PREGRASP), gripper=CPU_PRECLOSE, **MEDIUM),  # 15 above the CPU, pads pre-closed
            Waypoint(pose=at(0.0, 0.0, CPU_GRASP_Z), gripper=1.0, **SLOW),  # 16 pads into the notches, grasp
            Waypoint(pose=at(0.0, 0.0, CPU_LIFT_Z), **SLOW),  # 17 lift out of the cavity: pick-up
            Waypoint(pose=at(0.0, 0.0, TRANSIT_Z - BOARD_TOP_Z), **MEDIUM),  # 18 transit height
        ]
        above_tray = np.concatenate([[*TRAY.center, TRANSIT_Z], frames.tool_down_in_fixture([0, 0, 0])[3:]])
        in_tray = above_tray.copy()
        in_tray[2] = TRAY.floor_z + PLACE_TCP_ABOVE_FLOOR
        wps += [
            Waypoint(pose=tuple(above_tray), **FAST),  # 19 above the tray (absolute)
            Waypoint(pose=tuple(in_tray), **MEDIUM),  # 20 lower
            Waypoint(pose=tuple(in_tray), gripper=0.0, **MEDIUM),  # 21 release
            Waypoint(pose=tuple(above_tray), **MEDIUM),  # 22 retreat
        ]
        # 23 waypoints, as the paper's CPU extraction skill.
        return ReferenceSkill(waypoints=tuple(wps), pick_index=17, place_start=19)


def _fin_push_end() -> tuple[float, float, float]:
    return (FIN_PUSH_START[0] - FIN_PUSH_IN, 0.0, FIN_PUSH_START[2])


def _fin_arc() -> list[tuple[float, float, float]]:
    """TCP points on a circle about the bracket hinge, from the end of the fin push to past vertical."""
    hx, _, hz = BRACKET_HINGE
    x0, _, z0 = _fin_push_end()
    radius, start = np.hypot(x0 - hx, z0 - hz), np.arctan2(z0 - hz, x0 - hx)
    angles = np.linspace(start, np.deg2rad(FIN_ARC_END_DEG), FIN_ARC_POINTS + 1)[1:]
    return [(hx + radius * np.cos(a), 0.0, hz + radius * np.sin(a)) for a in angles]
