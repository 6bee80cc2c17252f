"""The VLA planner: drives the arm from home to the pre-grasp pose and emits the stop token."""

from vla.policy_service import PolicyService


class PlannerService(PolicyService):
    name = "planner"
    role = "planner"
