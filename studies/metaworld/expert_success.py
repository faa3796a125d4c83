"""How often MetaWorld's scripted expert solves a task, state only (no rendering), over seeds 0..N-1 of
Meta-World's own MT1 env; prints JSON with the MuJoCo version, so that two environments (e.g. MuJoCo 3.3.0,
Farama Metaworld's pin, against the study's 3.8) can be compared on the same seeds.

    python studies/metaworld/expert_success.py --task peg-insert-side-v3 --seeds 50
"""

from __future__ import annotations

import argparse
import json
import warnings
from importlib.metadata import version


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="peg-insert-side-v3")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--max-steps", type=int, default=500)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")  # the experts' "Constant(s) may be too high"
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers the Meta-World envs)
    import numpy as np
    from metaworld.policies import ENV_POLICY_MAP

    env = gym.make("Meta-World/MT1", env_name=args.task, seed=0)
    expert = ENV_POLICY_MAP[args.task]()
    solved = []
    for seed in range(args.seeds):
        obs, _ = env.reset(seed=seed)
        for _ in range(args.max_steps):
            obs, _, _, _, info = env.step(np.clip(expert.get_action(obs), -1, 1))
            if info.get("success"):
                solved.append(seed)
                break
    print(json.dumps({"task": args.task, "mujoco": version("mujoco"), "metaworld": version("metaworld"),
                      "seeds": args.seeds, "max_steps": args.max_steps, "expert_successes": len(solved),
                      "failed_seeds": sorted(set(range(args.seeds)) - set(solved))}))


if __name__ == "__main__":
    main()
