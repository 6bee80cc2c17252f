"""Every key expression of the cell, rooted at ``selfvla/<cell>/`` (DESIGN.md section 4).

This is the only place that spells a key; services and tools ask a :class:`Keys` for them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

SERVICES = ("robot_bridge", "skills", "planner", "corrector", "supervisor")
ROOT = "selfvla"
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class Keys:
    cell: str = "cell0"

    def __post_init__(self) -> None:
        if not _CHUNK.match(self.cell):
            raise ValueError(f"cell id {self.cell!r} must be one key chunk of [A-Za-z0-9_-]")

    def _k(self, *parts: str) -> str:
        return "/".join((ROOT, self.cell, *parts))

    # robot bridge
    @property
    def robot_state(self) -> str: return self._k("robot", "state")
    @property
    def robot_obs(self) -> str: return self._k("robot", "obs")
    @property
    def cmd_servo(self) -> str: return self._k("robot", "cmd", "servo")
    @property
    def cmd_path(self) -> str: return self._k("robot", "cmd", "path")
    @property
    def cmd_gripper(self) -> str: return self._k("robot", "cmd", "gripper")
    @property
    def cmd_stop(self) -> str: return self._k("robot", "cmd", "stop")
    @property
    def cmd_drop_monitor(self) -> str: return self._k("robot", "cmd", "drop_monitor")
    @property
    def cmd_all(self) -> str: return self._k("robot", "cmd", "*")
    @property
    def motion_progress(self) -> str: return self._k("robot", "motion")
    @property
    def event_drop(self) -> str: return self._k("robot", "events", "drop")
    @property
    def event_rejected(self) -> str: return self._k("robot", "events", "rejected")

    # skills
    @property
    def skills_invoke(self) -> str: return self._k("skills", "invoke")
    @property
    def skills_select(self) -> str: return self._k("skills", "select")
    @property
    def skills_status(self) -> str: return self._k("skills", "status")

    # policies
    def policy_stop(self, role: str) -> str:
        return self._k(_chunk(role), "stop")

    @property
    def planner_stop(self) -> str: return self.policy_stop("planner")
    @property
    def corrector_stop(self) -> str: return self.policy_stop("corrector")

    # supervisor
    @property
    def supervisor_mode(self) -> str: return self._k("supervisor", "mode")
    @property
    def supervisor_ctl(self) -> str: return self._k("supervisor", "ctl")
    @property
    def supervisor_status(self) -> str: return self._k("supervisor", "status")

    # simulation only (privileged)
    @property
    def sim_truth(self) -> str: return self._k("sim", "truth")
    @property
    def sim_perturb(self) -> str: return self._k("sim", "perturb")
    @property
    def sim_reset(self) -> str: return self._k("sim", "reset")

    # liveliness and introspection
    def alive(self, service: str = "*") -> str:
        return self._k("alive", service if service == "*" else _chunk(service))

    def service_status(self, service: str = "*") -> str:
        return self._k("admin", service if service == "*" else _chunk(service), "status")

    def service_of_alive_key(self, key: str) -> str:
        prefix = self._k("alive") + "/"
        if not key.startswith(prefix):
            raise ValueError(f"{key!r} is not a liveliness key of cell {self.cell}")
        return key[len(prefix):]


def _chunk(name: str) -> str:
    if not _CHUNK.match(name):
        raise ValueError(f"{name!r} is not a valid key chunk")
    return name
