"""The executor must never hand ruckig a waypoint problem (the community build calls a cloud API)."""

import pathlib
import re

import numpy as np
import pytest
import ruckig

from services.robot_bridge import motion
from services.robot_bridge.motion import MotionExecutor, PathWaypoint, brake, servo, timing
from tests.robot_bridge.recording import run

FORBIDDEN = ("intermediate_positions", "per_section_")
START = np.array([0.4, 0.0, 0.3, np.pi, 0.0, 0.0])


class GuardedInput(ruckig.InputParameter):
    def __setattr__(self, name, value):
        if name.startswith(FORBIDDEN):
            raise AssertionError(f"motion executor set {name}")
        super().__setattr__(name, value)


def test_source_never_names_waypoint_fields_in_code():
    for path in pathlib.Path(motion.__file__).parent.glob("*.py"):
        code = re.sub(r'"""[\s\S]*?"""|#.*', "", path.read_text())
        assert not any(word in code for word in FORBIDDEN), path


@pytest.fixture
def guarded(monkeypatch):
    for module in (timing, servo, brake):
        monkeypatch.setattr(module, "InputParameter", GuardedInput)


def test_every_command_kind_runs_with_guarded_inputs(guarded):
    ex = MotionExecutor()
    ex.reset(START)
    ex.start_path([PathWaypoint(START + [0.05, 0, 0, 0, 0, 0], 0.1, 1.0, 0.01),
                   PathWaypoint(START + [0.05, 0.05, 0, 0, 0, 0], 0.1, 1.0, gripper=1.0)], START)
    run(ex, ticks=100)
    ex.stop(controlled=True)
    run(ex)
    ex.start_servo(np.tile([0.005, 0, 0, 0, 0, 0.01], (3, 1)), np.ones(3), 0.1, ex.tick().pose)
    run(ex, ticks=60)
    ex.stop(controlled=True)
    assert not run(ex).setpoints[-1].active
