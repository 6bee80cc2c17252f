"""Jerk-limited Cartesian motion executor: blended paths (UR moveL semantics) and servo action chunks.

Pure logic: no Zenoh, no MuJoCo. Ruckig is used only for plain state-to-state problems, never with
``intermediate_positions`` (the community build sends those to a cloud API).
"""

from services.robot_bridge.motion.errors import InvalidChunk, InvalidLimits, InvalidPath, MotionError, PlanningFailed
from services.robot_bridge.motion.executor import DEFAULT_DT, MotionExecutor, MotionState, Setpoint
from services.robot_bridge.motion.limits import MotionLimits
from services.robot_bridge.motion.waypoint import PathWaypoint

__all__ = [
    "DEFAULT_DT", "InvalidChunk", "InvalidLimits", "InvalidPath", "MotionError", "MotionExecutor",
    "MotionLimits", "MotionState", "PathWaypoint", "PlanningFailed", "Setpoint",
]
