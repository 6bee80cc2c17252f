"""Motion limits of the Cartesian executor: one frozen config, validated on construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from services.robot_bridge.motion.errors import InvalidLimits


@dataclass(frozen=True)
class MotionLimits:
    """Bounds every setpoint stream obeys. Linear quantities are norms of the TCP's base-frame vectors."""

    max_linear_speed: float = 0.25  # m/s, cap on any waypoint speed and on servo tracking speed
    max_linear_accel: float = 3.0  # m/s^2, cap on any waypoint accel and on servo tracking accel
    max_linear_jerk: float = 15.0  # m/s^3, jerk of the path parameter and of servo tracking
    max_angular_speed: float = 1.0  # rad/s, servo tracking cap on |omega|
    max_angular_accel: float = 6.0  # rad/s^2, servo tracking and blend-corner cap
    max_angular_jerk: float = 60.0  # rad/s^3, servo tracking jerk cap
    rotation_radius: float = 0.1  # m, path metric: 1 rad of rotation counts as this many metres of path
    blend_accel_share: float = 0.5  # of a waypoint's accel, the part left for the corner's lateral accel
    blend_jerk_share: float = 0.5  # of the jerk limit, the part left for the corner's lateral jerk
    servo_min_step_dt: float = 0.01  # s, shortest accepted servo step (100 Hz policies)
    servo_max_step_dt: float = 0.5  # s, longest accepted servo step (2 Hz policies)
    servo_max_step_translation: float = 0.02  # m, largest accepted |[dx,dy,dz]| of one servo step
    servo_max_step_rotation: float = 0.2  # rad, largest accepted |[drx,dry,drz]| of one servo step
    resync_distance: float = 0.01  # m, tracking error (setpoint vs measured) beyond which a command starts at measured
    resync_angle: float = 0.05  # rad, the same for orientation
    gripper_dwell: float | None = None  # s, continue after a gripper action without a settle report; None: wait

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "gripper_dwell":
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise InvalidLimits(f"{f.name} must be a finite positive number, got {value!r}")
        if self.blend_accel_share >= 1.0 or self.blend_jerk_share >= 1.0:
            raise InvalidLimits("blend shares must be below 1")
        if self.servo_min_step_dt > self.servo_max_step_dt:
            raise InvalidLimits("servo_min_step_dt exceeds servo_max_step_dt")
