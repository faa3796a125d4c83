"""How well RT-1 predicts the expert on demonstrations it never trained on, per task, checkpoint by checkpoint.

The training loss mixes all tasks and only sees training frames; a task that fails in closed loop may be
one the model has not fitted yet (its held-out cross-entropy still falls with more steps), one it fits on
the training seeds but not on new scenes (held-out far above training), or one whose held-out tokens are
right and whose episodes still fail (compounding error, or a precision the 256 bins do not give).

`heldout_fit` measures each checkpoint on frames of held-out scripted-expert demonstrations, with the
training objective (the token cross-entropy over the history window, and the token accuracy), in eval
mode, in the precision ``lerobot-eval`` runs it in (bf16 autocast where the policy trained with it), and
in batches of one task at a time. Each checkpoint's figures are cached as JSON under ``out``.
"""

from __future__ import annotations

import json
from pathlib import Path


def task_frames(episodes: list[tuple[str, int, int]], per_task: int) -> dict[str, list[int]]:
    """``per_task`` frame indices of each task, evenly spaced over its frames (all of them if it has fewer).

    ``episodes``: (task, first frame index, end frame index) of each episode."""
    by_task: dict[str, list[int]] = {}
    for task, start, end in episodes:
        by_task.setdefault(task, []).extend(range(start, end))
    chosen = {}
    for name, frames in by_task.items():
        n = min(per_task, len(frames))
        chosen[name] = [frames[(k * len(frames)) // n] for k in range(n)]
    return chosen


def episode_spans(dataset_root: Path, owners: list[str], instructions: dict[str, str]) -> list[tuple[str, int, int]]:
    """(task, first frame index, end frame index) of each episode of the LeRobotDataset at ``dataset_root``.

    ``owners``: the task of each episode, in the order stored (two tasks may share an instruction, as
    MetaWorld's push and push-back do in LeRobot's descriptions, so the stored instructions cannot tell
    them apart); each episode is checked against ``instructions[task]``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root)
    if len(meta.episodes) != len(owners):
        raise ValueError(f"{dataset_root} holds {len(meta.episodes)} episodes, the recording summary {len(owners)}")
    episodes = []
    for e, task in zip(meta.episodes, owners, strict=True):
        if e["tasks"] != [instructions[task]]:
            raise ValueError(f"{dataset_root}: episode {e['episode_index']} has the tasks {e['tasks']}, expected "
                             f"[{instructions[task]!r}] ({task})")
        episodes.append((task, e["dataset_from_index"], e["dataset_to_index"]))
    return episodes


def checkpoint_fit(checkpoint: Path, dataset_root: Path, frames: dict[str, list[int]], batch_size: int = 32) -> dict:
    """{task: {"ce", "token_acc", "frames"}} of ``checkpoint`` on the frames ``frames[task]`` of the
    LeRobotDataset at ``dataset_root``."""
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from torch.utils.data import default_collate

    from lerobot_rt1 import RT1Policy

    policy = RT1Policy.from_pretrained(checkpoint).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    repo_id = f"local/{dataset_root.name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    dataset = LeRobotDataset(repo_id, root=dataset_root, video_backend="pyav",
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    fit = {}
    for task, indices in frames.items():
        ce = acc = 0.0
        for start in range(0, len(indices), batch_size):
            chunk = indices[start:start + batch_size]
            with torch.inference_mode(), torch.autocast("cpu", enabled=policy.config.use_amp):  # as lerobot-eval
                _, info = policy.forward(pre(default_collate([dataset[i] for i in chunk])))
            ce += info["ce"] * len(chunk)
            acc += info["token_acc"] * len(chunk)
        fit[task] = {"ce": ce / len(indices), "token_acc": acc / len(indices), "frames": len(indices)}
    return fit


def heldout_fit(checkpoints: dict[int, Path], dataset_root: Path, per_task: int, out: Path,
                recorded: dict[str, int], instructions: dict[str, str]) -> dict:
    """{"steps": [...], "frames_per_task": n, "tasks": {task: {"ce": [...], "token_acc": [...]}}} over the
    ``checkpoints`` ({training step: checkpoint folder}), each measured once and cached in ``out``.

    ``recorded``: {task: episodes}, in the order the recorder wrote them (tasks one after another; two tasks
    may share an instruction, as MetaWorld's push and push-back do in LeRobot's descriptions), each
    episode checked against ``instructions[task]``."""
    owners = [task for task, n in recorded.items() for _ in range(n)]
    episodes = episode_spans(dataset_root, owners, instructions)
    frames = task_frames(episodes, per_task)
    out.mkdir(parents=True, exist_ok=True)
    per_step = {}
    for step, checkpoint in sorted(checkpoints.items()):
        cached = out / f"step_{step:06d}.json"
        kept = json.loads(cached.read_text()) if cached.exists() else None
        if kept is None or kept["frames"] != frames:
            kept = {"frames": frames, "fit": checkpoint_fit(checkpoint, dataset_root, frames)}
            cached.write_text(json.dumps(kept))
        per_step[step] = kept["fit"]
    steps = sorted(per_step)
    return {"steps": steps, "frames_per_task": per_task,
            "tasks": {t: {k: [per_step[s][t][k] for s in steps] for k in ("ce", "token_acc")} for t in frames}}
