"""Typed, frozen configuration of the simulated cell."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

RenderMode = Literal["collision", "visual"]


class SimConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    # Physics (set once at scene level; the vendored models' own options are overridden).
    timestep: float = Field(0.002, gt=0.0, le=0.01)  # s per physics step
    impratio: float = Field(10.0, ge=1.0)  # friction-to-normal impedance ratio; stops grasp creep (menagerie #235)
    noslip_iterations: int = Field(0, ge=0)  # 0 = off; 3 removes the residual creep at ~-30 % speed
    solver_iterations: int = Field(50, ge=1)  # Newton iterations per step
    pad_condim: int = Field(4, ge=3)  # 4 adds torsional friction at the pads so thin plates do not pivot

    # Arm control.
    ik_damping: float = Field(1e-3, gt=0.0)  # damped least squares lambda (rad / m units)
    ik_iterations_per_call: int = Field(4, ge=1)  # warm-started iterations while tracking a moving target
    ik_max_iterations: int = Field(60, ge=1)  # iterations allowed for a far jump before declaring failure
    ik_position_tolerance: float = Field(2e-4, gt=0.0)  # m, converged when below
    ik_orientation_tolerance: float = Field(2e-3, gt=0.0)  # rad, converged when below
    ik_max_step: float = Field(0.2, gt=0.0)  # rad, largest joint change per IK iteration
    # rad/s: a streamed target whose IK solution moves a joint faster than this is unreachable (the
    # UR5e's joints reach pi rad/s; a real controller stops the arm). Near full stretch the IK can find
    # the other elbow configuration for the next setpoint: without this the arm flipped to it.
    max_joint_speed: float = Field(3.3, gt=0.0)
    max_joint_start_step: float = Field(0.1, gt=0.0)  # rad: the same for a stream's first target
    # The Menagerie UR5e joint servos (kp 2000 / 500 N m/rad, kv 400 / 100 N m s/rad) are overdamped with
    # a slow pole at kp/kv = 5/s: an integral loop on top of them rings (two poles at ~2.7 Hz, damping
    # ratio ~0.15 with 60/s) and the arm keeps moving at 0.01-0.03 rad/s for most of a second after a
    # stop. The stiffness is scaled by this factor (kv kept): the slow pole moves to ~20/s and the PD
    # stays overdamped for the largest joint inertia of the arm (4.4 kg m^2 at the shoulder, stretched).
    servo_stiffness_scale: float = Field(4.0, ge=1.0, le=4.5)
    # Integral action (1/s) makes the arm stiff under contact loads, like a real UR's position control.
    # Below the servo's slow pole (~20/s, see above): s^2 + 20 s + 20 k, damping ratio ~0.7 at 10/s, so a
    # stop does not ring. At 5/s (damping 1) the arm gave way enough under contact that a RAM module
    # started 3 mm across its slot no longer jammed (measured before the 2F-85 drive below, with which it
    # is placed from 3 mm and jams from 3.5: tests/integration/test_bridge_tasks.py).
    servo_integral_gain: float = Field(10.0, ge=0.0)
    # rad of ctrl offset at the Menagerie gains (100 N m on the big joints, 25 N m on the wrist); the
    # same torque at the scaled stiffness
    servo_integral_limit: float = Field(0.05, ge=0.0)
    # A target stream that ends (no new target for a control period: a stop, an estop, a dead stream)
    # decelerates from its last velocity like a UR's servoStop: at this tool deceleration (m/s^2, the
    # ur-rtde default) and at most this on any joint (rad/s^2), then holds.
    servo_stop_decel: float = Field(10.0, gt=0.0)
    servo_stop_joint_decel: float = Field(40.0, gt=0.0)
    gravity_compensation: bool = True  # cancel gravity on arm and gripper bodies (qfrc through actuators)

    # Gripper.
    gripper_ctrl_max: float = Field(255.0, gt=0.0)  # actuator ctrl at command 1.0 (fully closed)
    # The 2F-85's own drive (sim/gripper_echo.py FingerDrive): the fingers' reference moves at this pad
    # gap speed (m/s; rSP 255, the bridge's setting, is 150 mm/s), at most gripper_reference_lead (ctrl
    # units, 0.33 mm of gap each) ahead of the fingers, on the Menagerie finger servo made this much
    # stiffer (same force limit): its force saturates within 0.5 mm of the reference, so a part is held
    # with the full force at any width, and freed fingers move on at once.
    gripper_speed: float = Field(0.15, gt=0.0)
    gripper_reference_lead: float = Field(8.0, gt=0.0)
    gripper_servo_stiffness_scale: float = Field(10.0, ge=1.0)
    gripper_empty_width: float = Field(0.0015, ge=0.0)  # m, pad gap below this = closed on nothing
    gripper_closed_command: float = Field(0.5, ge=0.0, le=1.0)  # commands above this count as "closing"

    # Rendering.
    image_width: int = Field(256, ge=16)  # default render width (pixels)
    image_height: int = Field(256, ge=16)  # default render height (pixels)
    render_mode: RenderMode = "collision"  # collision geoms only (fast) or visual meshes
    render_frustum_cull: bool = True  # leave each camera's unseen geoms out of its frame (same pixels, faster)
    # Collision meshes of at least render_proxy_min_faces faces are drawn from a copy simplified on a
    # grid of render_proxy_cell_m (m): the 2F-85's base and mount, 56k triangles, at 1 mm within 0.9 mm
    # of their shape and 14k triangles. Physics keeps the originals. 0 draws the originals.
    render_proxy_cell_m: float = Field(0.001, ge=0.0, le=0.01)
    render_proxy_min_faces: int = Field(5000, ge=4)
    wrist_fovy_deg: float = Field(58.0, gt=10.0, lt=170.0)  # vertical field of view, RealSense D435i-like
    side_fovy_deg: float = Field(45.0, gt=10.0, lt=170.0)  # vertical field of view of the fixed side camera
    wrist_incline_deg: float = Field(30.0, ge=0.0, le=80.0)  # camera tilt from the approach axis toward the fingers

    # Perturbations.
    knock_out_force: float = Field(100.0, gt=0.0)  # N, default push of knock_out(); the pads hold 40-80 N
    knock_out_duration: float = Field(0.2, gt=0.0)  # s, longest push
    knock_out_release_distance: float = Field(0.04, gt=0.0)  # m from the TCP: the push stops once it is out
    knock_out_max_speed: float = Field(0.5, gt=0.0)  # m/s relative to the TCP: a poke, not a shot (no tunnelling)
