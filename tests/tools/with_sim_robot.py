"""Run a LeRobot command line with the simulated SO-100 (tests/robot_plugin) registered, installed or not.

    python tests/tools/with_sim_robot.py lerobot.scripts.lerobot_rollout --robot.type=rt1_sim_so100 ...

LeRobot's plugin discovery imports installed ``lerobot_robot_*`` distributions; importing the plugin
from its folder first registers ``rt1_sim_so100`` the same way, so ``pip install -e ".[test]"`` is enough
for the robot tests.
"""

import runpy
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "robot_plugin"))
import lerobot_robot_rt1_sim  # noqa: E402, F401  (registers the robot and its config)

module, sys.argv = sys.argv[1], [sys.argv[1], *sys.argv[2:]]
runpy.run_module(module, run_name="__main__", alter_sys=True)
