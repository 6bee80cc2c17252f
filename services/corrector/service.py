"""The VLA corrector: after a failed grasp or a drop, regrasps the component and emits the stop token."""

from vla.policy_service import PolicyService


class CorrectorService(PolicyService):
    name = "corrector"
    role = "corrector"
    stop_needs_held_part = True  # its stop says "regrasped": not with empty fingers
