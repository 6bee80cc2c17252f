"""Demonstration data: recording in the simulated cell, the paper's datasets, LeRobot export.

- ``episode``: the on-disk episode (frames.npz, images.npz, meta.json), written atomically.
- ``recorder``: full demonstrations driven by the scripted operator through :class:`BridgeCore`.
- ``build``: pure functions (phase segments, stop frames, downsampling, statistics) and the
  planner / corrector / e2e datasets at 30 and 10 Hz.
- ``lerobot``: export of a built dataset to the LeRobot v2.1 and v3.0 layouts.
"""
