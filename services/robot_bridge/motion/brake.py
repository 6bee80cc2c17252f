"""Controlled stop: a ruckig velocity-interface problem to zero velocity, stepped online."""

from __future__ import annotations

from collections.abc import Sequence

from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError

from services.robot_bridge.motion.errors import PlanningFailed


class Brake:
    """Brings an n-DoF state to rest within per-DoF acceleration and jerk bounds, one tick at a time."""

    def __init__(
        self,
        dt: float,
        state: tuple[Sequence[float], Sequence[float], Sequence[float]],  # position, velocity, accel (n,)
        max_accel: Sequence[float],  # (n,)
        max_jerk: Sequence[float],  # (n,)
    ):
        position, velocity, accel = state
        n = len(position)
        self._ruckig, self._inp, self._out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.current_position, self._inp.current_velocity = list(position), list(velocity)
        self._inp.current_acceleration = list(accel)
        self._inp.target_velocity, self._inp.target_acceleration = [0.0] * n, [0.0] * n
        self._inp.max_velocity = [max(abs(v) for v in velocity) + 1.0] * n  # unused in velocity control
        self._inp.max_acceleration, self._inp.max_jerk = list(max_accel), list(max_jerk)
        self.done = False

    def step(self) -> tuple[list[float], list[float], list[float]]:
        """Advance one tick; returns (position, velocity, acceleration), each (n,)."""
        try:
            result = self._ruckig.update(self._inp, self._out)
        except RuckigError as err:
            raise PlanningFailed(f"controlled stop: {err}") from err
        self._out.pass_to_input(self._inp)
        self.done = result == Result.Finished
        return self._out.new_position, self._out.new_velocity, self._out.new_acceleration
