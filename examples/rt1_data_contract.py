"""RT-1's own data contract as a LeRobotDataset: build it, train on it, evaluate offline, reload.

    python examples/rt1_data_contract.py --out outputs/rt1_contract [--steps 200]

The dataset mirrors what RT-1 was trained on: one camera (256x320 frames, here scaled to 64x80), a
6-frame history, an 11-d action in the JAX port's token order -- mode (0 terminate, 1 arm, 2 base,
a discrete token), world vector (3), rotation delta (3), gripper (1), base yaw (1), base vector (2) --
and the instruction stored as a 512-d Universal Sentence Encoder vector per frame
(`observation.language_embedding`, RT-1's `natural_language_embedding`), used through
`--policy.instruction_key`. Frames show a square whose position follows the world vector, so there
is something to learn. Evaluation is offline: token accuracy of the checkpoint on the data.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_pre_post_processors
from scheduling import lerobot_command, preserve_scheduling, quiet_torchcodec_warning

from lerobot_rt1 import RT1Policy
from lerobot_rt1.instruction_embedding import shared_embedder

INSTRUCTIONS = ["pick coke can", "open middle drawer", "move blue chip near sponge"]
ACTION_NAMES = ["mode", "world_x", "world_y", "world_z", "roll", "pitch", "yaw", "gripper",
                "base_yaw", "base_x", "base_y"]
H, W = 64, 80
TINY = ["--policy.vision_backbone=efficientnet_b0", "--policy.pretrained_backbone_weights=null",
        "--policy.image_size=[64,80]", "--policy.num_image_tokens=8", "--policy.dim_model=128",
        "--policy.num_layers=2", "--policy.num_heads=4", "--policy.head_dim=32"]


ERROR = f"{Path(__file__).name}: error: "  # a command-line error is this one line

def build(root: Path, episodes: int, length: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    features = {
        "observation.images.image": {"dtype": "image", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
        "observation.language_embedding": {"dtype": "float32", "shape": (512,), "names": None},
        "action": {"dtype": "float32", "shape": (11,), "names": ACTION_NAMES},
    }
    dataset = LeRobotDataset.create(repo_id="local/rt1_contract", fps=3, features=features, root=root,
                                    use_videos=False)
    embeddings = shared_embedder()(INSTRUCTIONS).numpy()
    for episode in range(episodes):
        task = episode % len(INSTRUCTIONS)
        position = rng.uniform(-0.8, 0.8, 2)
        for i in range(length):
            world = np.array([*(-position), 0.1 * (task - 1)])  # move the square back to the centre
            position = np.clip(position + 0.15 * world[:2], -1, 1)
            frame = np.full((H, W, 3), 40, dtype=np.uint8)
            y, x = int((position[1] + 1) / 2 * (H - 8)), int((position[0] + 1) / 2 * (W - 8))
            frame[y : y + 8, x : x + 8] = (255, 80 * task, 0)
            last = i == length - 1
            action = np.zeros(11, dtype=np.float32)
            action[0] = 0 if last else 1  # terminate on the last step, arm mode otherwise
            action[1:4] = world
            action[4:7] = rng.normal(0, 0.05, 3)
            action[7] = 1.0 if i > length // 2 else -1.0  # close the gripper half-way
            dataset.add_frame({"observation.images.image": frame, "observation.language_embedding": embeddings[task],
                               "action": action, "task": INSTRUCTIONS[task]})
        with preserve_scheduling():
            dataset.save_episode()
    with preserve_scheduling():
        dataset.finalize()


def offline_eval(checkpoint: Path, root: Path) -> dict:
    policy = RT1Policy.from_pretrained(checkpoint)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    dataset = LeRobotDataset("local/rt1_contract", root=root,
                             delta_timestamps={k: [i / 3 for i in range(-5, 1)]
                                               for k in ["observation.images.image", "observation.language_embedding",
                                                         "action"]})
    loader = torch.utils.data.DataLoader(dataset, batch_size=16)
    correct = total = mode_correct = mode_total = 0
    with torch.inference_mode():
        for batch in loader:
            batch = pre(batch)
            predicted = policy.predict_action_chunk(batch)[:, 0]  # (B, 11) tokens of the current step
            target = batch["action.tokens"][:, -1]
            correct += int((predicted == target).sum())
            total += target.numel()
            mode_correct += int((predicted[:, 0] == target[:, 0]).sum())
            mode_total += target.shape[0]
    return {"token_accuracy": correct / total, "mode_accuracy": mode_correct / mode_total}


def main() -> None:
    quiet_torchcodec_warning()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("outputs/rt1_contract"))
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--length", type=int, default=10)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    if args.out.exists():
        raise SystemExit(f"{ERROR}{args.out} exists; choose another --out")
    build(args.out / "dataset", args.episodes, args.length, seed=0)
    print(f"Built {args.episodes} episodes in {args.out / 'dataset'}", flush=True)
    lerobot_command(
        "lerobot-train", "--policy.type=rt1",
        "--dataset.repo_id=local/rt1_contract", f"--dataset.root={args.out / 'dataset'}",
        "--policy.device=cpu", "--policy.push_to_hub=false", *TINY,
        "--policy.instruction_key=observation.language_embedding",
        "--policy.discrete_action_dims=[0]", "--policy.discrete_action_classes=[3]",
        f"--steps={args.steps}", "--batch_size=8", "--num_workers=0", f"--save_freq={args.steps}",
        f"--log_freq={max(1, args.steps // 10)}", f"--output_dir={args.out / 'train'}", echo=True)
    checkpoint = args.out / "train/checkpoints/last/pretrained_model"
    print("Offline evaluation on the data:", offline_eval(checkpoint, args.out / "dataset"))
    print(f"Reload and run: python examples/load_pretrained.py {checkpoint}")


if __name__ == "__main__":
    main()
