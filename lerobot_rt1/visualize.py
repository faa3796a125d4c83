"""Look inside a trained RT-1 on one episode of a LeRobotDataset: where TokenLearner looks, what it predicts.

    python -m lerobot_rt1.visualize --checkpoint DIR --dataset-root DIR --out DIR [--episode N]
        [--instruction TEXT] [--frames 6] [--video]

The policy runs the episode frame by frame exactly as in closed loop (``select_action``'s history),
and writes to ``--out``:

- ``attention.png``: sampled frames, each with its TokenLearner attention maps overlaid (one per
  output token and camera): the softmax over grid positions that pools the tokens.
- ``actions.png``: each action dimension over the episode: the dataset's action, the value of the
  predicted token, and the predicted distribution over the bins as a heat strip.
- with ``--instruction``, ``instruction.png``: the same frames under that instruction beside the
  episode's own (mean attention of each, and the change), and the predicted actions under both.
- with ``--video``, ``attention.mp4``: the attention maps of every frame.
"""

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_rt1.configuration_rt1 import token_grid
from lerobot_rt1.modeling_rt1 import RT1Policy


@dataclass
class EpisodeRun:
    """What the policy did on one episode. T frames, K cameras, S tokens, A action dims, V bins."""

    frames: dict[str, np.ndarray]  # camera -> (T, H, W, 3) uint8
    attention: dict[str, np.ndarray]  # camera -> (T, h, w, S), each map sums to 1
    probs: np.ndarray  # (T, A, V) predicted distribution
    predicted: np.ndarray  # (T, A) value of the argmax token, in action units
    dataset_action: np.ndarray  # (T, A)
    instruction: str


def check_action(policy: RT1Policy, features: dict, source: str) -> None:
    """The dataset's action must have the policy's size (its actions are drawn beside the policy's; cameras and
    state are checked by the preprocessor, as for any observation)."""
    config = policy.config
    action = features.get("action", {}).get("shape")
    if action is None or tuple(action) != (config.action_dim,):
        raise ValueError(f"The checkpoint predicts a {config.action_dim}-d action; {source} has `action` of shape "
                         f"{None if action is None else tuple(action)}.")


def run_episode(policy: RT1Policy, pre, post, dataset, instruction: str | None = None, progress: bool = True
                ) -> EpisodeRun:
    """Step the policy through every frame of ``dataset`` (one episode), recording attention and logits."""
    from tqdm import tqdm

    config = policy.config
    grid = token_grid(tuple(config.image_size), config.backbone_padding)
    captured: list[torch.Tensor] = []
    hook = policy.model.token_learner.register_forward_hook(
        lambda module, inputs, output: captured.append(module.attention(inputs[0]).detach()))
    cameras = list(config.image_features)
    frames = {cam: [] for cam in cameras}
    attention = {cam: [] for cam in cameras}
    probs, predicted, actions = [], [], []
    task = instruction
    policy.reset()
    try:
        for i in tqdm(range(len(dataset)), desc="Running the episode", unit="frame", disable=not progress):
            item = dataset[i]
            task = instruction if instruction is not None else item["task"]
            batch = {k: v[None] for k, v in item.items()
                     if isinstance(v, torch.Tensor) and k.startswith("observation.")}
            batch["task"] = [task]
            captured.clear()
            with torch.inference_mode():
                logits = policy.step_logits(pre(batch))  # (1, A, V)
                tokens = logits.argmax(-1)
                predicted.append(post(tokens)[0].float().cpu().numpy())
            probs.append(logits.float().softmax(-1)[0].cpu().numpy())
            actions.append(item["action"].float().numpy())
            for cam, weights in zip(cameras, captured, strict=True):  # one TokenLearner call per camera
                attention[cam].append(weights[0].reshape(*grid, -1).float().cpu().numpy())
                frames[cam].append((item[cam].permute(1, 2, 0).clamp(0, 1) * 255).byte().numpy())
    finally:
        hook.remove()
    return EpisodeRun(frames={k: np.stack(v) for k, v in frames.items()},
                      attention={k: np.stack(v) for k, v in attention.items()}, probs=np.stack(probs),
                      predicted=np.stack(predicted), dataset_action=np.stack(actions), instruction=task)


def bin_values(post, action_dim: int, num_bins: int) -> np.ndarray:
    """(V, A): the action each token decodes to, per dimension."""
    tokens = torch.arange(num_bins)[:, None].expand(num_bins, action_dim)
    with torch.inference_mode():
        return post(tokens.clone()).float().cpu().numpy()


def _matplotlib():
    """matplotlib (drawn on its own ``Figure`` objects: no pyplot, no backend switched), or one line naming the
    extra that installs it."""
    try:
        import matplotlib
    except ImportError as e:
        raise ImportError("lerobot-rt1-visualize draws with matplotlib, which is not installed: pip install "
                          "matplotlib, or install this package with its [visualize] extra.") from e
    return matplotlib


def overlay(frame: np.ndarray, heat: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """An (h, w) map, scaled to its own max and upsampled, over an (H, W, 3) uint8 frame."""
    matplotlib = _matplotlib()
    h, w = frame.shape[:2]
    up = F.interpolate(torch.from_numpy(heat)[None, None].float(), size=(h, w), mode="bilinear",
                       align_corners=False)[0, 0].numpy()
    up = up / max(float(up.max()), 1e-8)
    colored = matplotlib.colormaps["inferno"](up)[..., :3]
    return ((1 - alpha) * frame / 255 + alpha * colored).clip(0, 1)


def sample_frames(length: int, count: int) -> list[int]:
    return sorted({round(i) for i in np.linspace(0, length - 1, min(count, length))})


def draw_attention(run: EpisodeRun, indices: list[int], out: Path) -> None:
    _matplotlib()
    from matplotlib.figure import Figure

    cameras = list(run.frames)
    tokens = next(iter(run.attention.values())).shape[-1]
    rows = [(i, cam) for i in indices for cam in cameras]
    fig = Figure(figsize=(1.6 * (tokens + 1), 1.7 * len(rows)))
    axes = fig.subplots(len(rows), tokens + 1, squeeze=False)
    for r, (i, cam) in enumerate(rows):
        frame = run.frames[cam][i]
        axes[r, 0].imshow(frame)
        axes[r, 0].set_ylabel(f"frame {i}" + (f"\n{cam.rsplit('.', 1)[-1]}" if len(cameras) > 1 else ""), fontsize=8)
        for s in range(tokens):
            axes[r, s + 1].imshow(overlay(frame, run.attention[cam][i, ..., s]))
            if r == 0:
                axes[r, s + 1].set_title(f"token {s}", fontsize=8)
        for ax in axes[r]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_title("frame", fontsize=8)
    fig.suptitle(f"TokenLearner attention per output token — \"{run.instruction}\"", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=72)


def draw_actions(run: EpisodeRun, values: np.ndarray, valid: np.ndarray, out: Path, other: EpisodeRun | None = None,
                 names: list[str] | None = None) -> None:
    _matplotlib()
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    steps, dims = run.predicted.shape
    fig = Figure(figsize=(9, 1.9 * dims))
    axes = fig.subplots(dims, 1, sharex=True, squeeze=False)
    for a in range(dims):
        ax = axes[a, 0]
        rows = np.flatnonzero(valid[a])
        lo, hi = sorted((float(values[rows[0], a]), float(values[rows[-1], a])))
        half_bin = (hi - lo) / max(1, 2 * (len(rows) - 1))
        if other is None and hi > lo:  # the predicted distribution over this dim's bins (log scale)
            ax.imshow(run.probs[:, a, rows].T, aspect="auto", origin="lower", cmap="Blues",
                      norm=LogNorm(vmin=1e-3, vmax=1.0), extent=[-0.5, steps - 0.5, lo - half_bin, hi + half_bin],
                      interpolation="nearest")
        ax.plot(run.dataset_action[:, a], color="black", lw=1.2, label="dataset action")
        ax.plot(run.predicted[:, a], color="tab:orange", lw=1.0, label=f"predicted (\"{run.instruction}\")")
        if other is not None:
            ax.plot(other.predicted[:, a], color="tab:red", lw=1.0, ls="--",
                    label=f"predicted (\"{other.instruction}\")")
        ax.set_ylabel(names[a] if names else f"action[{a}]", fontsize=8)
        margin = max(0.05 * (hi - lo), 0.5 if hi == lo else 0.0)  # a constant dim still gets an axis
        ax.set_ylim(lo - half_bin - margin, hi + half_bin + margin)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("frame")
    title = ("dataset vs predicted action; blue: predicted probability of each bin (log scale)" if other is None
             else "predicted actions under the two instructions")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=72)


def draw_instruction_change(own: EpisodeRun, other: EpisodeRun, indices: list[int], out: Path) -> None:
    _matplotlib()
    from matplotlib.figure import Figure

    cameras = list(own.frames)
    rows = [(i, cam) for i in indices for cam in cameras]
    fig = Figure(figsize=(7.2, 1.8 * len(rows)))
    axes = fig.subplots(len(rows), 4, squeeze=False)
    titles = ["frame", f"\"{own.instruction}\"", f"\"{other.instruction}\"", "change (sum over tokens)"]
    for r, (i, cam) in enumerate(rows):
        frame = own.frames[cam][i]
        a, b = own.attention[cam][i], other.attention[cam][i]
        maps = [None, a.mean(-1), b.mean(-1), np.abs(a - b).sum(-1)]
        for c, heat in enumerate(maps):
            axes[r, c].imshow(frame if heat is None else overlay(frame, heat))
            axes[r, c].set_xticks([])
            axes[r, c].set_yticks([])
            if r == 0:
                axes[r, c].set_title(titles[c], fontsize=7)
        change = 0.5 * np.abs(a - b).sum(axis=(0, 1)).mean()  # total-variation distance, mean over tokens
        axes[r, 3].set_xlabel(f"TV {change:.2f}", fontsize=7)
        axes[r, 0].set_ylabel(f"frame {i}", fontsize=8)
    fig.suptitle("Mean TokenLearner attention under each instruction (FiLM), and its change", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=72)


def write_video(run: EpisodeRun, out: Path, fps: int) -> None:
    from lerobot.utils.io_utils import write_video as lerobot_write_video

    strips = []
    for i in range(len(next(iter(run.frames.values())))):
        rows = []
        for cam in run.frames:
            frame = run.frames[cam][i]
            maps = [overlay(frame, run.attention[cam][i, ..., s]) for s in range(run.attention[cam].shape[-1])]
            rows.append(np.concatenate([frame / 255, *maps], axis=1))
        strips.append((np.concatenate(rows, axis=0) * 255).astype(np.uint8))
    lerobot_write_video(out, strips, fps)


def visualize(checkpoint: Path, dataset_root: Path, out: Path, episode: int = 0, instruction: str | None = None,
              frames: int = 6, video: bool = False, device: str = "cpu", progress: bool = True) -> dict[str, Path]:
    """Write the pictures of one episode; returns their paths by name."""
    _matplotlib()  # (before any work: a missing extra fails at once)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    checkpoint, dataset_root, out = Path(checkpoint), Path(dataset_root), Path(out)
    if not (dataset_root / "meta/info.json").is_file():
        raise FileNotFoundError(f"{dataset_root} is not a LeRobotDataset folder (no meta/info.json).")
    policy = RT1Policy.from_pretrained(checkpoint)
    policy.to(device).eval()
    if policy.config.autoregressive:
        raise NotImplementedError("visualize: the autoregressive ablation has no single-pass logits to show.")
    meta = LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root)
    check_action(policy, meta.features, f"the dataset {dataset_root}")
    if not 0 <= episode < meta.total_episodes:
        raise ValueError(f"--episode {episode} is out of range: {dataset_root} has {meta.total_episodes} episodes.")
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint),
                                         preprocessor_overrides={"device_processor": {"device": device}})
    dataset = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root, episodes=[episode],
                             video_backend="pyav")
    out.mkdir(parents=True, exist_ok=True)
    own = run_episode(policy, pre, post, dataset, progress=progress)
    indices = sample_frames(len(dataset), frames)
    values = bin_values(post, policy.config.action_dim, policy.config.num_bins)
    valid = policy.valid_tokens.cpu().numpy()  # (A, V): the tokens each dimension may take
    written = {"attention": out / "attention.png", "actions": out / "actions.png"}
    draw_attention(own, indices, written["attention"])
    names = meta.features["action"].get("names")
    names = names if isinstance(names, list) and len(names) == policy.config.action_dim else None
    draw_actions(own, values, valid, written["actions"], names=names)
    summary = {"episode": episode, "frames": len(dataset), "instruction": own.instruction,
               "mean_abs_error_vs_dataset": float(np.abs(own.predicted - own.dataset_action).mean())}
    if instruction is not None:
        other = run_episode(policy, pre, post, dataset, instruction=instruction, progress=progress)
        written["instruction"] = out / "instruction.png"
        draw_instruction_change(own, other, indices, written["instruction"])
        written["instruction_actions"] = out / "instruction_actions.png"
        draw_actions(own, values, valid, written["instruction_actions"], other=other, names=names)
        summary["other_instruction"] = instruction
        summary["mean_abs_action_change"] = float(np.abs(own.predicted - other.predicted).mean())
    if video:
        written["video"] = out / "attention.mp4"
        write_video(own, written["video"], meta.fps)
    written["summary"] = out / "summary.json"
    written["summary"].write_text(json.dumps(summary, indent=2) + "\n")
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="a saved RT-1 policy folder")
    parser.add_argument("--dataset-root", type=Path, required=True, help="a LeRobotDataset folder")
    parser.add_argument("--out", type=Path, required=True, help="where the pictures go")
    parser.add_argument("--episode", type=int, default=0)
    parser.add_argument("--instruction", help="also run the episode under this instruction and show the change")
    parser.add_argument("--frames", type=int, default=6, help="frames sampled for the attention pictures")
    parser.add_argument("--video", action="store_true", help="also write attention.mp4 (every frame)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    from huggingface_hub.errors import HFValidationError

    try:
        paths = visualize(args.checkpoint, args.dataset_root, args.out, args.episode, args.instruction, args.frames,
                          args.video, args.device)
    except (FileNotFoundError, ValueError, KeyError, NotImplementedError, HFValidationError, ImportError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    for name, path in paths.items():
        print(f"{name}: {path}")


if __name__ == "__main__":
    main()
