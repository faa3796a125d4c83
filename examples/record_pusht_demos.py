"""Record scripted PushT demonstrations into a LeRobotDataset (v3), offline.

    python examples/record_pusht_demos.py --root outputs/datasets/pusht_scripted --episodes 20

Frames, state and action have the shapes LeRobot's `pusht` env gives a policy at evaluation
(`observation.image` 96x96, `observation.state` 2-d, `action` 2-d in pixels), and the `task` string is
the one `lerobot-eval` passes for this env, so a policy trained here can be evaluated there directly.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gym_pusht  # noqa: F401  (registers the PushT env)
import gymnasium as gym
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.configs import PushtEnv
from pusht_expert import PushTExpert
from scheduling import preserve_scheduling, quiet_torchcodec_warning
from tqdm import tqdm


def eval_task_string(env: gym.Env) -> str:
    """The instruction `lerobot-eval` gives a policy for this env (PushT has none: the empty string)."""
    for name in ("task_description", "task"):
        value = getattr(env.unwrapped, name, None)
        if isinstance(value, str):
            return value
    return ""


def record(
    root: Path, episodes: int, max_steps: int, seed: int, repo_id: str = "local/pusht_scripted"
) -> LeRobotDataset:
    config = PushtEnv()
    env = gym.make(f"{config.package_name}/{config.task}", **{**config.gym_kwargs, "max_episode_steps": max_steps})
    expert = PushTExpert()
    features = {
        "observation.image": {"dtype": "video", "shape": (96, 96, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    }
    dataset = LeRobotDataset.create(repo_id=repo_id, fps=config.fps, features=features, root=root, use_videos=True)
    task = eval_task_string(env)
    coverage = []
    for episode in tqdm(range(episodes), desc="Recording PushT demos", unit="episode"):
        observation, _ = env.reset(seed=seed + episode)
        best = 0.0
        for _ in range(max_steps):
            action = expert.act(env)
            dataset.add_frame(
                {
                    "observation.image": observation["pixels"],
                    "observation.state": observation["agent_pos"].astype(np.float32),
                    "action": action,
                    "task": task,
                }
            )
            observation, reward, terminated, truncated, _ = env.step(action)
            best = max(best, float(reward))
            if terminated or truncated:
                break
        with preserve_scheduling():  # the video encoder may leave this thread real-time (as root)
            dataset.save_episode()
        coverage.append(best)
    with preserve_scheduling():
        dataset.finalize()
    env.close()
    print(f"Recorded {episodes} episodes ({dataset.meta.total_frames} frames) to {root}; "
          f"expert's mean max coverage {np.mean(coverage):.2f} (seeds {seed}..{seed + episodes - 1})")
    return dataset


def main() -> None:
    quiet_torchcodec_warning()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, required=True, help="dataset folder (must not exist)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    record(args.root, args.episodes, args.max_steps, args.seed)


if __name__ == "__main__":
    main()
