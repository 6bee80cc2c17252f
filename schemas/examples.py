"""A valid example of every message, for round-trip tests and the codec benchmark."""

from __future__ import annotations

import numpy as np

from schemas import messages as m

HOME_POSE = [0.4, 0.0, 0.3, 3.1416, 0.0, 0.0]


def jpeg_image(camera: str, size: int = 256, seed: int = 0) -> m.CameraImage:
    """A JPEG of a smooth synthetic scene (a gradient with a few blobs), about as compressible as a
    camera frame of the cell."""
    import cv2

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    img = np.stack([xx * 200, yy * 180, (xx + yy) * 90], axis=-1)
    for _ in range(6):
        cx, cy, r = rng.uniform(0.1, 0.9), rng.uniform(0.1, 0.9), rng.uniform(0.03, 0.12)
        mask = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        img[mask] = rng.uniform(0, 255, 3)
    img += rng.normal(0, 4, img.shape)
    ok, buf = cv2.imencode(".jpg", np.clip(img, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise RuntimeError("OpenCV failed to encode a JPEG")
    return m.CameraImage(camera=camera, width=size, height=size, jpeg=buf.tobytes())


def robot_state(seq: int = 1) -> m.RobotState:
    return m.RobotState(t=seq * 0.01, seq=seq, joints=[0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
                        joint_velocities=[0.0] * 6, tcp_pose=HOME_POSE, gripper_width=0.085,
                        gripper_command=0.0, object_detected=False)


def observation(size: int = 256, seq: int = 1) -> m.Observation:
    return m.Observation(t=seq / 30, seq=seq, state=robot_state(seq),
                         images=[jpeg_image("wrist", size, 1), jpeg_image("side", size, 2)])


def servo_chunk(steps: int = 16) -> m.ServoChunk:
    return m.ServoChunk(source="planner", epoch=3, obs_seq=7, dt=0.1,
                        steps=[[0.001, -0.002, 0.0005, 0.0, 0.0, 0.01, 0.0]] * steps)


def all_examples() -> list[m.Message]:
    wp = m.PathWaypoint(pose=HOME_POSE, speed=0.1, accel=0.5, blend=0.002, gripper=1.0)
    stop_error = m.StopError(distance_mm=1.4, horizontal_mm=0.9, height_mm=-1.1, angle_deg=0.6, tolerance_mm=3.0,
                             tolerance_deg=3.0)
    report = m.EpisodeReport(
        episode_id="ep-1", task="cpu", mode="selfvla", planner="scripted", corrector="scripted", seed=3,
        approaching=True, disassembly=True, final_success=True, duration_s=42.0, ended_because="placed",
        timeline=[m.TimelineEntry(mode=m.Mode.PLANNER, t_start=0.0, t_end=10.0)],
        stop_error=stop_error)
    operator = m.OperatorVariation(speed=0.11, angular_speed=0.9, wander_m=0.008, noise_m=0.002, seed=17)
    return [
        robot_state(), jpeg_image("wrist", 64), observation(64), servo_chunk(), wp,
        m.PathCommand(source="skills", epoch=1, path_id="p1", waypoints=[wp, wp]),
        m.GripperCommand(source="skills", epoch=1, position=0.8),
        m.StopCommand(source="supervisor", epoch=1, controlled=False, reason="estop"),
        m.DropMonitorCommand(source="skills", epoch=1, armed=True),
        m.MotionProgress(t=1.0, seq=2, path_id="p1", waypoint_index=0, total=2, state="running"),
        m.DropEvent(t=1.0, seq=1, width_at_arm=0.04, width=0.001, reason="width collapsed"),
        m.CommandRejected(t=1.0, seq=1, key="selfvla/cell0/robot/cmd/servo", reason="stale epoch"),
        m.SkillInvoke(skill="cpu_extraction", run="resume", episode_id="ep-1", epoch=4),
        m.SkillInvokeReply(accepted=True),
        m.SkillSelectRequest(instruction="extract the CPU"),
        m.SkillSelection(skill="cpu_extraction", task="cpu", refused=False, scores={"cpu_extraction": 0.8}),
        m.SkillStatus(t=2.0, seq=1, skill="cpu_extraction", episode_id="ep-1", run="full", state="running",
                      waypoint_index=3, total=23, segment="pick"),
        m.SkillStatus(t=2.5, seq=2, skill="cpu_extraction", episode_id="ep-1", run="full", state="failed",
                      waypoint_index=9, total=23, reason="grasp_failed", failure=m.SkillFailure.GRASP_FAILED,
                      segment="pick"),
        m.StopTokenEvent(source="planner", epoch=2, obs_seq=99, gripper_value=254.2, t=3.0),
        m.ModeAnnouncement(mode=m.Mode.SKILL, epoch=4, controller="skills", episode_id="ep-1", t=3.0),
        m.ModeAnnouncement(mode=m.Mode.PLANNER, epoch=5, controller="planner", episode_id="ep-2", t=0.0,
                           operator=operator),
        operator,
        m.EpisodeOptions(split="train", stop_after="approach", grasp_failure="next", operator=operator),
        m.ControlRequest(command="run", task="ram", seed=5),
        m.ControlRequest(command="run", task="cpu", seed=6, options=m.EpisodeOptions(knock_out="placement")),
        m.TimelineEntry(mode=m.Mode.CORRECTOR, t_start=1.0, t_end=2.0, note="drop"),
        report, stop_error,
        m.ControlReply(ok=True, message="done", mode=m.Mode.DONE, epoch=9, report=report),
        m.StatusQuery(),
        m.ServiceStatus(service="robot_bridge", uptime_s=3.0, received=10, rejected=2,
                        rejected_by_reason={"invalid": 2}, last_error="x", extra={"motion": "idle"}),
        m.GroundTruth(t=1.0, seq=1, task="cpu", flags={"lever_unlocked": False}, component_pose=HOME_POSE,
                      pregrasp_pose=HOME_POSE, pregrasp_tolerance_m=0.005, grasp_pose=HOME_POSE),
        m.Perturbation(kind="knock_out", at="placement"),
        m.CarryFailure(kind="push", phase="descent", at_m=0.03, direction=[0.6, 0.0, 0.8], speed_m_s=0.4,
                       stroke_m=0.04, force_n=120.0),
        m.Perturbation(kind="carry_failure", failure=m.CarryFailure(kind="slip", phase="lift", at_m=0.01,
                                                                     friction_scale=0.1)),
        m.SimReset(task="cpu", split="test", seed=4),
    ]
