"""Views of a part lying where physics put it, with the arm at drawn poses around it: training frames for
the compact VLA's part head (where is the part, from the cameras), labelled by the simulation's ground
truth and needing no operator. Nothing here is a demonstration: the frames carry no actions.

A scene: a reset cell (the CPU's lever and bracket opened as the skill leaves them), the part dropped
from a drawn pose a few centimetres above the board, around its socket and along the way to the tray
(where a push in the carry leaves it), settling through contact and friction, on a face, on an edge or
against a fixture. The arm then moves (streamed straight-line targets at the carry's speed, the physics
stepping) to drawn TCP poses above and beside the part, tool down with a drawn yaw, the gripper at a
drawn opening; at each it rests briefly and both cameras render what an observation would carry. If
the arm knocks the part on its way, the label is where it went.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from geometry import pose as P

from .cell import SimCell, TaskName
from .placements import Placement
from .scene import BOARD_TOP_Z
from .tasks import cpu, ram
from .tasks.base import body_pose, free_body_at_rest, set_free_body

TRAYS = {"cpu": cpu.TRAY, "ram": ram.TRAY}
DROP_HEIGHT_M = (0.02, 0.10)  # above the board top: the part's centre at release
SCATTER_RADIUS_M = 0.20  # around the socket; or along the way to the tray, with this lateral spread
LATERAL_M = 0.06
SETTLE_S = 1.5  # the part falls and comes to rest within this (checked)
TCP_OFFSET_M = 0.25  # the TCP drawn within this horizontal distance of the part...
TCP_HEIGHT_M = (0.03, 0.30)  # ...and this high above it
YAW_RAD = np.deg2rad(60.0)  # tool-down yaw drawn within this of the socket's
OPENINGS = (0.0, 0.3, 0.6, 1.0)  # gripper commands drawn per pose (0 open .. 1 closed)
MOVE_SPEED_M_S = 0.25
PERIOD_STEPS = 2  # physics steps per streamed target: the bridge's 4 ms control period
REST_S = 0.1


@dataclass(frozen=True)
class PartView:
    t: float
    joints: np.ndarray  # (6,)
    tcp: np.ndarray  # (6,) UR pose
    commanded_tcp: np.ndarray  # (6,)
    gripper_width: float  # m, the echo as the bridge reads it
    gripper_command: float
    images: dict[str, np.ndarray]  # camera -> RGB
    part_position: np.ndarray  # (3,) base frame, ground truth


def _open_fixtures(cell: SimCell, rng: np.random.Generator) -> None:
    if cell.task.name != "cpu":
        return
    m, d = cell.model, cell.data
    for joint, low in (("cpu_bracket_hinge", cpu.BRACKET_OPEN_ANGLE), ("cpu_lever_swing", cpu.LEVER_UNLOCKED_ANGLE)):
        j = m.joint(joint)
        d.qpos[j.qposadr[0]] = rng.uniform(low, j.range[1])


def _drop_pose(cell: SimCell, rng: np.random.Generator) -> np.ndarray:
    socket = cell.pregrasp_pose()[:2]
    tray = np.array(TRAYS[cell.task.name].center)
    if rng.random() < 0.5:
        r, a = SCATTER_RADIUS_M * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
        xy = socket + r * np.array([np.cos(a), np.sin(a)])
    else:
        way = tray - socket
        side = np.array([-way[1], way[0]]) / max(float(np.linalg.norm(way)), 1e-9)
        xy = socket + rng.uniform(0.0, 1.1) * way + rng.normal(0.0, LATERAL_M) * side
    axis = rng.normal(size=3)
    tilt = rng.choice([0.0, rng.uniform(0.0, np.pi)])  # half flat as it left the fingers, half tumbling
    rotvec = P.matrix_to_rotvec(P.rotvec_to_matrix([0, 0, rng.uniform(-np.pi, np.pi)])
                                @ P.rotvec_to_matrix(tilt * axis / np.linalg.norm(axis)))
    return np.array([*xy, BOARD_TOP_Z + rng.uniform(*DROP_HEIGHT_M), *rotvec])


def _component_body(cell: SimCell) -> int:
    return cell.model.body(cell.task.component_body).id


def _component_contacts(cell: SimCell) -> int:
    body = _component_body(cell)
    d = cell.data
    if not d.ncon:
        return 0
    bodies = cell.model.geom_bodyid[d.contact.geom[: d.ncon]]
    return int(np.sum(np.any(bodies == body, axis=1)))


def drop_part(cell: SimCell, rng: np.random.Generator, tries: int = 20) -> bool:
    """Release the part from a drawn pose clear of everything and let it settle; False if no draw was
    clear or it did not come to rest."""
    body = _component_body(cell)
    free = int(cell.model.body_jntadr[body])  # its free joint
    for _ in range(tries):
        set_free_body(cell.model, cell.data, free, _drop_pose(cell, rng))
        mujoco.mj_forward(cell.model, cell.data)
        if _component_contacts(cell) == 0:
            break
    else:
        return False
    cell.step(int(round(SETTLE_S / cell.config.timestep)))
    return free_body_at_rest(cell.model, cell.data, free) and body_pose(cell.data, body)[2] > 0.0


def _tcp_target(cell: SimCell, part: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    r, a = TCP_OFFSET_M * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
    xyz = part + np.array([r * np.cos(a), r * np.sin(a), rng.uniform(*TCP_HEIGHT_M)])
    down = P.rotvec_to_matrix(cell.pregrasp_pose()[3:6])
    yaw = P.rotvec_to_matrix([0.0, 0.0, rng.uniform(-YAW_RAD, YAW_RAD)])
    return np.concatenate([xyz, P.matrix_to_rotvec(yaw @ down)])


def move_to(cell: SimCell, target: np.ndarray, speed: float = MOVE_SPEED_M_S) -> bool:
    """A straight line to ``target`` at ``speed``, one IK target per control period as a servo stream;
    False (the arm holding where it got to) where a target is out of reach."""
    start = cell.commanded_tcp_pose()
    period = cell.config.timestep * PERIOD_STEPS
    n = max(1, int(np.ceil(np.linalg.norm(target[:3] - start[:3]) / (speed * period))))
    for k in range(1, n + 1):
        if not cell.set_tcp_target(P.interpolate(start, target, k / n)):
            return False
        cell.step(PERIOD_STEPS)
    return True


def views(cell: SimCell, task: TaskName, placement: Placement, rng: np.random.Generator, poses: int,
          cameras: tuple[str, ...], size: int) -> list[PartView]:
    """One scene's views (fewer than ``poses`` where a pose is out of reach; none if the part found no rest)."""
    cell.reset(task, placement)
    _open_fixtures(cell, rng)
    if not drop_part(cell, rng):
        return []
    out, body = [], _component_body(cell)
    for _ in range(poses):
        part = body_pose(cell.data, body)[:3]
        cell.set_gripper(float(rng.choice(OPENINGS)))
        if not move_to(cell, _tcp_target(cell, part, rng)):
            continue
        cell.step(int(round(REST_S / cell.config.timestep)))
        out.append(PartView(t=cell.time, joints=cell.joint_positions(), tcp=cell.tcp_pose(),
                            commanded_tcp=cell.commanded_tcp_pose(), gripper_width=cell.gripper_width(),
                            gripper_command=cell.gripper_command(),
                            images={c: cell.render(c, size, size) for c in cameras},
                            part_position=body_pose(cell.data, body)[:3]))
    return out
