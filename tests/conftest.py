import os

os.environ.setdefault("MUJOCO_GL", "egl")

from hypothesis import settings

# Property tests draw the same examples on every run, so a pass or a failure is reproducible; explore
# new ones with HYPOTHESIS_PROFILE=explore.
settings.register_profile("reproducible", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))
