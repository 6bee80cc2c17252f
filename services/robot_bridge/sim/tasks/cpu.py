"""CPU extraction from an LGA-style socket.

Mechanism (fixture frame: origin on the board at the CPU centre, z up; the gripper closes along y):

- Retention lever: a bar along y beside the socket's front edge (x = +31 mm), pivoting at its -y end
  about x ("swing", torsion spring toward open) and about z ("out", friction only). Its +y end is
  held under a hook whose lip hangs 1 mm below the bar top: the lever must be pushed *down* below the
  lip, *out* (+x) from under the hook, and then swings up on its spring. A paddle with a ridge at the
  handle end gives the closed fingertips something to press and push.
- Load bracket: a frame hinged at the socket's back edge (x = -26 mm) lying over the CPU's edges. Its
  front tab passes 2.5 mm under the lever bar, so while the lever is down the bracket can rise only
  2.5 mm (by contact). A vertical lift fin on the tab is pushed along an arc to swing it open.
- CPU: a free 40 x 40 x 6 mm plate in a cavity (walls 4 mm high, 0.5 mm clearance) with finger
  notches on the +-y sides; it can leave the cavity only once the bracket is out of the way.
"""

from __future__ import annotations

import mujoco
import numpy as np

from geometry import pose as P

from .. import frames
from ..placements import Placement
from ..scene import BOARD_TOP_Z, FINGERTIP_BELOW_TCP_CLOSED
from .base import HARD_CONTACT, GraspContacts, PregraspTolerance, ReferenceSkill, Task, Waypoint, body_pose, placement_frame, set_free_body, set_static_body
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
CLEARANCE = 0.5 * MM
NOTCH_HALF = 16 * MM  # half width of the finger notches in the +-y walls (pads are 22 mm wide)

BRACKET_HINGE = (-26 * MM, 0.0, 7.8 * MM)
BRACKET_HALF_THICKNESS = 1.5 * MM  # plates span z = 6.3 .. 9.3 mm: 1.5 mm under the lever bar
BRACKET_OPEN_LIMIT = np.deg2rad(115.0)
BRACKET_DAMPING = 0.002
BRACKET_OPEN_ANGLE = np.deg2rad(75.0)  # truth: open enough for the CPU to leave

LEVER_PIVOT = (31 * MM, -34 * MM, 12.8 * MM)
LEVER_OUT_LIMIT = np.deg2rad(9.0)
LEVER_OUT_DAMPING = 0.01
LEVER_OUT_FRICTIONLOSS = 0.08  # N m: keeps the lever where the finger left it (~1 N at the paddle)
LEVER_DOWN_LIMIT = np.deg2rad(-3.0)
LEVER_OPEN_LIMIT = np.deg2rad(100.0)
LEVER_SPRING = 0.06  # N m / rad, rest at the open limit: ~0.1 N m against the hook
LEVER_DAMPING = 0.02
LEVER_UNLOCKED_ANGLE = np.deg2rad(45.0)

HOOK_Y = (32 * MM, 40 * MM)
HOOK_LIP_DEPTH = 1.0 * MM

# Reference skill geometry (fixture frame, TCP positions). The closed fingertips are 17.6 mm below the
# TCP; on a 40 mm part ~15.5 mm (they travel along the approach axis while closing).
PREGRASP = (0.0, 0.0, 70 * MM)
CLEAR_Z = 65 * MM  # TCP height for moves between the lever, the bracket and the CPU (tips above the fin)
PADDLE_TOP = 14.8 * MM
PADDLE_PRESS_DEPTH = 2.5 * MM
PADDLE_PRESS = (31.5 * MM, 53 * MM, PADDLE_TOP + FINGERTIP_BELOW_TCP_CLOSED - PADDLE_PRESS_DEPTH)
PADDLE_PUSH_OUT = 12 * MM
SLIDE_OFF_Y = 77 * MM
FIN_PUSH_START = (61 * MM, 0.0, 31 * MM)  # tips at z = 13.4 mm, finger 2 mm off the fin
FIN_ARC_END_DEG = 108.0
FIN_ARC_POINTS = 5
CPU_PRECLOSE = 0.35  # gripper command: pads ~52 mm apart, clear of the walls, inside the notches
CPU_GRASP_Z = 17 * MM  # TCP: fingertips ~1.5 mm above the board once closed on the CPU
CPU_LIFT_Z = 45 * MM
TRANSIT_Z = 0.15  # base frame
TRAY = Tray(name="cpu_tray", center=(0.40, -0.55))
PLACE_TCP_ABOVE_FLOOR = 22 * MM  # CPU ~4 mm above the tray floor when released
OUT_OF_SEAT_HEIGHT = WALL_HEIGHT + 3 * MM  # CPU bottom above this: out of the cavity

SLOW = dict(speed=0.02, accel=0.5, blend=0.0001)
MEDIUM = dict(speed=0.08, accel=1.0, blend=0.002)
FAST = dict(speed=0.25, accel=2.0, blend=0.002)


class CpuTask(Task):
    name = "cpu"
    component_body = "cpu"
    # Measured (tests/sim/bench_sim.py): -2 mm along x and +-4 mm along y succeed, but +2 mm along x
    # (the finger lands on the paddle ridge), -2 mm along y and +3 deg fail. Tight: see the report.
    tolerance = PregraspTolerance(position_mm=1.0, yaw_deg=1.0)

    def build(self, spec: mujoco.MjSpec) -> None:
        socket = spec.worldbody.add_body(name="cpu_socket")
        self._build_cavity(socket)
        self._build_hook(socket)
        self._build_bracket(socket)
        self._build_lever(socket)
        cpu = spec.worldbody.add_body(name=self.component_body)
        cpu.add_freejoint(name="cpu_free")
        cpu.add_geom(name="cpu_plate", type=_BOX, size=list(CPU_HALF), mass=CPU_MASS, rgba=[0.75, 0.7, 0.3, 1], friction=list(CPU_FRICTION), **HARD_CONTACT)
        TRAY.build(spec)

    @staticmethod
    def _build_cavity(socket: mujoco.MjsBody) -> None:
        inner = CPU_HALF[0] + CLEARANCE
        t, h = WALL_THICKNESS / 2.0, WALL_HEIGHT / 2.0
        rgba = [0.15, 0.15, 0.15, 1]
        for sx in (-1, 1):  # full walls on the +-x sides
            socket.add_geom(type=_BOX, size=[t, inner + 2 * t, h], pos=[sx * (inner + t), 0, h], rgba=rgba, **HARD_CONTACT)
        seg = (inner - NOTCH_HALF) / 2.0
        for sx in (-1, 1):  # corner segments on the +-y sides, leaving the finger notches open
            for sy in (-1, 1):
                socket.add_geom(type=_BOX, size=[seg, t, h], pos=[sx * (NOTCH_HALF + seg), sy * (inner + t), h], rgba=rgba, **HARD_CONTACT)

    @staticmethod
    def _build_hook(socket: mujoco.MjsBody) -> None:
        y0, y1 = HOOK_Y
        yc, hy = (y0 + y1) / 2.0, (y1 - y0) / 2.0
        rgba = [0.6, 0.6, 0.65, 1]
        bar_top = LEVER_PIVOT[2] + 2 * MM
        socket.add_geom(name="cpu_hook_post", type=_BOX, size=[2 * MM, hy, bar_top / 2.0], pos=[24 * MM, yc, bar_top / 2.0], rgba=rgba, **HARD_CONTACT)
        socket.add_geom(name="cpu_hook_top", type=_BOX, size=[6.4 * MM, hy, 1.5 * MM], pos=[28.4 * MM + 1.0 * MM, yc, bar_top + 1.5 * MM], rgba=rgba, **HARD_CONTACT)
        socket.add_geom(
            name="cpu_hook_lip",
            type=_BOX,
            size=[0.75 * MM, hy, HOOK_LIP_DEPTH / 2.0],
            pos=[35.05 * MM, yc, bar_top - HOOK_LIP_DEPTH / 2.0],
            rgba=rgba,
            **HARD_CONTACT,
        )

    @staticmethod
    def _build_bracket(socket: mujoco.MjsBody) -> None:
        bracket = socket.add_body(name="cpu_bracket", pos=list(BRACKET_HINGE))
        bracket.add_joint(
            name="cpu_bracket_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0], range=[0.0, BRACKET_OPEN_LIMIT], damping=BRACKET_DAMPING, armature=1e-5
        )
        rgba = [0.7, 0.72, 0.75, 1]
        hx = -BRACKET_HINGE[0]
        # (centre x, centre y, half x, half y) of the plates, fixture coordinates, mm.
        plates = (
            (-20.5, 0.0, 3.5, 24.0),  # back bar
            (20.5, 0.0, 3.5, 24.0),  # front bar
            (0.0, 20.5, 17.0, 3.5),  # side bars
            (0.0, -20.5, 17.0, 3.5),
            (36.0, 0.0, 12.0, 10.0),  # front tab, under the lever bar
        )
        for cx, cy, sx, sy in plates:
            bracket.add_geom(type=_BOX, size=[sx * MM, sy * MM, BRACKET_HALF_THICKNESS], pos=[cx * MM + hx, cy * MM, 0.0], density=STEEL, rgba=rgba, **HARD_CONTACT)
        fin_z0, fin_z1 = BRACKET_HINGE[2] + BRACKET_HALF_THICKNESS, 30 * MM
        bracket.add_geom(
            name="cpu_bracket_fin",
            type=_BOX,
            size=[4 * MM, 4 * MM, (fin_z1 - fin_z0) / 2.0],
            pos=[44 * MM + hx, 0.0, (fin_z0 + fin_z1) / 2.0 - BRACKET_HINGE[2]],
            density=STEEL,
            rgba=[0.8, 0.3, 0.3, 1],
            **HARD_CONTACT,
        )

    @staticmethod
    def _build_lever(socket: mujoco.MjsBody) -> None:
        yaw = socket.add_body(name="cpu_lever_out_link", pos=list(LEVER_PIVOT))
        yaw.add_joint(
            name="cpu_lever_out",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, -1],
            range=[0.0, LEVER_OUT_LIMIT],
            damping=LEVER_OUT_DAMPING,
            frictionloss=LEVER_OUT_FRICTIONLOSS,
            armature=1e-5,
        )
        yaw.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[1 * MM], mass=1e-3, contype=0, conaffinity=0, group=1)
        lever = yaw.add_body(name="cpu_lever")
        lever.add_joint(
            name="cpu_lever_swing",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[1, 0, 0],
            range=[LEVER_DOWN_LIMIT, LEVER_OPEN_LIMIT],
            stiffness=LEVER_SPRING,
            springref=LEVER_OPEN_LIMIT,
            damping=LEVER_DAMPING,
            armature=1e-5,
        )
        rgba = [0.85, 0.85, 0.9, 1]
        lever.add_geom(name="cpu_lever_bar", type=_BOX, size=[3 * MM, 39 * MM, 2 * MM], pos=[0, 39 * MM, 0], density=STEEL, rgba=rgba, **HARD_CONTACT)
        lever.add_geom(name="cpu_lever_paddle", type=_BOX, size=[12 * MM, 9 * MM, 2 * MM], pos=[3 * MM, 87 * MM, 0], density=STEEL, rgba=rgba, **HARD_CONTACT)
        lever.add_geom(name="cpu_lever_ridge", type=_BOX, size=[1.5 * MM, 9 * MM, 1.5 * MM], pos=[13.5 * MM, 87 * MM, 3.5 * MM], density=STEEL, rgba=[0.9, 0.2, 0.2, 1], **HARD_CONTACT)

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
        set_free_body(model, data, self._free, P.compose(self._frame, np.array([0, 0, CPU_HALF[2] + 0.1 * MM, 0, 0, 0])))

    def _angle(self, data: mujoco.MjData, name: str) -> float:
        return float(data.qpos[self._joints[name].qposadr[0]])

    def out_of_seat(self, data: mujoco.MjData) -> bool:
        local = P.relative(self._frame, body_pose(data, self._cpu))
        in_cavity = max(abs(local[0]), abs(local[1])) < CPU_HALF[0] + CLEARANCE + WALL_THICKNESS
        return bool(not in_cavity or local[2] - CPU_HALF[2] > OUT_OF_SEAT_HEIGHT)

    def truth(self, model: mujoco.MjModel, data: mujoco.MjData, grasp: GraspContacts) -> dict:
        pose = body_pose(data, self._cpu)
        out = self.out_of_seat(data)
        return {
            "lever_unlocked": bool(self._angle(data, "cpu_lever_swing") > LEVER_UNLOCKED_ANGLE),
            "bracket_open": bool(self._angle(data, "cpu_bracket_hinge") > BRACKET_OPEN_ANGLE),
            "component_out_of_seat": out,
            "component_held": grasp.both and out,
            "component_placed": TRAY.contains(pose) and not grasp.both,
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
        ]
        wps += [Waypoint(pose=at(*p), **SLOW) for p in _fin_arc()]  # 9-13 swing the bracket open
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


def _fin_arc() -> list[tuple[float, float, float]]:
    """TCP points on a circle about the bracket hinge, from the fin push start to past vertical."""
    hx, _, hz = BRACKET_HINGE
    dx, dz = FIN_PUSH_START[0] - hx, FIN_PUSH_START[2] - hz
    radius, start = np.hypot(dx, dz), np.arctan2(dz, dx)
    angles = np.linspace(start, np.deg2rad(FIN_ARC_END_DEG), FIN_ARC_POINTS + 1)[1:]
    return [(hx + radius * np.cos(a), 0.0, hz + radius * np.sin(a)) for a in angles]
