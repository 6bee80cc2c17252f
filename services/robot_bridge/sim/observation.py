"""What the simulated cell publishes besides the robot state: camera images (JPEG, as an observation
carries them) and the privileged ground truth (``sim/truth``, simulation only).

Nothing here imports MuJoCo: the functions take a cell (:class:`~services.robot_bridge.sim.cell.SimCell`
or anything with the same methods) and read it.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from pydantic import Field

from schemas.messages import CameraImage, GroundTruth
from services.common.config import Frozen


class CameraConfig(Frozen):
    # Camera names published in each observation, in order.
    names: tuple[str, ...] = ("wrist", "side")
    # Published image size (pixels).
    width: int = 256
    height: int = 256
    # JPEG quality of published images (OpenCV, 0-100).
    jpeg_quality: int = Field(90, ge=10, le=100)


def camera_image(camera: str, rgb: np.ndarray, quality: int, t_capture: float | None = None) -> CameraImage:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return CameraImage(camera=camera, width=rgb.shape[1], height=rgb.shape[0], jpeg=buf.tobytes(),
                       t_capture=t_capture)


def camera_images(sim: Any, cameras: CameraConfig) -> list[CameraImage]:
    """Every configured camera, rendered now and JPEG-encoded: what an observation carries."""
    return [camera_image(name, sim.render(name, cameras.width, cameras.height), cameras.jpeg_quality)
            for name in cameras.names]


def truth_message(sim: Any, seq: int, plan_grasp: bool = True) -> GroundTruth:
    """The privileged ground truth of the simulated cell, for the scripted operator and evaluation;
    without ``plan_grasp``, the regrasp is the component's grasp pose alone, its clearance not checked."""
    truth = sim.truth()
    tolerance = sim.task.tolerance
    grasp = sim.grasp_plan(check_clearance=plan_grasp)
    return GroundTruth(
        t=sim.time, seq=seq, task=sim.task.name,
        flags={k: bool(v) for k, v in truth.items() if isinstance(v, (bool, np.bool_))},
        component_pose=np.asarray(truth["component_pose"]).tolist(),
        pregrasp_pose=np.asarray(sim.pregrasp_pose()).tolist(),
        pregrasp_tolerance_m=tolerance.position_mm / 1000.0,
        pregrasp_tolerance_rad=float(np.deg2rad(tolerance.yaw_deg)),
        grasp_pose=np.asarray(grasp.pose).tolist(), grasp_open_width_m=grasp.open_width_m,
        grasp_clear=grasp.clear)
