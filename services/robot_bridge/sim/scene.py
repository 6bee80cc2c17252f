"""Scene composition: the Menagerie UR5e with the 2F-85 attached at its flange, a table, the fixture
board, the task fixtures, a TCP site, the wrist and side cameras, and the physics options (set here,
once, for the whole scene; the vendored models' own options would otherwise clash on attach).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from . import assets
from .config import SimConfig
from .frames import look_at_xyaxes
from .tasks.base import Task

ARM_PREFIX = "ur5e/"
GRIPPER_PREFIX = "gripper/"
ARM_JOINTS = tuple(
    ARM_PREFIX + n
    for n in (
        "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"
    )
)
ARM_ACTUATORS = tuple(
    ARM_PREFIX + n for n in ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
)
GRIPPER_ACTUATOR = GRIPPER_PREFIX + "fingers_actuator"
GRIPPER_DRIVER_JOINT = GRIPPER_PREFIX + "right_driver_joint"
GRIPPER_BASE_BODY = GRIPPER_PREFIX + "base"
LEFT_PADS = (GRIPPER_PREFIX + "left_pad1", GRIPPER_PREFIX + "left_pad2")
RIGHT_PADS = (GRIPPER_PREFIX + "right_pad1", GRIPPER_PREFIX + "right_pad2")
PAD_GAP_SENSOR = "pad_gap"
TCP_SITE = "tcp"
WRIST_CAMERA = "wrist"
SIDE_CAMERA = "side"

# The pinch point of the 2F-85, 145 mm from its base along the approach axis: between the pads
# when closed. Measured (lowest point of the pad boxes along the approach axis, below the TCP):
# 4.5 mm fully open, 13 mm at 58 mm width, 17.6 mm closed: the tips travel 13.1 mm over the stroke.
TCP_OFFSET = 0.145
FINGERTIP_BELOW_TCP_OPEN = 0.0045
FINGERTIP_BELOW_TCP_CLOSED = 0.0176
# (pad gap m, fingertip depth below the TCP m), measured: open, 58 mm, on a 40 mm part, on a 4 mm plate, closed.
_FINGERTIP_DEPTH_TABLE = ((0.0, 0.0176), (0.004, 0.0172), (0.040, 0.0155), (0.058, 0.013), (0.085, 0.0045))


def fingertip_below_tcp(width: float) -> float:
    """Depth (m) of the lowest fingertip point below the TCP along the approach axis, closed to ``width`` (m)."""
    gaps, depths = zip(*_FINGERTIP_DEPTH_TABLE, strict=True)
    return float(np.interp(width, gaps, depths))

TABLE_SIZE = (0.6, 0.6, 0.1)  # half extents, m; the table top is the z = 0 plane of the base frame
# Deep slabs: a box-box contact pushes a part out toward the side of the slab's centre it is on, so a
# part knocked out at several m/s (mm per step) must not get past a thin slab's centre and tunnel.
TABLE_CENTER = (0.15, -0.35)
# The floor under the table: a part knocked off the table comes to rest there, out of the arm's reach,
# as on a real cell. Drawn in no camera (geom group 5: neither the visual, collision nor proxied groups),
# so the cameras see what they always saw.
FLOOR_Z = -0.75
FLOOR_GROUP = 5
BOARD_CENTER = (0.10, -0.45)  # fixture board centre on the table, base frame
BOARD_HALF = (0.25, 0.20)
BOARD_THICKNESS = 0.012
BOARD_TOP_Z = BOARD_THICKNESS  # fixtures stand on this plane
BOARD_COLLISION_DEPTH = 0.1  # m the board's box extends down into the table (hidden there), see above

WRIST_CAMERA_EYE = np.array([0.075, 0.0, 0.025])  # in the gripper base frame: beside the flange
SIDE_CAMERA_EYE = np.array([0.62, -0.92, 0.50])  # base frame, fixed to the robot base's mount
SIDE_CAMERA_TARGET = np.array([0.12, -0.36, 0.12])

_ARM_COLLISION_RGBA = (0.75, 0.78, 0.82, 1.0)
_GRIPPER_COLLISION_RGBA = (0.15, 0.15, 0.15, 1.0)
_PAD_RGBA = (0.9, 0.45, 0.1, 1.0)


def build_spec(config: SimConfig, tasks: Sequence[Task]) -> mujoco.MjSpec:
    scene = mujoco.MjSpec()
    scene.modelname = "selfvla_cell"
    scene.compiler.degree = False
    _set_options(scene, config)
    _set_visual(scene)
    _add_environment(scene)
    _add_robot(scene, config)
    _add_cameras(scene, config)
    for task in tasks:
        task.build(scene)
    return scene


def _set_options(spec: mujoco.MjSpec, config: SimConfig) -> None:
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = config.impratio
    spec.option.noslip_iterations = config.noslip_iterations
    spec.option.iterations = config.solver_iterations


def _set_visual(spec: mujoco.MjSpec) -> None:
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]


def _add_environment(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    world.add_light(name="top", pos=[0.2, -0.4, 1.5], dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.5], castshadow=False)
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_SIZE),
        pos=[TABLE_CENTER[0], TABLE_CENTER[1], -TABLE_SIZE[2]],
        rgba=[0.55, 0.45, 0.35, 1.0],
    )
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0], pos=[0.0, 0.0, FLOOR_Z],
                   group=FLOOR_GROUP, rgba=[0.5, 0.5, 0.5, 1.0])
    world.add_geom(
        name="board",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[BOARD_HALF[0], BOARD_HALF[1], (BOARD_THICKNESS + BOARD_COLLISION_DEPTH) / 2.0],
        pos=[BOARD_CENTER[0], BOARD_CENTER[1], (BOARD_THICKNESS - BOARD_COLLISION_DEPTH) / 2.0],
        rgba=[0.2, 0.35, 0.25, 1.0],
        friction=[0.8, 0.005, 0.0001],
    )


def _add_robot(scene: mujoco.MjSpec, config: SimConfig) -> None:
    arm = mujoco.MjSpec.from_file(assets.model_path(assets.UR5E_XML))
    gripper = mujoco.MjSpec.from_file(assets.model_path(assets.GRIPPER_XML))
    for spec in (arm, gripper):
        _set_options(spec, config)  # identical options: attach has nothing to reconcile
        for key in list(spec.keys):
            spec.delete(key)
    # The Menagerie base body is rotated 180 deg about z; undo it so world frame == robot base frame.
    mount = scene.worldbody.add_frame(quat=[0.0, 0.0, 0.0, 1.0])
    mount.attach_body(arm.body("base"), ARM_PREFIX, "")
    scene.site(ARM_PREFIX + "attachment_site").attach_body(gripper.worldbody.first_body(), GRIPPER_PREFIX, "")

    gripper_base = scene.body(GRIPPER_BASE_BODY)
    gripper_base.add_site(name=TCP_SITE, pos=[0.0, 0.0, TCP_OFFSET], size=[0.004], rgba=[1, 0, 0, 0.5], group=5)
    for side in ("left", "right"):
        # Keep each finger parallel (menagerie issue 156): follower mirrors the spring link.
        scene.add_equality(
            type=mujoco.mjtEq.mjEQ_JOINT,
            name1=f"{GRIPPER_PREFIX}{side}_follower_joint",
            name2=f"{GRIPPER_PREFIX}{side}_spring_link_joint",
            data=np.array([0.0, -1.0, 0.0, 0.0, 0.0] + [0.0] * 7),
            solref=[0.005, 1.0],
            solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
        )
    for name in ARM_ACTUATORS:  # stiffer joint servos (SimConfig.servo_stiffness_scale), same damping
        actuator = scene.actuator(name)
        actuator.gainprm[0] *= config.servo_stiffness_scale
        actuator.biasprm[1] *= config.servo_stiffness_scale
    fingers = scene.actuator(GRIPPER_ACTUATOR)  # a stiffer finger servo, same force limit and damping
    fingers.gainprm[0] *= config.gripper_servo_stiffness_scale
    fingers.biasprm[1] *= config.gripper_servo_stiffness_scale
    for name in LEFT_PADS + RIGHT_PADS:
        pad = scene.geom(name)
        pad.condim = config.pad_condim
        pad.rgba = list(_PAD_RGBA)
    scene.add_sensor(
        name=PAD_GAP_SENSOR,
        type=mujoco.mjtSensor.mjSENS_GEOMDIST,
        objtype=mujoco.mjtObj.mjOBJ_GEOM,
        objname=LEFT_PADS[1],
        reftype=mujoco.mjtObj.mjOBJ_GEOM,
        refname=RIGHT_PADS[1],
        cutoff=0.2,
    )
    _style_robot(scene, config)


def _style_robot(scene: mujoco.MjSpec, config: SimConfig) -> None:
    for body in scene.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY):
        is_robot = body.name.startswith((ARM_PREFIX, GRIPPER_PREFIX))
        if not is_robot:
            continue
        if config.gravity_compensation:
            body.gravcomp = 1.0
        for geom in body.geoms:
            if geom.group == 3 and geom.name not in LEFT_PADS + RIGHT_PADS:
                gripper = body.name.startswith(GRIPPER_PREFIX)
                geom.rgba = list(_GRIPPER_COLLISION_RGBA if gripper else _ARM_COLLISION_RGBA)


def _add_cameras(scene: mujoco.MjSpec, config: SimConfig) -> None:
    incline = np.deg2rad(config.wrist_incline_deg)
    # Optical axis tilted from the approach axis (+z) toward the fingers; up in the image = the flange.
    forward = np.array([-np.sin(incline), 0.0, np.cos(incline)])
    scene.body(GRIPPER_BASE_BODY).add_camera(
        name=WRIST_CAMERA,
        pos=list(WRIST_CAMERA_EYE),
        xyaxes=look_at_xyaxes(WRIST_CAMERA_EYE, WRIST_CAMERA_EYE + forward, up=np.array([0.0, 0.0, -1.0])),
        fovy=config.wrist_fovy_deg,
    )
    scene.worldbody.add_camera(
        name=SIDE_CAMERA,
        pos=list(SIDE_CAMERA_EYE),
        xyaxes=look_at_xyaxes(SIDE_CAMERA_EYE, SIDE_CAMERA_TARGET),
        fovy=config.side_fovy_deg,
    )
