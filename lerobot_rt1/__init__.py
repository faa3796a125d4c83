"""RT-1 (Robotics Transformer 1, Brohan et al. 2022) as a LeRobot policy.

Importing this package registers the ``rt1`` policy type and the RT-1 processor steps.
"""

from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.modeling_rt1 import RT1Policy
from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

__all__ = ["RT1Config", "RT1Policy", "make_rt1_pre_post_processors"]
