"""Shared test helpers: tiny RT-1 configs and small LeRobotDatasets built on disk."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from scheduling import lerobot_command, preserve_scheduling

from lerobot_rt1 import RT1Config

TASKS = ("push the block to the left", "push the block to the right")

# A CPU-sized RT-1: same architecture, small widths (as `configs/quickstart.json`).
TINY = dict(
    vision_backbone="efficientnet_b0",
    pretrained_backbone_weights=None,
    image_size=(64, 64),
    num_image_tokens=4,
    dim_model=64,
    num_layers=2,
    num_heads=2,
    head_dim=32,
    device="cpu",
)

TINY_CLI = [
    "--policy.vision_backbone=efficientnet_b0",
    "--policy.pretrained_backbone_weights=null",
    "--policy.image_size=[64,64]",
    "--policy.num_image_tokens=4",
    "--policy.dim_model=64",
    "--policy.num_layers=2",
    "--policy.num_heads=2",
    "--policy.head_dim=32",
]


def tiny_config(cameras=("observation.images.cam",), image_shape=(3, 48, 64), action_dim=3, state_dim=None, **kw):
    config = RT1Config(**{**TINY, **kw})
    config.input_features = {cam: PolicyFeature(FeatureType.VISUAL, image_shape) for cam in cameras}
    if state_dim:
        config.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (state_dim,))
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (action_dim,))}
    return config


def make_dataset(
    root: Path,
    *,
    n_episodes: int = 3,
    episode_length: int = 8,
    cameras: tuple[str, ...] = ("observation.images.cam",),
    image_hw: tuple[int, int] = (48, 64),
    action_dim: int = 3,
    state_dim: int | None = 2,
    video: bool = False,
    fps: int = 10,
    seed: int = 0,
    action_fn=None,
):
    """A LeRobotDataset (v3) of random frames whose actions depend on the task and the frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    h, w = image_hw
    features = {
        cam: {"dtype": "video" if video else "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
        for cam in cameras
    }
    features["action"] = {"dtype": "float32", "shape": (action_dim,), "names": None}
    if state_dim:
        features["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": None}
    dataset = LeRobotDataset.create(
        repo_id="local/rt1_test", fps=fps, features=features, root=root, use_videos=video
    )
    for episode in range(n_episodes):
        task = TASKS[episode % len(TASKS)]
        for i in range(episode_length):
            frame = {cam: rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for cam in cameras}
            if action_fn is None:
                sign = 1.0 if episode % 2 == 0 else -1.0
                action = (sign * np.linspace(-1, 1, action_dim) * (i + 1) / episode_length).astype(np.float32)
            else:
                action = np.asarray(action_fn(episode, i), dtype=np.float32)
            frame["action"] = action
            if state_dim:
                frame["observation.state"] = rng.standard_normal(state_dim).astype(np.float32)
            frame["task"] = task
            dataset.add_frame(frame)
        with preserve_scheduling():
            dataset.save_episode()
    with preserve_scheduling():
        dataset.finalize()
    return dataset


def lerobot_cli(name: str, *args: str, timeout: int = 600, env: dict | None = None) -> str:
    """Run a LeRobot console script (``lerobot-train``, ``lerobot-eval``) or ``python`` in a subprocess,
    offline; its output. ``env``: variables added to this process's environment."""
    try:
        return lerobot_command(name, *args, timeout=timeout, env=None if env is None else {**os.environ, **env})
    except subprocess.CalledProcessError as e:
        raise AssertionError(f"{name} {' '.join(args)} failed ({e.returncode}):\n{e.output[-6000:]}") from None


def train_args(dataset_root: Path, output_dir: Path, steps: int = 4, save_freq: int | None = None, batch_size: int = 4):
    return [
        "--policy.type=rt1",
        f"--dataset.repo_id=local/{dataset_root.name}",
        f"--dataset.root={dataset_root}",
        "--dataset.video_backend=pyav",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        *TINY_CLI,
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        "--num_workers=0",
        f"--save_freq={save_freq or steps}",
        "--log_freq=1",
        f"--output_dir={output_dir}",
    ]


def window_logits(policy, window: dict) -> torch.Tensor:
    """The logits (B, A, V), in action-dim order, that ``policy.predict_action_chunk(window)`` takes its argmax
    of: ``window`` holds whole windows (cameras (B, T, 3, H, W))."""
    with torch.no_grad():
        frames = policy.model.encode_frames(*policy._inputs(policy._window(window), time_axis=True))
        logits = policy._valid_only(policy.model.decode(frames, last_frame_only=True))[:, -1]
    return policy._in_dim_order(logits, axis=1)


def assert_same_tokens(got: torch.Tensor, logits: torch.Tensor, margin: float = 1e-3) -> None:
    """``got`` (B, A) is the argmax of ``logits`` (B, A, V) wherever the best two logits are more than
    ``margin`` apart: streamed frames and a window in one batch round differently (by ~1e-4 on some CPUs),
    which may only swap two tokens that nearly tie. Most dimensions must be untied, or the check says little."""
    top2 = logits.topk(2, dim=-1).values
    untied = (top2[..., 0] - top2[..., 1]) > margin
    assert untied.float().mean() > 0.5, f"only {int(untied.sum())} of {untied.numel()} dims untied"
    mismatched = (got != logits.argmax(-1)) & untied
    assert not mismatched.any(), f"tokens differ at {mismatched.nonzero().tolist()[:5]}: {got} vs {logits.argmax(-1)}"
