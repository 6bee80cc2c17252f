"""The VLA corrector: after a failed grasp or a drop, regrasps the component and emits the stop token."""

from vla.policy_service import PolicyService


class CorrectorService(PolicyService):
    name = "corrector"
    role = "corrector"
