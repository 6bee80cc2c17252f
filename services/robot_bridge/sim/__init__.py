"""Simulated disassembly cell: MuJoCo UR5e + Robotiq 2F-85, CPU socket and DIMM slot fixtures.

Headless rendering needs an offscreen GL backend; pick EGL unless the user chose one.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
