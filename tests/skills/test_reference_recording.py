"""The simulation's scripted reference skills record into valid library skills that replay exactly."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from geometry import pose as P  # noqa: E402
from services.robot_bridge.sim import placements as PL  # noqa: E402
from services.robot_bridge.sim.tasks.cpu import CpuTask  # noqa: E402
from services.robot_bridge.sim.tasks.ram import RamTask  # noqa: E402
from services.skills.generation import full_path  # noqa: E402
from services.skills.recording import SkillInfo, skill_from_recording  # noqa: E402


@pytest.mark.parametrize("task_class, task", [(CpuTask, "cpu"), (RamTask, "ram")])
@pytest.mark.parametrize("index", [0, 5])
def test_reference_skill_records_and_replays(task_class, task, index):
    sim_task, placement = task_class(), PL.paper8()[index]
    reference, start = sim_task.reference_skill(placement), sim_task.pregrasp_pose(placement)
    skill = skill_from_recording(reference.as_dicts(), start, reference.place_start,
                                 SkillInfo(f"{task}_reference", "reference", task))
    assert skill.pickup_index < reference.pick_index  # our check runs after the close, again after the lift
    replay = [np.array(w.pose) for s in full_path(skill, start) for w in s.waypoints]
    for pose, recorded in zip(replay, reference.waypoints, strict=True):
        recorded = np.array(recorded.pose)
        assert np.allclose(pose[:3], recorded[:3], atol=1e-9)
        assert P.rotation_angle(P.orientation_error(pose, recorded)) < 1e-9  # rv and -rv agree at pi
