"""A cell config for quick recordings in tests: 64x64 camera images, optionally a short episode."""

from services.common.config import CellConfig, load_config


def tiny_cell(episode_time_limit_s: float | None = None) -> CellConfig:
    supervisor = {} if episode_time_limit_s is None else {"episode_time_limit_s": episode_time_limit_s}
    return load_config(None).with_overrides({"services": {
        "robot_bridge": {"cameras": {"width": 64, "height": 64}}, "supervisor": supervisor}})
