"""The carry's failures as the world makes them, drawn once per episode from its seed: one distribution
for the evaluation, the recorder and the benchmarks (the supervisor draws, the simulated cell applies).

A push is an external pusher (a passer-by's hand, a snagged cable) moving at a drawn speed relative to
the gripper, in a direction drawn uniformly over the sphere in the tool frame, for a drawn stroke and
with a drawn force limit; a slip is a drawn loss of grip in the lift (the pads' friction scaled down, as
a greasy or worn pad would). Neither looks at the part once it has begun: a push that presses the part
into the palm or a finger knocks nothing out, a slip with a light part may hold, and a part pushed out
lands wherever physics puts it.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from schemas.messages import CarryFailure, CarryPhase

PHASES: tuple[CarryPhase, ...] = ("lift", "transport", "descent")
PhaseChoice = Literal["lift", "transport", "descent", "any"]

# Where in its phase (m): the lift's rise above where the drop monitor armed, the transport's horizontal
# distance from there, the descent's depth below the carry's highest point. The skills' lifts rise 6-7
# cm, their transports run 15-30 cm, their descents into the trays 10-12 cm.
AT_M = {"lift": (0.005, 0.05), "transport": (0.02, 0.20), "descent": (0.01, 0.08)}
SPEED_M_S = (0.2, 1.0)
STROKE_M = (0.02, 0.08)
FORCE_N = (30.0, 200.0)  # the 2F-85's pads hold the parts with 40-80 N of friction
SLIP_SHARE = 0.5  # of the lift's failures
# Log-uniform: the pads' 40-80 N on a 30-60 g part hold it down to a small fraction of their friction,
# so a loss of grip that drops it is a large one; the range spans parts lost and parts still held.
FRICTION_SCALE = (3e-4, 3e-2)
_STREAM = 0xCA77  # the failure's own random stream of the episode seed (independent of the placement's)


def draw_carry_failure(seed: int, phase: PhaseChoice) -> CarryFailure:
    """The episode's failure: the same seed and phase give the same failure."""
    rng = np.random.default_rng([_STREAM, seed])
    chosen: CarryPhase = PHASES[int(rng.integers(len(PHASES)))] if phase == "any" else phase
    at_m = float(rng.uniform(*AT_M[chosen]))
    if chosen == "lift" and rng.uniform() < SLIP_SHARE:
        scale = float(np.exp(rng.uniform(*np.log(FRICTION_SCALE))))
        return CarryFailure(kind="slip", phase=chosen, at_m=at_m, friction_scale=scale)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return CarryFailure(kind="push", phase=chosen, at_m=at_m, direction=[float(x) for x in direction],
                        speed_m_s=float(rng.uniform(*SPEED_M_S)), stroke_m=float(rng.uniform(*STROKE_M)),
                        force_n=float(rng.uniform(*FORCE_N)))
