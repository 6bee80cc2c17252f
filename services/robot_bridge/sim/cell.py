"""The simulated disassembly cell: one compiled MuJoCo model with both task fixtures (the inactive
one parked away from the board), arm and gripper control, ground truth, cameras, perturbations.

The cell never advances time by itself: callers set targets and call ``step``. Poses are UR poses
``[x, y, z, rx, ry, rz]`` in the robot base frame (which is the MuJoCo world frame here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from geometry import pose as P
from schemas.messages import Task as TaskName  # the task literal; `Task` below is the sim task class
from services.robot_bridge.ur.robotiq import GripperCalibration

from . import frames
from .arm import ArmController
from .config import SimConfig
from .errors import SceneError, SimError
from .gripper_echo import DriveConfig, EchoConfig, FingerDrive, GripperEcho
from .placements import Placement
from .render import COLLISION_GROUP, CameraRenderer, RenderThread
from .render_proxy import add_render_proxies
from .scene import (
    ARM_JOINTS,
    GRIPPER_ACTUATOR,
    GRIPPER_DRIVER_JOINT,
    LEFT_PADS,
    PAD_GAP_SENSOR,
    RIGHT_PADS,
    SIDE_CAMERA,
    TCP_SITE,
    WRIST_CAMERA,
    build_spec,
)
from .tasks.base import GraspContacts, Task
from .tasks.cpu import CpuTask
from .tasks.grasp import free_grasp_candidates
from .tasks.ram import RamTask

CameraName = Literal["wrist", "side"]

# Menagerie's "home" keyframe seeds the IK for our home: TCP 30 cm above the board centre, pointing down.
_SEED_Q = np.array([-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
HOME_TCP = frames.tool_down(frames.fixture_pose(0.10, -0.45, 0.0, 0.0), [0.0, 0.0, 0.30])
HOME_JOINT_SPEED = 0.8  # rad/s, largest joint speed of home()
SETTLE_TIME = 0.3  # s of physics after reset so contacts settle before anything moves
_FINGER_HALF_WIDTH = 0.011  # m, half width of the 2F-85's pads along the tool x axis
# The regrasp's clearance check (SimCell._fingers_clear): a gripper geom this deep in an obstacle counts.
_FINGER_CLEARANCE = 0.0005
_DESCENT_START = 0.06  # m above the grasp TCP: the descent's via point (the regrasp descends vertically)
_DESCENT_CHECKS = (_DESCENT_START, 0.045, 0.03, 0.02, 0.01, 0.005, 0.0)  # m above the grasp TCP, open
_CLOSE_CHECK_MARGIN = 0.002  # m: the closing configurations checked go this far past the grasp width
_GRIPPER_TABLE_POINTS = 12  # gripper configurations measured from open to closed
_GRIPPER_MAX_SETTLE_S = 1.0  # s of free-air closing per configuration, at most (until the fingers rest)
_GRIPPER_REST_SPEED = 1e-3  # rad/s of the finger driver: at rest
_PAD_OVERHANG = 0.002  # a pad may overhang the part's end by this much (m)
REGRASP_OPEN_MARGIN = 0.012  # m: a regrasp opens this much wider than the part, not fully (neighbours)
_GRASP_SHIFTS = (0.0, 0.004, -0.004, 0.008, -0.008)  # m along the pads, tried in order
_POKE_FREE_STEPS = 5  # steps without pad contact after which the knock-out poke counts as done
INDUCED_FAILURE_FORCE_SCALE = 2.5  # of knock_out_force: the poker's force limit for an induced grasp failure
FAILURE_LIFT = 0.02  # m a regrasped component must rise before an induced grasp failure pushes it out
MAX_FAILURE_PUSHES = 3  # pushes of one induced failure, each FAILURE_LIFT higher, while the part stays held
_SLIP_PRIORITY = 10  # added to the pads' contact priority during a slip: theirs is the contact's friction
_POKE_BISECTIONS = 12  # force resolution of the knock-out poke: limit / 2**12 (~0.02 N of 100 N)


@dataclass(frozen=True)
class GraspPlan:
    pose: np.ndarray  # (6,) TCP
    open_width_m: float | None  # pad gap to open to before the descent (None: fully)
    # the gripper descends and closes there touching nothing but the part (False: none does; None: not checked)
    clear: bool | None


@dataclass
class _Push:
    body: int
    force: np.ndarray  # (3,) N, base frame: the largest push
    until: float  # sim time
    speed: float  # m/s relative to the TCP: the pusher's
    ends_out_of_fingers: bool = True  # the fixed knock-out's poke stops once the part is out; a drawn push does not
    applied: float = 0.0  # N along the push direction, last step
    free_steps: int = 0  # consecutive steps without a pad touching the part


class SimCell:
    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        self._tasks: dict[str, Task] = {"cpu": CpuTask(), "ram": RamTask()}
        spec = build_spec(self.config, list(self._tasks.values()))
        self.model = spec.compile()
        if self.config.render_proxy_cell_m > 0.0:
            add_render_proxies(spec, self.model, self.config.render_proxy_min_faces, self.config.render_proxy_cell_m,
                               COLLISION_GROUP)
            self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        for task in self._tasks.values():
            task.bind(self.model)
        self._arm = ArmController(self.model, self.config)
        self._period_steps = 1
        self._gripper_act = self.model.actuator(GRIPPER_ACTUATOR).id
        self._gripper_driver_dof = self.model.joint(GRIPPER_DRIVER_JOINT).dofadr[0]
        self._gap_adr = self.model.sensor(PAD_GAP_SENSOR).adr[0]
        self._tcp = self.model.site(TCP_SITE).id
        self._left_pads = {self.model.geom(n).id for n in LEFT_PADS}
        self._right_pads = {self.model.geom(n).id for n in RIGHT_PADS}
        # per geom id: a pad of either finger, a geom of the current task's component (set at reset)
        self._left_pad_geom = np.isin(np.arange(self.model.ngeom), sorted(self._left_pads))
        self._right_pad_geom = np.isin(np.arange(self.model.ngeom), sorted(self._right_pads))
        self._component_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._renderer = CameraRenderer(self.model, (WRIST_CAMERA, SIDE_CAMERA))
        self._render_thread: RenderThread | None = None
        home, ok = self._arm.solve(HOME_TCP, _SEED_Q)
        if not ok:
            raise SceneError("home pose unreachable")
        self.home_q = home
        self._task: Task = self._tasks["ram"]
        self._placement: Placement | None = None
        self._gripper_cmd = 0.0
        self._pushes: list[_Push] = []
        self._perturbed = False  # a knock-out, push or slip since the reset (ground truth for benchmarks)
        self._pad_geoms = np.array(sorted(self._left_pads | self._right_pads))
        self._pad_friction = self.model.geom_friction[self._pad_geoms].copy()  # as built: a slip scales it
        self._pad_priority = self.model.geom_priority[self._pad_geoms].copy()
        self._fail_next_grasp = False  # armed by induce_grasp_failure(), fires at the next close
        self._fail_every_grasp = False  # induce_grasp_failure(every=True): every close fails
        self._failure_pending = False  # the close happened: push the component out once it leaves its seat
        self._failure_pushes = 0  # pushes made for the pending induced failure
        self._failure_free_steps = 0  # consecutive steps since its last push without a pad on the part
        self._failure_close_z = 0.0  # component height at that close
        self._failure_from_seat = True  # closed on it in its seat
        self._robot_root = self.model.body_rootid[self.model.site_bodyid[self._tcp]]
        m = self.model
        ends = np.append(m.jnt_qposadr[1:], m.nq)  # a joint's qpos runs up to the next joint's
        self._scene_qpos = np.concatenate([  # qpos of everything but the robot (parts, lever, bracket)
            np.arange(m.jnt_qposadr[j], ends[j]) for j in range(m.njnt)
            if m.body_rootid[m.jnt_bodyid[j]] != self._robot_root] or [np.zeros(0, dtype=int)])
        self._free_grasp: tuple[bytes, GraspPlan] | None = None  # (scene qpos key, the free grasp planned)
        self._clearance_data = mujoco.MjData(self.model)  # scratch scene of the regrasp clearance check
        self._arm_qpos = np.array([m.joint(n).qposadr[0] for n in ARM_JOINTS])
        self._gripper_qpos = np.concatenate([  # qpos of the gripper's joints (the robot's but the arm's)
            np.arange(m.jnt_qposadr[j], ends[j]) for j in range(m.njnt)
            if m.body_rootid[m.jnt_bodyid[j]] == self._robot_root and m.jnt_qposadr[j] not in self._arm_qpos])
        self._gripper_table: list[tuple[float, np.ndarray]] | None = None  # see _gripper_configs
        free_gaps = np.array([gap for gap, _ in self._gripper_configs()])
        self._free_gaps = (np.linspace(0.0, 1.0, len(free_gaps)), free_gaps)
        # the echo's counts span the pad gap from fully open to the pads touching
        self.gripper_echo = GripperEcho(GripperCalibration(open_width_m=free_gaps[0], closed_width_m=0.0),
                                        EchoConfig(empty_gap_m=self.config.gripper_empty_width))
        cfg = self.config
        drive = DriveConfig(speed_ctrl_s=cfg.gripper_speed / free_gaps[0] * cfg.gripper_ctrl_max,
                            lead_ctrl=cfg.gripper_reference_lead)
        self._finger_drive = FingerDrive(drive, cfg.timestep)
        act = m.actuator(self._gripper_act)
        self._fingers_ctrl_per_length = -float(act.biasprm[1]) / float(act.gainprm[0])  # where the servo rests

    # --- episode ---------------------------------------------------------------------------------

    def reset(self, task: TaskName, placement: Placement) -> None:
        if task not in self._tasks:
            raise SimError(f"unknown task {task!r}; have {sorted(self._tasks)}")
        mujoco.mj_resetData(self.model, self.data)
        for name, t in self._tasks.items():
            t.place(self.model, self.data, placement if name == task else None)
        self._task, self._placement = self._tasks[task], placement
        self._pregrasp = self._task.pregrasp_pose(placement)
        self._component_geom = np.isin(np.arange(self.model.ngeom), sorted(self._task.component_geoms))
        self._arm.set_state(self.data, self.home_q)
        self._arm.hold(self.home_q)
        self._pushes.clear()
        self._perturbed = False
        self._restore_grip()
        self._free_grasp = None
        self._fail_next_grasp = False
        self._fail_every_grasp = False
        self._failure_pending = False
        self.gripper_echo = GripperEcho(self.gripper_echo.calibration, self.gripper_echo.config)
        self._finger_drive.reset()
        self.set_gripper(0.0)
        mujoco.mj_forward(self.model, self.data)
        self.step(int(round(SETTLE_TIME / self.config.timestep)))

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def task(self) -> Task:
        return self._task

    @property
    def placement(self) -> Placement | None:
        return self._placement

    def set_control_period(self, period_s: float) -> None:
        """The control period of whoever sets the targets (the bridge's), a whole number of physics steps:
        what :meth:`step` runs by default."""
        steps = round(period_s / self.config.timestep)
        if steps < 1 or abs(steps * self.config.timestep - period_s) > 1e-9:
            raise SimError(f"control period {period_s} s is not a whole number of {self.config.timestep} s "
                           "physics steps")
        self._period_steps = steps

    def step(self, n: int | None = None) -> None:
        """One control period for the targets set before it: ``n`` physics steps, by default the control
        period's (:meth:`set_control_period`; one physics step unless set)."""
        if n is None:
            n = self._period_steps
        self._arm.begin_period(n)
        for _ in range(n):
            self._arm.apply(self.data)
            self._apply_pushes()
            fingers = self._fingers_ctrl_per_length * float(self.data.actuator_length[self._gripper_act])
            self.data.ctrl[self._gripper_act] = self._finger_drive.step(fingers)
            mujoco.mj_step(self.model, self.data)
            self._update_gripper_echo()

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters that fired (name -> count); empty in a healthy run."""
        return {
            mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(self.data.warning) if w.number > 0
        }

    # --- arm -------------------------------------------------------------------------------------

    def tcp_pose(self) -> np.ndarray:
        d = self.data
        return np.concatenate([d.site_xpos[self._tcp], P.matrix_to_rotvec(d.site_xmat[self._tcp].reshape(3, 3))])

    def commanded_tcp_pose(self) -> np.ndarray:
        """TCP pose (6,) of the current joint target (where the arm is being servoed to)."""
        return self._arm.tcp_pose(self._arm.q_target)

    def joint_positions(self) -> np.ndarray:
        return self._arm.joint_positions(self.data)

    def joint_velocities(self) -> np.ndarray:
        return self._arm.joint_velocities(self.data)

    def set_tcp_target(self, pose: np.ndarray, velocity: np.ndarray | None = None, jump: bool = False) -> bool:
        """IK to ``pose`` (6,); False (and the arm holds its last target) when unreachable by a motion the
        arm can make (``jump``: any joint configuration, for probes that then step the physics there)."""
        return self._arm.set_tcp_target(pose, self.time, velocity, jump)

    def set_joint_target(self, q: np.ndarray, qd: np.ndarray | None = None) -> bool:
        return self._arm.set_joint_target(q, qd)

    def home(self, timeout_s: float = 10.0) -> bool:
        """Move (physically, by stepping) to the home joint configuration at a bounded joint speed."""
        start = self._arm.q_target.copy()
        span = float(np.max(np.abs(self.home_q - start)))
        duration = max(span / HOME_JOINT_SPEED, self.config.timestep)
        t0 = self.time
        while self.time - t0 < min(duration, timeout_s):
            s = (self.time - t0) / duration
            self._arm.set_joint_target(start + (self.home_q - start) * s, (self.home_q - start) / duration)
            self.step()
        self._arm.hold(self.home_q)
        self.step(int(round(SETTLE_TIME / self.config.timestep)))
        return bool(np.max(np.abs(self.joint_positions() - self.home_q)) < 1e-2)

    # --- gripper ---------------------------------------------------------------------------------

    def set_gripper(self, command: float) -> None:
        """0 open .. 1 closed (position command of the 2F-85)."""
        command = float(np.clip(command, 0.0, 1.0))
        if (self._fail_next_grasp or self._fail_every_grasp) and command >= self.config.gripper_closed_command:
            self._fail_next_grasp = False
            self._failure_pending, self._failure_pushes, self._failure_free_steps = True, 0, 0
            self._failure_close_z = self._component_z()
            self._failure_from_seat = not self._task.out_of_seat(self.data)
        if command < self._gripper_cmd:
            self._restore_grip()  # opening: a slip's lost grip ends with the grip
        self._gripper_cmd = command
        self._finger_drive.request(command * self.config.gripper_ctrl_max)
        self.gripper_echo.request(command, float(np.interp(command, *self._free_gaps)))

    def gripper_command(self) -> float:
        return self._gripper_cmd

    def gripper_width(self) -> float:
        """The pad gap (m) as the 2F-85 reports it: its position echo in counts, through the calibration."""
        return self.gripper_echo.width_m

    def object_detected(self) -> bool:
        """gOBJ 2: the fingers stopped on something while closing (latched, see ``gripper_echo``)."""
        return self.gripper_echo.object_detected

    def pad_gap(self) -> float:
        """True gap between the pads, m (geomdist sensor): privileged, for ground truth and tests."""
        return float(max(self.data.sensordata[self._gap_adr], 0.0))

    def _update_gripper_echo(self) -> None:
        self.gripper_echo.update(self.pad_gap(), float(self.data.qvel[self._gripper_driver_dof]))

    # --- ground truth ----------------------------------------------------------------------------

    def truth(self) -> dict:
        pads = self._grasp_contacts()
        return {**self._task.truth(self.model, self.data, pads),
                "component_touched": pads.left or pads.right,  # by either pad: not yet out of the fingers
                "component_perturbed": self._perturbed}

    def pregrasp_pose(self) -> np.ndarray:
        if self._placement is None:
            raise SimError("reset() first")
        return self._pregrasp.copy()

    def grasp_pose(self) -> np.ndarray:
        """TCP pose (6,) that grasps the active component where it lies now (privileged: for the
        scripted corrector's regrasp). In its seat: the reference skill's pick pose."""
        return self.grasp_plan().pose

    def grasp_plan(self, check_clearance: bool = True) -> GraspPlan:
        """The regrasp of the active component where it lies now (privileged: the scripted corrector's):
        the pose, how wide to open for it, and whether the gripper reaches it clear of everything else.
        In its seat: the reference skill's pick pose; in the fingers: where it is. Without
        ``check_clearance``, out of its seat: the component's grasp pose, neither opening nor clearance planned."""
        if self._placement is None:
            raise SimError("reset() first")
        pose = self._task.grasp_pose(self.data)
        if not self._task.out_of_seat(self.data) or self._grasp_contacts().both:
            return GraspPlan(pose, None, True)  # nothing to check
        if not check_clearance:
            return GraspPlan(pose, None, None)
        # The clearance check costs up to tens of ms: reuse the answer while nothing but the robot moved.
        key = np.round(self.data.qpos[self._scene_qpos], 5).tobytes()
        if self._free_grasp is None or self._free_grasp[0] != key:
            self._free_grasp = (key, self._clear_free_grasp(pose))
        plan = self._free_grasp[1]
        return GraspPlan(plan.pose.copy(), plan.open_width_m, plan.clear)

    def _clear_free_grasp(self, best: np.ndarray) -> GraspPlan:
        """Among the free grasps of the (single-box) component, the first the gripper descends to, opened
        ``REGRASP_OPEN_MARGIN`` wider than the part, and closes at without touching anything but the part
        (the opened bracket, the lever, a wall; see ``_fingers_clear``); ``best``, not clear, if none."""
        comp = self._task.component_geoms
        if len(comp) != 1:
            return GraspPlan(best, None, True)  # not a box: not planned here, tried as it is
        geom = next(iter(comp))
        if self.model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_BOX:
            return GraspPlan(best, None, True)
        body = self.model.geom_bodyid[geom]
        pose = np.concatenate([self.data.xpos[body], P.matrix_to_rotvec(self.data.xmat[body].reshape(3, 3))])
        half = np.asarray(self.model.geom_size[geom], dtype=float)
        box = self.data.xmat[body].reshape(3, 3)
        for candidate, width in free_grasp_candidates(pose, tuple(half), best):
            tool_x = P.rotvec_to_matrix(candidate[3:6])[:, 0]
            length = float(np.abs(box.T @ tool_x) @ half)  # half length of the part under the pads
            room = max(length - _FINGER_HALF_WIDTH + _PAD_OVERHANG, 0.0)
            for shift in _GRASP_SHIFTS:  # off-centre along the pads, as far as the pads stay on the part
                if abs(shift) > room:
                    continue
                shifted = candidate.copy()
                shifted[:3] += tool_x * shift
                if self._fingers_clear(shifted, width, body):
                    return GraspPlan(shifted, self._regrasp_opening(width), True)
        return GraspPlan(best, None, False)

    def _regrasp_opening(self, width: float) -> float:
        """Pad gap (m) to open to for a regrasp across ``width``: the margin wider, at most fully open."""
        return min(width + REGRASP_OPEN_MARGIN, self._gripper_configs()[0][0])

    def _fingers_clear(self, pose: np.ndarray, width: float, component_body: int) -> bool:
        """The whole gripper, not only its fingertips, touches nothing but the part on the regrasp: open
        on the vertical descent from ``_DESCENT_START`` above ``pose`` down to it, then closing there
        to ``width``. The 2F-85's finger linkage (couplers, spring links) reaches ~75 mm out from the
        TCP and up to ~100 mm above it, so an obstacle beside the part (an opened CPU lever standing up)
        can meet a coupler high above the pads. Checked on a scratch copy of the scene: the arm at the IK
        solution of each pose, the gripper in configurations measured closing in free air (a gripper
        that would collide there lands on the obstacle, deflects the arm and closes off-centre)."""
        m = self.model
        scratch = self._clearance_data
        scratch.qpos[:] = self.data.qpos
        scratch.mocap_pos[:], scratch.mocap_quat[:] = self.data.mocap_pos, self.data.mocap_quat
        q = self._arm.q_target
        descent = [pose.copy() for _ in _DESCENT_CHECKS]
        for p, dz in zip(descent, _DESCENT_CHECKS, strict=True):
            p[2] += dz
        configs = self._gripper_configs()
        opening = self._regrasp_opening(width)
        open_q = [g for gap, g in configs if gap >= opening - 1e-9][-1]  # the narrowest as wide as the opening
        closing = [g for gap, g in configs if gap >= width - _CLOSE_CHECK_MARGIN]
        for p, fingers in [(p, [open_q]) for p in descent[:-1]] + [(descent[-1], closing)]:
            q, ok = self._arm.solve(p, q)
            if not ok:
                return False
            scratch.qpos[self._arm_qpos] = q
            for g in fingers:
                scratch.qpos[self._gripper_qpos] = g
                mujoco.mj_kinematics(m, scratch)
                mujoco.mj_collision(m, scratch)
                for c in scratch.contact[: scratch.ncon]:
                    if c.dist > -_FINGER_CLEARANCE:
                        continue
                    b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
                    robot1, robot2 = m.body_rootid[b1] == self._robot_root, m.body_rootid[b2] == self._robot_root
                    if robot1 == robot2:
                        continue  # the scene against itself (the part on the board) or the robot's own
                    other = b2 if robot1 else b1
                    if other != component_body:
                        return False
        return True

    def _gripper_configs(self) -> list[tuple[float, np.ndarray]]:
        """(pad gap m, gripper joint qpos) from open to closed (commands evenly spaced over 0..1), where
        the fingers come to rest in free air: the arm at home, on a scratch copy of the model (the parts
        parked), measured once. The regrasp's clearance check closes through these configurations, and
        the simulated 2F-85 reports the fingers at one of these gaps as at the requested position."""
        if self._gripper_table is None:
            m = self.model
            d = mujoco.MjData(m)
            d.qpos[self._arm_qpos] = self.home_q
            d.ctrl[self._arm._act] = self.home_q
            table = []
            for command in np.linspace(0.0, 1.0, _GRIPPER_TABLE_POINTS):
                d.ctrl[self._gripper_act] = command * self.config.gripper_ctrl_max
                still = 0
                for _ in range(int(round(_GRIPPER_MAX_SETTLE_S / float(m.opt.timestep)))):
                    mujoco.mj_step(m, d)
                    still = still + 1 if abs(d.qvel[self._gripper_driver_dof]) < _GRIPPER_REST_SPEED else 0
                    if still >= 10:
                        break
                table.append((float(max(d.sensordata[self._gap_adr], 0.0)), d.qpos[self._gripper_qpos].copy()))
            self._gripper_table = table
        return self._gripper_table

    def _grasp_contacts(self) -> GraspContacts:
        ncon = self.data.ncon
        if not ncon:
            return GraspContacts()
        g1, g2 = self.data.contact.geom[:ncon].T
        on_component = self._component_geom[g1] | self._component_geom[g2]
        return GraspContacts(left=bool(np.any(on_component & (self._left_pad_geom[g1] | self._left_pad_geom[g2]))),
                             right=bool(np.any(on_component & (self._right_pad_geom[g1] | self._right_pad_geom[g2]))))

    # --- cameras ---------------------------------------------------------------------------------

    def render(self, camera: CameraName, width: int | None = None, height: int | None = None) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of the wrist or side camera."""
        w = width or self.config.image_width
        h = height or self.config.image_height
        return self._renderer.render(self.data, camera, w, h, self.config.render_mode)

    def render_async(self, payload: object = None, width: int | None = None, height: int | None = None) -> None:
        """Capture both cameras now and render them on the render thread (started on first use);
        ``rendered`` hands the images back with ``payload``."""
        if self._render_thread is None:
            self._render_thread = RenderThread(self.model, (WRIST_CAMERA, SIDE_CAMERA), self.config.render_mode,
                                               cull=self.config.render_frustum_cull)
        self._render_thread.submit(self.data, width or self.config.image_width, height or self.config.image_height,
                                   payload)

    def warm_render(self, width: int | None = None, height: int | None = None) -> None:
        """Start the render thread and draw a frame of every camera now: its GL context, the upload of
        the meshes and the rasteriser's first frame take ~0.3 s here, which would otherwise hold up the
        first observation a policy waits for."""
        self.render_async(None, width, height)
        self.rendered(wait=True)

    def rendered(self, wait: bool = False) -> list[tuple[object, dict[str, np.ndarray]]]:
        """``(payload, {camera: rgb})`` of the finished ``render_async`` calls, oldest first."""
        return [] if self._render_thread is None else self._render_thread.finished(wait)

    def close(self) -> None:
        self._renderer.close()
        if self._render_thread is not None:
            self._render_thread.close()
            self._render_thread = None

    # --- perturbations ---------------------------------------------------------------------------

    def knock_out(self, force_n: float | None = None, duration_s: float | None = None) -> None:
        """Push the component out of the fingers along the tool's approach axis (out past the tips)."""
        force = self.config.knock_out_force if force_n is None else force_n
        duration = self.config.knock_out_duration if duration_s is None else duration_s
        approach = self.data.site_xmat[self._tcp].reshape(3, 3)[:, 2]
        body = self.model.body(self._task.component_body).id
        self._pushes.append(_Push(body=body, force=force * approach, until=self.time + duration,
                                  speed=self.config.knock_out_max_speed))
        self._perturbed = True

    def push(self, direction_tool, speed_m_s: float, stroke_m: float, force_n: float) -> None:
        """A drawn push on the component: a pusher moving at ``speed_m_s`` relative to the TCP along
        ``direction_tool`` (tool frame) for ``stroke_m`` of its travel, with at most ``force_n``. It does
        not stop when the part leaves the fingers, nor push harder when it stays."""
        d = np.asarray(direction_tool, dtype=float)
        d = self.data.site_xmat[self._tcp].reshape(3, 3) @ (d / max(float(np.linalg.norm(d)), 1e-12))
        body = self.model.body(self._task.component_body).id
        self._pushes.append(_Push(body=body, force=force_n * d, until=self.time + stroke_m / speed_m_s,
                                  speed=speed_m_s, ends_out_of_fingers=False))
        self._perturbed = True

    def loosen_grip(self, friction_scale: float) -> None:
        """A loss of grip: the sliding friction between the pads and the component scaled by
        ``friction_scale`` until the gripper next opens (or the cell resets). A contact takes the larger
        of its two geoms' friction, so the pads get priority over the part while it lasts."""
        m = self.model
        part = np.flatnonzero(m.geom_bodyid == m.body(self._task.component_body).id)
        grip = max(float(m.geom_friction[part, 0].max(initial=0.0)), float(self._pad_friction[:, 0].max()))
        m.geom_friction[self._pad_geoms, 0] = friction_scale * grip
        m.geom_priority[self._pad_geoms] = self._pad_priority + _SLIP_PRIORITY
        self._perturbed = True

    def _restore_grip(self) -> None:
        self.model.geom_friction[self._pad_geoms] = self._pad_friction
        self.model.geom_priority[self._pad_geoms] = self._pad_priority

    def induce_grasp_failure(self, every: bool = False) -> None:
        """The next grasp (``every``: each grasp until reset) fails: once the component leaves its seat
        in the fingers, it is pushed out."""
        self._fail_next_grasp = True
        self._fail_every_grasp = every

    def _failure_due(self) -> bool:
        """The closed-on component is being lifted: out of its seat (closed on in the seat), or risen
        ``FAILURE_LIFT`` above where it lay at the close (a regrasp of a part already out of its seat:
        high enough that the push can take it out of the fingers, not jam it against the board)."""
        if not (self._failure_pending and self._task.out_of_seat(self.data)):
            return False
        if self._failure_from_seat:
            return True
        return self._component_z() - self._failure_close_z > FAILURE_LIFT

    def _component_z(self) -> float:
        return float(self.data.xpos[self.model.body(self._task.component_body).id][2])

    def _apply_pushes(self) -> None:
        if self._failure_pushes and not self._pushes and self._failure_pending:
            # Out of the fingers once no pad has touched it for a few steps: a part pushed through the pads
            # loses one pad's contact, or both for a step, and may still be held.
            touched = self._grasp_contacts()
            self._failure_free_steps = 0 if (touched.left or touched.right) else self._failure_free_steps + 1
            if self._failure_free_steps >= _POKE_FREE_STEPS:
                self._failure_pending = False  # the induced failure happened
        if self._failure_due():
            # An induced failure must fail: a regrasp can hold harder than the skill's grasp in the seat,
            # and a part pushed against the board may stay in the fingers; then it is pushed again
            # FAILURE_LIFT higher, at most MAX_FAILURE_PUSHES times.
            self._failure_pushes += 1
            self._failure_pending = self._failure_pushes < MAX_FAILURE_PUSHES
            self._failure_free_steps = 0
            self._failure_from_seat = False
            self._failure_close_z = self._component_z()
            self.knock_out(force_n=INDUCED_FAILURE_FORCE_SCALE * self.config.knock_out_force)
        xfrc = self.data.xfrc_applied
        for push in self._pushes:
            xfrc[push.body, :3] = 0.0
        if not self._pushes:
            return
        tcp = self.data.site_xpos[self._tcp]
        release = self.config.knock_out_release_distance
        in_fingers = self._grasp_contacts()
        for p in self._pushes:
            p.free_steps = 0 if (in_fingers.left or in_fingers.right) else p.free_steps + 1
        # Out of the fingers: past the release distance, or no pad contact for a while (a part sliding
        # through the pads loses contact for single steps).
        self._pushes = [
            p
            for p in self._pushes
            if p.until > self.time
            and (not p.ends_out_of_fingers
                 or (np.linalg.norm(self.data.xpos[p.body] - tcp) < release and p.free_steps < _POKE_FREE_STEPS))
        ]
        for push in self._pushes:
            xfrc[push.body, :3] += self._poke(push)

    def _poke(self, push: _Push) -> np.ndarray:
        """A poker with a force limit that moves the part at the push's speed relative to the TCP,
        like a rod driven at that speed: it pushes with the force (at most the limit) that brings the
        part's speed after this step to the poker's speed, and with none once the part is faster (a
        poker cannot pull). The force is found implicitly: the constrained dynamics of this step
        (``mj_forward``, grip friction included) are evaluated for trial forces, so the step in which
        the grip lets go does not get the full breakaway force (which would shoot a 30 g part at metres
        per second through the board) but just what keeps it at the poker's speed."""
        limit = float(np.linalg.norm(push.force))
        direction = push.force / max(limit, 1e-12)
        target = push.speed
        xfrc = self.data.xfrc_applied[push.body, :3]
        base = xfrc.copy()  # other pushes on the same body, this step
        relative = None

        def speed_after(force: float) -> float:
            nonlocal relative
            xfrc[:] = base + force * direction
            mujoco.mj_forward(self.model, self.data)
            if relative is None:  # (3, nv) part minus TCP linear velocity, at this step's positions
                relative = self._relative_jacobian(push.body)
            qvel_next = self.data.qvel + self.data.qacc * self.model.opt.timestep
            return float(direction @ (relative @ qvel_next))

        lo, hi = 0.0, limit
        if speed_after(lo) >= target:
            hi = lo
        elif speed_after(hi) <= target:
            lo = hi
        else:
            for _ in range(_POKE_BISECTIONS):
                mid = 0.5 * (lo + hi)
                if speed_after(mid) > target:
                    hi = mid
                else:
                    lo = mid
        xfrc[:] = base
        push.applied = lo
        return push.applied * direction

    def _relative_jacobian(self, body: int) -> np.ndarray:
        """(3, nv) Jacobian of the part's origin velocity relative to the TCP's, base frame."""
        jac_body, jac_tcp = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jacBody(self.model, self.data, jac_body, None, body)
        mujoco.mj_jacSite(self.model, self.data, jac_tcp, None, self._tcp)
        return jac_body - jac_tcp
