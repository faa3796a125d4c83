"""Discovery alias: LeRobot imports a plugin by its distribution name, ``lerobot_policy_rt1``."""

from lerobot_rt1 import RT1Config, RT1Policy, make_rt1_pre_post_processors

__all__ = ["RT1Config", "RT1Policy", "make_rt1_pre_post_processors"]
