"""Record scripted-expert MetaWorld demonstrations into a LeRobotDataset (v3), offline.

    MUJOCO_GL=egl python examples/record_metaworld_demos.py --root outputs/datasets/mw3 \
        --tasks reach-v3 button-press-topdown-v3 drawer-close-v3 --episodes 20 --size 96

Each episode runs LeRobot's own `MetaworldEnv` (same camera and flip as `lerobot-eval`) driven by its
`expert_policy` until success; episodes the expert does not solve within `--max-steps` are skipped
and counted. Frames are resized from the env's 480x480 with the same bilinear resize the RT-1 policy
applies at evaluation, so a policy with `image_size = size` sees identical pixels in training and in
`lerobot-eval` (`metaworld_eval.py --observation-size`). `--crop TOP LEFT HEIGHT WIDTH` keeps that
window of the 480x480 frame before resizing (the same crop then goes to `--observation-crop`).
`--task-episodes reach-v3=100` records more (or fewer) of one task; `--extend OLD` starts from a copy of
the finished recording OLD and records only what it lacks, each task's seeds continuing where OLD's stopped.
The `task` string is the env's language description (`TASK_DESCRIPTIONS`).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
import warnings
from pathlib import Path

# No progress bar from the datasets library after every saved episode (LeRobot turns its bars back on
# after each write; the environment variable outranks that). Read when datasets is first imported.
os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")

import mujoco
import numpy as np
import torch
import torch.nn.functional as F
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.metaworld import TASK_DESCRIPTIONS, MetaworldEnv
from scheduling import preserve_scheduling, quiet_torchcodec_warning
from tqdm import tqdm

warnings.filterwarnings("ignore", message="Cannot enable progress bars")  # (that variable outranking LeRobot)
# MetaWorld's scripted experts warn that their gains exceed [-1, 1]; the env clips them, and so does the recorder.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")

FPS = 80  # LeRobot's MetaworldEnv config
SEEDS_PER_TASK = 1000  # attempt a of the i-th task uses seed + 1000 * i + a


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


def set_render(env: MetaworldEnv, shadows: bool = True, reflections: bool = True, multisampling: bool = True,
               shadow_size: int | None = None) -> None:
    """Make ``env`` render its scene with or without MuJoCo's shadows, floor reflections and 4x anti-aliasing,
    from its first frame on (multisampling and the shadow map are set before the renderer is made, so before
    the env's first frame): the same objects and camera, each off costing less CPU time a software-rendered
    frame. ``shadow_size``: the shadow map's side in texels (None: the model's, MetaWorld's 4096); 1024 costs
    0.6x as much a frame with shadows, and a 96 px frame barely shows it (``time_renders.py``).
    Recording and evaluation must then both render this way."""
    check_shadow_size(shadows, shadow_size)
    env._ensure_env()
    if not multisampling:
        env._env.model.vis.quality.offsamples = 0
    if shadow_size is not None:
        env._env.model.vis.quality.shadowsize = shadow_size
    scene = env._env.mujoco_renderer._get_viewer("rgb_array").scn
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(reflections)


def check_shadow_size(shadows: bool, shadow_size: int | None) -> None:
    """A ``ValueError`` unless ``shadow_size`` is None or a positive size with the shadows on."""
    if shadow_size is not None and (shadow_size < 1 or not shadows):
        raise ValueError(f"shadow_size {shadow_size}: a positive shadow map size, and only with shadows on")


def is_lerobot_render(shadows: bool, reflections: bool, multisampling: bool, shadow_size: int | None = None) -> bool:
    """Whether these ``set_render`` settings are LeRobot's own (nothing to change)."""
    return shadows and reflections and multisampling and shadow_size is None


def render_without_shadows(env: MetaworldEnv, multisampling: bool = True) -> None:
    """``set_render`` without shadows and reflections (~3x less CPU a frame on 2 cores), and without
    anti-aliasing if ``multisampling=False`` (another ~2x)."""
    set_render(env, shadows=False, reflections=False, multisampling=multisampling)


def render_settings(summary: dict) -> tuple[bool, bool, bool, int | None]:
    """(shadows, reflections, multisampling, shadow_size) of a recording summary (reflections went with shadows
    before they could be set apart)."""
    shadows = summary.get("shadows", True)
    return shadows, summary.get("reflections", shadows), summary.get("multisampling", True), summary.get("shadow_size")


class ActionNoise:
    """DART-style noise for the executed action (Laskey et al. 2017): a Gaussian of ``std`` on the three
    position dims, drawn anew every ``hold`` steps (temporally correlated), seeded by the episode's seed.
    The gripper command stays the expert's; the stored action is always the clean expert action."""

    def __init__(self, std: float, hold: int, seed: int):
        if std < 0 or hold < 1:
            raise ValueError(f"action noise needs std >= 0 and hold >= 1, got {std} and {hold}")
        self.std, self.hold, self.rng, self.step, self.value = std, hold, np.random.default_rng(seed), 0, None

    def __call__(self, action: np.ndarray) -> np.ndarray:
        if self.std == 0:
            return action
        if self.step % self.hold == 0:
            self.value = self.rng.normal(0.0, self.std, 3)
        self.step += 1
        noisy = action.copy()
        noisy[:3] += self.value
        return np.clip(noisy, -1, 1).astype(np.float32)


def episode_counts(tasks: list[str], default: int, overrides: list[str] | None = None) -> dict[str, int]:
    """{task: episodes}: ``default`` for each task, except ``overrides`` given as ``TASK=N`` strings."""
    counts = dict.fromkeys(tasks, default)
    for item in overrides or []:
        task, sep, n = item.partition("=")
        if not sep or not n.isdigit() or int(n) < 1:
            raise ValueError(f"episode count {item!r} is not TASK=N with N >= 1")
        if task not in counts:
            raise ValueError(f"episode count {item!r} names a task that is not recorded; tasks: {tasks}")
        counts[task] = int(n)
    return counts


def _open_copy(root: Path, source: Path, tasks: list[str], size: int, max_steps: int, seed: int,
               crop: tuple[int, int, int, int] | None, shadows: bool,
               multisampling: bool = True, reflections: bool | None = None,
               noise: tuple[float, int] = (0.0, 1), shadow_size: int | None = None) -> tuple[LeRobotDataset, dict]:
    """Copy the recording ``source`` (finished, or a snapshot of an unfinished one) to ``root`` and open it
    for more episodes; returns it with ``source``'s summary."""
    summary_file = source / "recording_summary.json"
    if not summary_file.is_file():
        raise FileNotFoundError(f"{summary_file} not found: --extend needs a finished recording")
    summary = json.loads(summary_file.read_text())
    recorded_noise = summary.get("action_noise", {"std": 0.0, "hold": 1})
    theirs = (list(summary["tasks"]), summary["size"], summary.get("crop"), summary["max_steps"], summary["seed"],
              *render_settings(summary),
              (recorded_noise["std"], recorded_noise["hold"] if recorded_noise["std"] else 1))
    ours = (tasks[:len(summary["tasks"])], size, list(crop) if crop else None, max_steps, seed, shadows,
            shadows if reflections is None else reflections, multisampling, shadow_size,
            (noise[0], noise[1] if noise[0] else 1))
    if theirs != ours:
        raise ValueError(f"{source} was recorded with (tasks, size, crop, max_steps, seed, shadows, reflections, "
                         f"multisampling, shadow_size, action noise) = {theirs}, "
                         f"not {ours}: it cannot be extended or continued with these settings")
    shutil.copytree(source, root)
    (root / "recording_summary.json").unlink()  # written again once the recording is finished
    return LeRobotDataset.resume(repo_id=f"local/{root.name}", root=root), summary


def snapshot_dir(root: Path) -> Path:
    """Where the recording into ``root`` keeps its last snapshot until it is finished."""
    return root.with_name(root.name + ".partial")


def _snapshot_dirs(root: Path) -> tuple[Path, Path]:
    """The snapshot of the recording into ``root`` and the folder a new one is staged in before it replaces it."""
    snapshot = snapshot_dir(root)
    return snapshot, snapshot.with_name(snapshot.name + ".new")


def _last_snapshot(root: Path) -> Path | None:
    """The newest complete snapshot of an unfinished recording into ``root`` (its summary is written last)."""
    for candidate in _snapshot_dirs(root):
        if (candidate / "recording_summary.json").is_file():
            return candidate
    return None


def _take_snapshot(dataset: LeRobotDataset, root: Path, summary: dict) -> LeRobotDataset:
    """Finalize ``dataset`` (its files complete and readable), copy it beside ``root`` with ``summary``,
    then reopen it for more episodes (they go to new files, so the copy stays what it was)."""
    with preserve_scheduling():
        dataset.finalize()
    snapshot, new = _snapshot_dirs(root)
    shutil.rmtree(new, ignore_errors=True)
    shutil.copytree(root, new)
    (new / "recording_summary.json").write_text(json.dumps({**summary, "frames": dataset.meta.total_frames}))
    shutil.rmtree(snapshot, ignore_errors=True)
    new.rename(snapshot)
    return LeRobotDataset.resume(repo_id=f"local/{root.name}", root=root)


def record(root: Path, tasks: list[str], episodes: int | dict[str, int], size: int, max_steps: int, seed: int,
           verbose: bool = True, crop: tuple[int, int, int, int] | None = None, extend: Path | None = None,
           snapshot_every: int = 10, shadows: bool = True, multisampling: bool = True,
           reflections: bool | None = None, action_noise: float = 0.0, noise_hold: int = 4,
           max_failures: int | None = None, shadow_size: int | None = None) -> dict:
    """Record ``episodes`` successful expert episodes of each task (an int, or {task: n}) into ``root``.

    Attempt ``a`` of the ``i``-th task uses seed ``seed + 1000 * i + a``. ``extend``: start from a copy of
    that finished recording (same tasks, size, crop, cap and seed) and only record the episodes it lacks,
    continuing each task's attempts where it stopped, so its demonstrations are kept and none repeats.

    Every ``snapshot_every`` kept episodes and at the end of each task, the recording so far is copied to
    ``snapshot_dir(root)``; a recording that stopped (``root`` without ``recording_summary.json``) is
    continued from its last snapshot by the same call, with the same episodes and seeds as if it had
    not stopped. The snapshot is removed once ``root`` is finished. ``shadows``, ``reflections`` (None: as
    ``shadows``), ``multisampling`` and ``shadow_size`` say how every frame is rendered (``set_render``).
    ``action_noise`` > 0 executes the expert's action with ``ActionNoise(action_noise, noise_hold)`` and stores
    the clean one, so the kept (successful) episodes show the expert recovering from the drift.

    A task whose expert fails more than ``max_failures`` attempts (None: three times the episodes asked for,
    within the task's 1000 seeds) stops the recording with an error naming the task, as an expert that cannot
    solve it (too much noise, too few steps) would otherwise be tried for ever.
    """
    reflections = shadows if reflections is None else reflections
    noise = (float(action_noise), int(noise_hold))
    check_shadow_size(shadows, shadow_size)  # before anything is written
    counts = episodes if isinstance(episodes, dict) else dict.fromkeys(tasks, episodes)
    if sorted(counts) != sorted(tasks):
        raise ValueError(f"episode counts are for {sorted(counts)}, the tasks are {sorted(tasks)}")
    if snapshot_every < 1:
        raise ValueError(f"snapshot_every must be >= 1, not {snapshot_every}")
    failure_caps = {task: min(3 * n, SEEDS_PER_TASK - n) if max_failures is None else max_failures
                    for task, n in counts.items()}
    for task, n in counts.items():
        if n > SEEDS_PER_TASK or n + failure_caps[task] > SEEDS_PER_TASK:
            raise ValueError(f"{task}: {n} episodes and up to {failure_caps[task]} failed attempts exceed the "
                             f"{SEEDS_PER_TASK} seeds a task has (seed + {SEEDS_PER_TASK} * task index + attempt)")
    start = time.time()
    snapshot = _last_snapshot(root)
    if snapshot is not None:  # an interrupted recording: what it wrote after its last snapshot is dropped
        shutil.rmtree(root, ignore_errors=True)
        dataset, summary = _open_copy(root, snapshot, tasks, size, max_steps, seed, crop, shadows, multisampling,
                                      reflections, noise, shadow_size)
        summary["resumed"] = summary.get("resumed", 0) + 1
        if verbose:
            print(f"Continuing the recording from {snapshot}: "
                  f"{ {t: v['episodes'] for t, v in summary['tasks'].items()} }")
    elif extend is None:
        features = {
            "observation.image": {"dtype": "image", "shape": (size, size, 3),
                                  "names": ["height", "width", "channels"]},
            "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
            "action": {"dtype": "float32", "shape": (4,), "names": None},
        }
        dataset = LeRobotDataset.create(repo_id=f"local/{root.name}", fps=FPS, features=features, root=root,
                                        use_videos=False)
        summary = {"tasks": {}, "seed": seed, "size": size, "crop": list(crop) if crop else None,
                   "max_steps": max_steps, "wall_s": 0.0}
        if not shadows:
            summary["shadows"] = False
        if reflections != shadows:
            summary["reflections"] = reflections
        if not multisampling:
            summary["multisampling"] = False
        if shadow_size is not None:
            summary["shadow_size"] = shadow_size
        if action_noise:
            summary["action_noise"] = {"std": noise[0], "hold": noise[1]}
    else:
        dataset, summary = _open_copy(root, Path(extend), tasks, size, max_steps, seed, crop, shadows, multisampling,
                                      reflections, noise, shadow_size)
        if len(summary["tasks"]) != len(tasks):
            raise ValueError(f"{extend} holds the tasks {list(summary['tasks'])}, not {tasks}: --extend needs a "
                             "finished recording of the same tasks")
        summary["extends"] = {"source": str(extend), "wall_s": summary["wall_s"],
                              "episodes": {t: v["episodes"] for t, v in summary["tasks"].items()}}
    earlier_wall = summary["wall_s"]  # of the recording extended, or of this one before it stopped

    def wall() -> float:
        return round(earlier_wall + time.time() - start, 1)

    def progress(task: str, lengths: list[float], seeds: list[int], skipped_seeds: list[int]) -> dict:
        return {"description": TASK_DESCRIPTIONS[task], "episodes": len(seeds),
                "expert_failures_skipped": len(skipped_seeds),
                "mean_length": float(np.mean(lengths)) if lengths else 0.0, "seeds": seeds,
                "skipped_seeds": skipped_seeds}

    for task_index, task in enumerate(tasks):
        before = summary["tasks"].get(task, {"episodes": 0, "expert_failures_skipped": 0, "mean_length": 0.0,
                                            "seeds": [], "skipped_seeds": []})
        if counts[task] < before["episodes"]:
            source = extend if snapshot is None else snapshot
            raise ValueError(f"{source} already holds {before['episodes']} episodes of {task}, more than the "
                             f"{counts[task]} asked for")
        if task in summary["tasks"] and before["episodes"] == counts[task]:
            continue  # complete in the recording extended or continued
        seeds, skipped_seeds = list(before["seeds"]), list(before["skipped_seeds"])
        lengths = [before["mean_length"]] * len(seeds)  # only their mean is kept

        env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
        if not is_lerobot_render(shadows, reflections, multisampling, shadow_size):
            set_render(env, shadows, reflections, multisampling, shadow_size)
        bar = tqdm(total=counts[task], initial=len(seeds), desc=f"Recording {task}", unit="episode")
        while len(seeds) < counts[task]:
            attempt = len(seeds) + len(skipped_seeds)  # every earlier attempt was kept or skipped
            episode_seed = seed + SEEDS_PER_TASK * task_index + attempt
            observation, _ = env.reset(seed=episode_seed)
            perturb = ActionNoise(*noise, seed=episode_seed)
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
                observation, _, terminated, truncated, info = env.step(perturb(action))
                if info.get("is_success"):
                    success = True
                    break
                if terminated or truncated:
                    break
            if not success:
                skipped_seeds.append(episode_seed)
                if len(skipped_seeds) > failure_caps[task]:
                    raise RuntimeError(
                        f"the expert failed {len(skipped_seeds)} of {attempt + 1} attempts of {task} within "
                        f"{max_steps} steps (action noise {noise[0]}, kept {len(seeds)} of {counts[task]}): lower the "
                        "action noise, raise the step cap, or allow more failures (--max-failures)")
                continue
            for frame in frames:
                dataset.add_frame(frame)
            with preserve_scheduling():  # a video encoder may leave this thread real-time (as root)
                dataset.save_episode()
            lengths.append(len(frames))
            seeds.append(episode_seed)
            bar.update(1)
            if len(seeds) % snapshot_every == 0 or len(seeds) == counts[task]:
                summary["tasks"][task] = progress(task, lengths, seeds, skipped_seeds)
                dataset = _take_snapshot(dataset, root, {**summary, "wall_s": wall()})
        bar.close()
        env.close()
        summary["tasks"][task] = progress(task, lengths, seeds, skipped_seeds)
    with preserve_scheduling():
        dataset.finalize()
    summary["frames"] = dataset.meta.total_frames
    summary["wall_s"] = wall()
    (root / "recording_summary.json").write_text(json.dumps(summary, indent=2))
    for leftover in _snapshot_dirs(root):
        shutil.rmtree(leftover, ignore_errors=True)
    if verbose:
        print(json.dumps(summary, indent=2))
    return summary


def main() -> None:
    quiet_torchcodec_warning()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, required=True,
                        help="dataset folder (must not exist, unless a recording into it stopped: it continues)")
    parser.add_argument("--tasks", nargs="+", default=["reach-v3", "button-press-topdown-v3", "drawer-close-v3"])
    parser.add_argument("--episodes", type=int, default=20, help="successful episodes per task")
    parser.add_argument("--task-episodes", nargs="*", metavar="TASK=N", help="per-task exceptions to --episodes")
    parser.add_argument("--extend", type=Path, help="a finished recording to copy and top up (same settings)")
    parser.add_argument("--size", type=int, default=96, help="frame size to store (square)")
    parser.add_argument("--crop", nargs=4, type=int, metavar=("TOP", "LEFT", "HEIGHT", "WIDTH"),
                        help="window of the 480x480 frame kept before resizing (default: the whole frame)")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-shadows", action="store_true",
                        help="render without MuJoCo's shadows and reflections (~3x cheaper; evaluate the same way)")
    parser.add_argument("--no-reflections", action="store_true",
                        help="keep the shadows, render without floor reflections (--no-shadows turns off both)")
    parser.add_argument("--no-multisampling", action="store_true",
                        help="with --no-shadows or --no-reflections: also without anti-aliasing (~2x cheaper again; "
                             "evaluate the same way)")
    parser.add_argument("--shadow-size", type=int,
                        help="the shadow map's side in texels (default: MetaWorld's 4096; 1024 costs 0.6x as much a "
                             "frame with shadows; evaluate the same way)")
    parser.add_argument("--action-noise", type=float, default=0.0, metavar="STD",
                        help="execute the expert's position commands plus N(0, STD) noise, held --noise-hold steps; "
                             "the clean action is stored (DART)")
    parser.add_argument("--noise-hold", type=int, default=4, help="steps each noise draw is held")
    parser.add_argument("--max-failures", type=int,
                        help="failed expert attempts a task may have before the recording stops "
                             "(default: 3x --episodes)")
    args = parser.parse_args()
    if args.no_multisampling and not (args.no_shadows or args.no_reflections):
        parser.exit(2, f"{parser.prog}: error: --no-multisampling goes with --no-shadows or --no-reflections\n")
    counts = episode_counts(args.tasks, args.episodes, args.task_episodes)
    record(args.root, args.tasks, counts, args.size, args.max_steps, args.seed, crop=args.crop, extend=args.extend,
           shadows=not args.no_shadows, multisampling=not args.no_multisampling,
           reflections=not (args.no_shadows or args.no_reflections), action_noise=args.action_noise,
           noise_hold=args.noise_hold, max_failures=args.max_failures, shadow_size=args.shadow_size)


if __name__ == "__main__":
    main()
