"""Record scripted-expert MetaWorld demonstrations into a LeRobotDataset (v3), offline.

    MUJOCO_GL=egl python examples/record_metaworld_demos.py --root outputs/datasets/mw3 \
        --tasks reach-v3 button-press-topdown-v3 drawer-close-v3 --episodes 20 --size 96

Each episode runs LeRobot's own `MetaworldEnv` (same camera and flip as `lerobot-eval`) driven by its
`expert_policy` until success; episodes the expert does not solve within `--max-steps` are skipped
and counted. Frames are resized from the env's 480x480 with the same bilinear resize the RT-1 policy
applies at evaluation, so a policy with `image_size = size` sees identical pixels in training and in
`lerobot-eval` (`metaworld_eval.py --observation-size`). `--crop TOP LEFT HEIGHT WIDTH` keeps that
window of the 480x480 frame before resizing (the same crop then goes to `--observation-crop`).
The `task` string is the env's language description (`TASK_DESCRIPTIONS`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.metaworld import TASK_DESCRIPTIONS, MetaworldEnv
from tqdm import tqdm

from lerobot_rt1.scheduling import preserve_scheduling

FPS = 80  # LeRobot's MetaworldEnv config


def resize(frame: np.ndarray, size: int, crop: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(480, 480, 3) uint8 -> (size, size, 3) uint8, with the policy's own resize; ``crop`` = (top, left,
    height, width) keeps that window of the frame first."""
    if crop is not None:
        top, left, height, width = crop
        if top < 0 or left < 0 or height < 1 or width < 1 or top + height > frame.shape[0] \
                or left + width > frame.shape[1]:
            raise ValueError(f"crop (top, left, height, width) = {tuple(crop)} does not fit in a frame of "
                             f"shape {frame.shape}")
        frame = frame[top:top + height, left:left + width]
    x = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None].float() / 255
    x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)
    return (x[0].permute(1, 2, 0) * 255).round().clamp(0, 255).byte().numpy()


def record(root: Path, tasks: list[str], episodes: int, size: int, max_steps: int, seed: int,
           verbose: bool = True, crop: tuple[int, int, int, int] | None = None) -> dict:
    features = {
        "observation.image": {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
    }
    dataset = LeRobotDataset.create(repo_id=f"local/{root.name}", fps=FPS, features=features, root=root,
                                    use_videos=False)
    summary = {"tasks": {}, "seed": seed, "size": size, "crop": list(crop) if crop else None, "max_steps": max_steps}
    start = time.time()
    for task_index, task in enumerate(tasks):
        env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
        kept, skipped, lengths, seeds, skipped_seeds = 0, 0, [], [], []
        bar = tqdm(total=episodes, desc=f"Recording {task}", unit="episode")
        attempt = 0
        while kept < episodes:
            episode_seed = seed + 1000 * task_index + attempt
            attempt += 1
            observation, _ = env.reset(seed=episode_seed)
            frames = []
            success = False
            for _ in range(max_steps):
                raw = env._env._get_obs()
                action = np.clip(env.expert_policy.get_action(raw), -1, 1).astype(np.float32)
                frames.append({
                    "observation.image": resize(observation["pixels"], size, crop),
                    "observation.state": observation["agent_pos"].astype(np.float32),
                    "action": action,
                    "task": env.task_description,
                })
                observation, _, terminated, truncated, info = env.step(action)
                if info.get("is_success"):
                    success = True
                    break
                if terminated or truncated:
                    break
            if not success:
                skipped += 1
                skipped_seeds.append(episode_seed)
                continue
            for frame in frames:
                dataset.add_frame(frame)
            with preserve_scheduling():  # a video encoder may leave this thread real-time (as root)
                dataset.save_episode()
            kept += 1
            lengths.append(len(frames))
            seeds.append(episode_seed)
            bar.update(1)
        bar.close()
        env.close()
        summary["tasks"][task] = {"description": TASK_DESCRIPTIONS[task], "episodes": kept,
                                  "expert_failures_skipped": skipped, "mean_length": float(np.mean(lengths)),
                                  "seeds": seeds, "skipped_seeds": skipped_seeds}
    with preserve_scheduling():
        dataset.finalize()
    summary["frames"] = dataset.meta.total_frames
    summary["wall_s"] = round(time.time() - start, 1)
    (root / "recording_summary.json").write_text(json.dumps(summary, indent=2))
    if verbose:
        print(json.dumps(summary, indent=2))
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, required=True, help="dataset folder (must not exist)")
    parser.add_argument("--tasks", nargs="+", default=["reach-v3", "button-press-topdown-v3", "drawer-close-v3"])
    parser.add_argument("--episodes", type=int, default=20, help="successful episodes per task")
    parser.add_argument("--size", type=int, default=96, help="frame size to store (square)")
    parser.add_argument("--crop", nargs=4, type=int, metavar=("TOP", "LEFT", "HEIGHT", "WIDTH"),
                        help="window of the 480x480 frame kept before resizing (default: the whole frame)")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    record(args.root, args.tasks, args.episodes, args.size, args.max_steps, args.seed, crop=args.crop)


if __name__ == "__main__":
    main()
