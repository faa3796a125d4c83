"""Load an RT-1 checkpoint by Hub repo id or local path and run it on one observation.

    python examples/load_pretrained.py outputs/quickstart/train/checkpoints/last/pretrained_model
    python examples/load_pretrained.py you/rt1-fractal --task "pick coke can"

With `HF_HUB_OFFLINE=1` a repo id is read from the local Hugging Face cache; nothing is downloaded
then, and never the backbone's ImageNet weights (the checkpoint holds every weight).
"""

from __future__ import annotations

import argparse

import torch
from lerobot.policies.factory import make_pre_post_processors

from lerobot_rt1 import RT1Policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="Hub repo id or a local pretrained_model directory")
    parser.add_argument("--task", default="", help="the language instruction")
    parser.add_argument("--steps", type=int, default=3, help="closed-loop steps to run")
    args = parser.parse_args()

    policy = RT1Policy.from_pretrained(args.checkpoint)
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=args.checkpoint)
    config = policy.config
    print(f"Loaded RT-1 ({sum(p.numel() for p in policy.parameters()) / 1e6:.1f} M parameters): cameras "
          f"{list(config.image_features)}, {config.action_dim}-d actions, {config.n_obs_steps}-frame history")

    policy.reset()
    for step in range(args.steps):
        # One environment's observation as a LeRobot env gives it: (3, H, W) float frames in [0, 1].
        observation = {key: torch.rand(ft.shape) for key, ft in config.input_features.items()
                       if key != config.instruction_key}
        if config.instruction_key:
            observation[config.instruction_key] = torch.zeros(512)
        observation["task"] = args.task
        with torch.inference_mode():
            action = postprocessor(policy.select_action(preprocessor(observation)))
        print(f"step {step}: action {action[0].tolist()}")


if __name__ == "__main__":
    main()
