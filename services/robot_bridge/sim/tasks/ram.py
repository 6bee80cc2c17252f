"""RAM removal: a DIMM slot (two rails and two end latch towers) holding a RAM module with 0.25 mm
clearance per side. The module comes out only when pulled along the slot's insertion axis
(vertically); a sideways pull tilts it against a rail and it jams. The module is a scaled-down
DIMM (36 x 4 x 30 mm) so that the 2F-85 grasps it across its thickness, pads along its length.

Fixture frame: origin on the board surface at the slot centre, x along the slot, z up.
"""

from __future__ import annotations

import mujoco
import numpy as np

from geometry import pose as P

from .. import frames
from ..placements import Placement
from ..scene import BOARD_TOP_Z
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

MODULE_HALF = (0.018, 0.002, 0.015)  # m, half extents: length (x), thickness (y), height (z)
MODULE_MASS = 0.02  # kg
CLEARANCE = 0.00025  # m per side, across and along the slot: a grasp 3.5 mm across tilts the module into a jam
RAIL_HEIGHT = 0.012  # m: how deep the module sits in the slot
RAIL_THICKNESS = 0.006
RAIL_HALF_LENGTH = 0.026
TOWER_THICKNESS = 0.006  # along the slot
TOWER_HEIGHT = 0.026  # tall enough that fingers 10 mm off along the slot close on a tower (and slide off it)
TOWER_HALF_WIDTH = 0.0085  # across the slot
SLOT_FRICTION = (1.0, 0.005, 0.0001)  # above the pads' 0.6-0.7: a one-sided push cannot drag it up

# TCP height in the fixture frame at grasp: closed on the module the fingertips are ~17.2 mm below
# the TCP, 3.5 mm above the rail tops.
GRASP_TCP_Z = RAIL_HEIGHT + 0.0035 + 0.0172
PREGRASP_HEIGHT = 0.04  # above the grasp pose
PULL_OUT = 0.045  # straight up along the slot axis, more than the 12 mm insertion
TRANSIT_Z = 0.15  # base-frame height of the placement transit
TRAY = Tray(name="ram_tray", center=(0.40, -0.30))
PLACE_TCP_ABOVE_FLOOR = 0.045  # module bottom ~6 mm above the tray floor when released
OUT_OF_SEAT_MARGIN = 0.003  # module bottom this far above the rail tops

SLOW = dict(speed=0.02, accel=0.5, blend=0.0001)
MEDIUM = dict(speed=0.1, accel=1.0, blend=0.002)
FAST = dict(speed=0.25, accel=2.0, blend=0.002)


class RamTask(Task):
    name = "ram"
    component_body = "ram_module"
    # Measured with the 2F-85 drive (sim/gripper_echo.py; `python -m tests.sim.bench_sim --grid ram
    # --radius 2 --yaw 2`, 8 placements): every single offset to 3 mm or 3 deg and every pair at 2 mm /
    # 2 deg succeeds (8 of 8 each); at the eight corners with all three off, 44 of 64 (two corners 0 of 8,
    # as with the Menagerie finger servo before it: the pads meet the module's ends first and turn it in
    # the tight slot). Alone, 3 mm across succeeds and 3.5 mm jams; along the slot fingers that close on
    # a latch tower slide off it in the lift onto the module (placed from 10 to 28 mm off).
    tolerance = PregraspTolerance(position_mm=2.0, yaw_deg=2.0)

    def build(self, spec: mujoco.MjSpec) -> None:
        slot = spec.worldbody.add_body(name="ram_slot")
        rail_y = MODULE_HALF[1] + CLEARANCE + RAIL_THICKNESS / 2.0
        for side, sign in (("left", 1), ("right", -1)):
            slot.add_geom(
                name=f"ram_rail_{side}",
                type=_BOX,
                size=[RAIL_HALF_LENGTH, RAIL_THICKNESS / 2.0, RAIL_HEIGHT / 2.0],
                pos=[0.0, sign * rail_y, RAIL_HEIGHT / 2.0],
                rgba=[0.1, 0.1, 0.1, 1.0],
                friction=list(SLOT_FRICTION),
                **HARD_CONTACT,
            )
        tower_x = MODULE_HALF[0] + CLEARANCE + TOWER_THICKNESS / 2.0
        for side, sign in (("front", 1), ("back", -1)):
            slot.add_geom(
                name=f"ram_tower_{side}",
                type=_BOX,
                size=[TOWER_THICKNESS / 2.0, TOWER_HALF_WIDTH, TOWER_HEIGHT / 2.0],
                pos=[sign * tower_x, 0.0, TOWER_HEIGHT / 2.0],
                rgba=[0.85, 0.85, 0.8, 1.0],
                friction=list(SLOT_FRICTION),
                **HARD_CONTACT,
            )
        module = spec.worldbody.add_body(name=self.component_body)
        module.add_freejoint(name="ram_free")
        module.add_geom(
            name="ram_pcb",
            type=_BOX,
            size=list(MODULE_HALF),
            mass=MODULE_MASS,
            rgba=[0.1, 0.5, 0.15, 1.0],
            friction=list(SLOT_FRICTION),
            **HARD_CONTACT,
        )
        TRAY.build(spec)

    def bind(self, model: mujoco.MjModel) -> None:
        self._slot = model.body("ram_slot").id
        self._module = model.body(self.component_body).id
        self._free = model.joint("ram_free").id
        self._module_geoms = {model.geom("ram_pcb").id}
        self._frame = placement_frame(None, BOARD_TOP_Z)
        self.bind_parking(model, ["ram_slot", self.component_body])

    @property
    def component_geoms(self) -> set[int]:
        return self._module_geoms

    def place(self, model: mujoco.MjModel, data: mujoco.MjData, placement: Placement | None) -> None:
        self._frame = placement_frame(placement, BOARD_TOP_Z)
        self.set_parked(model, placement is None)
        set_static_body(model, self._slot, self._frame)
        seat = P.compose(self._frame, np.array([0.0, 0.0, MODULE_HALF[2], 0.0, 0.0, 0.0]))
        set_free_body(model, data, self._free, seat)

    def out_of_seat(self, data: mujoco.MjData) -> bool:
        local = P.relative(self._frame, body_pose(data, self._module))
        in_slot = abs(local[0]) < RAIL_HALF_LENGTH and abs(local[1]) < TOWER_HALF_WIDTH
        return bool(not in_slot or local[2] - MODULE_HALF[2] > RAIL_HEIGHT + OUT_OF_SEAT_MARGIN)

    def truth(self, model: mujoco.MjModel, data: mujoco.MjData, grasp: GraspContacts) -> dict:
        pose = body_pose(data, self._module)
        out = self.out_of_seat(data)
        return {
            "component_out_of_seat": out,
            "component_grasped": grasp.both,
            "component_held": grasp.both and out,
            "component_placed": TRAY.contains(pose) and not grasp.both,
            "component_at_rest": free_body_at_rest(model, data, self._free),
            "component_pose": pose,
        }

    def pregrasp_pose(self, placement: Placement) -> np.ndarray:
        frame = placement_frame(placement, BOARD_TOP_Z)
        return frames.tool_down(frame, [0.0, 0.0, GRASP_TCP_Z + PREGRASP_HEIGHT])

    def grasp_pose(self, data: mujoco.MjData) -> np.ndarray:
        if not self.out_of_seat(data):
            return frames.tool_down(self._frame, [0.0, 0.0, GRASP_TCP_Z])
        return free_grasp_pose(body_pose(data, self._module), MODULE_HALF,
                               frames.tool_down(self._frame, [0.0, 0.0, GRASP_TCP_Z]))

    def reference_skill(self, placement: Placement) -> ReferenceSkill:
        start = self.pregrasp_pose(placement)

        def rel(dz: float) -> tuple[float, ...]:
            # Along the tool z axis (down = +dz), so the motion is rigid in the pre-grasp frame.
            return tuple(P.compose(start, np.array([0.0, 0.0, dz, 0.0, 0.0, 0.0])))

        transit_drop = start[2] - TRANSIT_Z
        above_tray = np.concatenate([[*TRAY.center, TRANSIT_Z], frames.tool_down_in_fixture([0, 0, 0])[3:]])
        in_tray = above_tray.copy()
        in_tray[2] = TRAY.floor_z + PLACE_TCP_ABOVE_FLOOR
        wps = [
            Waypoint(pose=rel(PREGRASP_HEIGHT), **SLOW),  # 0 descend to grasp
            Waypoint(pose=rel(PREGRASP_HEIGHT), gripper=1.0, **SLOW),  # 1 close
            Waypoint(pose=rel(PREGRASP_HEIGHT - PULL_OUT), **SLOW),  # 2 pull out along the slot axis
            Waypoint(pose=rel(min(transit_drop, PREGRASP_HEIGHT - PULL_OUT)), **MEDIUM),  # 3 up to transit
            Waypoint(pose=tuple(above_tray), **FAST),  # 4 above the tray (absolute)
            Waypoint(pose=tuple(in_tray), **MEDIUM),  # 5 lower
            Waypoint(pose=tuple(in_tray), gripper=0.0, **MEDIUM),  # 6 release
            Waypoint(pose=tuple(above_tray), **MEDIUM),  # 7 retreat
        ]
        return ReferenceSkill(waypoints=tuple(wps), pick_index=2, place_start=4)

