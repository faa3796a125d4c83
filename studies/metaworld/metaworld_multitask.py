"""Does RT-1 learn many tasks at once? One language-conditioned RT-1 on MetaWorld MT10, against LeRobot's
ACT and Diffusion Policy trained on the same demonstrations.

    MUJOCO_GL=egl python studies/metaworld/metaworld_multitask.py   # the MT10 study -> results/mt10

Stages, each cached under `--out`, so that running the same command again continues where a stopped
run stopped; the results are rewritten after every finished training or evaluation from what exists,
so each stage can be committed as it lands (`--until STAGE` stops after a stage; `--policies` runs some
policies and still reports what the others' finished runs hold, or, where their runs are not under
`--out`, what `--results` already reports of the same study, until they run again):

1. `record`: scripted-expert demonstrations of every task (`record_metaworld_demos.py`; `--episodes`
   each, `--task-episodes TASK=N` for exceptions; `--extend-recording OLD` copies the finished
   recording OLD and records only the demonstrations it lacks; a stopped recording continues from its
   last snapshot, taken every 10 demonstrations);
2. `train`: each policy on all tasks together (same steps, batch size and seed);
3. `eval`: each policy, in each of its evaluation settings, per task, with `lerobot-eval`'s loop
   (`metaworld_eval.py`: the frames the policy was trained on, episodes capped at `--eval-max-steps`
   for every policy) on seeds that no demonstration used (`--eval-groups` splits it by difficulty group;
   each task's evaluation is cached);
4. `checks`: RT-1 given another task's instruction (language swap), RT-1 on its demonstrations' own
   seeds against unseen ones, two tasks each, and RT-1 told a paraphrase of a task's instruction that no
   training frame carried, against its own wording (`--paraphrase TASK=TEXT`); `--eval-jobs` of these
   closed loops at once;
5. `scaling`: RT-1 on one task from 10 / 25 / 50 / 100 demonstrations at a fixed number of steps
   (`--scaling-only` runs this stage alone, with no MT10 recording, and adds it to the existing results).

The three-task round in `studies/metaworld/results/mt3/` used `--tasks mt3 --config configs/metaworld_cpu.json
--policies rt1 act` of an earlier version of this script (see that folder's README).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import statistics
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
sys.path.insert(0, str(EXAMPLES))  # the quickstart's recorder, evaluation wrapper and log readers

from lerobot_outputs import cli, first_and_last_frames, losses  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
ERROR = f"{Path(__file__).name}: error: "  # a command-line error is this one line


def _mt50() -> list[str]:
    """MetaWorld's fifty tasks, grouped by difficulty as LeRobot's ``metaworld_config.json`` groups them."""
    from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS

    return [task for group in DIFFICULTY_TO_TASKS.values() for task in group]


TASK_SETS = {
    "mt3": ["reach-v3", "button-press-topdown-v3", "drawer-close-v3"],
    "mt10": ["reach-v3", "push-v3", "pick-place-v3", "door-open-v3", "drawer-open-v3", "drawer-close-v3",
             "button-press-topdown-v3", "peg-insert-side-v3", "window-open-v3", "window-close-v3"],
    "mt50": _mt50(),
}
SHADOW_MAP = 1024  # the shadow map of --render shadows, in texels
RENDERS = {  # --render: how MuJoCo draws every frame, in recording and evaluation alike
    "lerobot": [],  # LeRobot's MetaworldEnv as it is: shadows, reflections, 4x multisampling
    "no-shadows": ["--no-shadows"],  # without shadows and reflections (the quickstart's)
    "flat": ["--no-shadows", "--no-multisampling"],  # and without anti-aliasing
    # shadows only: no reflections, no anti-aliasing, a 1024-texel shadow map (MetaWorld's 4096 costs 1.7x as
    # much a frame, and a 96 px frame barely shows the difference: time_renders.py)
    "shadows": ["--no-reflections", "--no-multisampling", f"--shadow-size={SHADOW_MAP}"],
}
RENDER_WORDS = {"lerobot": "as LeRobot's MetaworldEnv renders (shadows, reflections, 4x multisampling)",
                "no-shadows": "without shadows or reflections", "flat": "without shadows, reflections or multisampling",
                "shadows": "with shadows, without reflections or multisampling"}
HELDOUT_SEED = 200_000  # the held-out demonstrations of the checks stage (--heldout-demos)
EVAL_SEED = 10_000  # evaluation seeds start here (--eval-first-seed); demonstrations use 1000 * task index + attempt

# The policies and how each is trained and evaluated. ACT and Diffusion Policy are sized for a CPU as
# RT-1 is (no ImageNet download for any of them), with the same two evaluation settings tried for each
# (one trained model, two ways of executing its action chunks); RT-1 predicts one action per step and
# has no such setting (its recipe was chosen by the quickstart's search, results/quickstart/README.md).
POLICIES = {
    "rt1": {
        "label": "RT-1", "loss": "token cross-entropy", "settings": {"default": []},
        "train": lambda config, size: [f"--config_path={config}", f"--policy.image_size=[{size},{size}]"],
    },
    "act": {
        # ResNet-18 from scratch, transformer width 256 / feed-forward 1024 (not 512 / 3200: ~2.5x faster
        # steps), chunks of 20 actions for 40-120-step episodes, lr 1e-4 for a short schedule (its 1e-5
        # default is meant for ~100k steps). Settings: execute each chunk open-loop (as trained), or
        # query every step and average the overlapping chunks (ACT's temporal ensembling).
        "label": "ACT", "loss": "L1 + KL",
        "settings": {"chunk": [], "ensemble": ["--policy.n_action_steps=1", "--policy.temporal_ensemble_coeff=0.01"]},
        "train": lambda config, size: [
            "--policy.type=act", "--policy.pretrained_backbone_weights=null", "--policy.chunk_size=20",
            "--policy.n_action_steps=20", "--policy.dim_model=256", "--policy.dim_feedforward=1024",
            "--policy.optimizer_lr=1e-4", "--policy.optimizer_lr_backbone=1e-4"],
    },
    "diffusion": {
        # ResNet-18 from scratch (group norm, as LeRobot requires without pretrained weights), a U-Net of
        # 128/256/512 channels instead of 512/1024/2048, Diffusion Policy's simulation horizon (16 steps,
        # 2 observations, 8 executed), no random crop (a fixed camera, as RT-1's random shift is off),
        # DDIM with 10 denoising steps at inference. Settings: execute 8 actions per chunk, or 2.
        "label": "Diffusion", "loss": "noise MSE",
        "settings": {"n8": [], "n2": ["--policy.n_action_steps=2"]},
        "train": lambda config, size: [
            "--policy.type=diffusion", "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true",
            "--policy.crop_shape=null", "--policy.horizon=16", "--policy.n_action_steps=8",
            "--policy.drop_n_last_frames=7", "--policy.down_dims=[128,256,512]",
            "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10"],
    },
}


def rt1_amp(args: argparse.Namespace) -> tuple[str, ...]:
    """``lerobot-train`` arguments of RT-1 beyond its config: ``--rt1-amp`` (the config's ``use_amp``, or bf16
    autocast on / off) and each ``--rt1-arg`` as given."""
    amp = () if args.rt1_amp == "config" else (f"--policy.use_amp={str(args.rt1_amp == 'on').lower()}",)
    return (*amp, *(args.rt1_args or ()))


HOST_FLAGS = ("avx2", "avx512_bf16", "amx_tile")  # what decides a CPU's speed at RT-1 here (float32 or bf16)


def host() -> str:
    """This machine in a few words (its CPU, cores and vector units), e.g. "AMD EPYC, 2 cores, avx2 avx512_bf16":
    what an hour measured here is an hour of."""
    from lerobot_rt1.cpu_features import cpuinfo

    flags = set((cpuinfo("flags") or "").split())
    units = " ".join(f for f in HOST_FLAGS if f in flags) or "no avx2"
    return f"{cpuinfo('model name') or 'unknown CPU'}, {os.cpu_count()} cores, {units}"


def note_host(out: Path, stage: str) -> None:
    """Say in ``out``/hosts.json that this machine did ``stage``'s work (the last one to work on it)."""
    path = out / "hosts.json"
    hosts = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**hosts, stage: host()}, indent=1))


def add_host(results: dict, out: Path, stage: str) -> None:
    """Say in ``results["hosts"]`` which machine did ``stage``'s work under ``out`` (``note_host``), once
    ``results`` reports that work; outputs from before hosts were noted name none, and none is claimed."""
    path = out / "hosts.json"
    noted = json.loads(path.read_text()).get(stage) if path.exists() else None
    if noted:
        results["hosts"] = {**results.get("hosts", {}), stage: noted}


def trained_use_amp(checkpoint: Path) -> bool:
    """Whether the policy saved in ``checkpoint`` was trained under bf16 autocast (``use_amp``)."""
    return json.loads((checkpoint / "config.json").read_text())["use_amp"]


def trained_steps(out: Path) -> int:
    """Steps of the newest checkpoint under ``out`` (0 when there is none)."""
    return checkpoint_step(out / "checkpoints/last/pretrained_model") or 0


def step_checkpoint(out: Path, steps: int) -> Path:
    """The ``pretrained_model`` folder of the checkpoint the training in ``out`` saved at step ``steps``
    (``lerobot-train`` names it by the step; ``last`` moves on when the run is continued)."""
    from lerobot.common.train_utils import get_step_checkpoint_dir

    return get_step_checkpoint_dir(out, steps, steps) / "pretrained_model"


def finished_schedules(out: Path) -> dict[int, float]:
    """Training wall (s) of each finished schedule of the run in ``out``, by its steps: a run continued to
    a longer schedule keeps the record (and the checkpoint) of the shorter one."""
    path = out / "finished_schedules.json"
    return {int(k): v for k, v in json.loads(path.read_text()).items()} if path.exists() else {}


def record_schedule(out: Path, steps: int, wall: float) -> None:
    (out / "finished_schedules.json").write_text(json.dumps({**finished_schedules(out), steps: wall}))


def checkpoint_step(checkpoint: Path) -> int | None:
    """Training step of a ``lerobot-train`` checkpoint (its ``pretrained_model`` folder); None without one."""
    state = checkpoint.parent / "training_state/training_step.json"
    return json.loads(state.read_text())["step"] if state.exists() else None


def leg_log_name(out: Path, step: int | str = "*") -> str:
    """Name of the log of the training in ``out`` resumed from ``step`` ("*": a glob of all its resumed legs)."""
    return f"{out.name}_train_resume_{step}.log"


def training_losses(out: Path, log_freq: int) -> list[tuple[int, float]]:
    """(step, loss) of the training in ``out`` over all its legs: the first leg's log and one log per
    resumed leg (``leg_log_name``), each leg counted from the checkpoint it resumed;
    what a leg logged after the checkpoint that the next leg resumed from was trained again and is dropped."""
    first = (out.parent / f"{out.name}_train.log").read_text()
    first = first.split("Resuming data order")[0]  # older runs appended their resumed legs to the first log
    legs = sorted((int(log.stem.rsplit("_", 1)[1]), log.read_text())
                  for log in out.parent.glob(leg_log_name(out)))
    legs = [(0, first), *legs]
    ends = [start for start, _ in legs[1:]] + [None]
    return [(step, loss) for (start, text), end in zip(legs, ends, strict=True)
            for step, loss in losses(text, log_freq, first_step=start) if end is None or step <= end]


def train(policy: str, dataset: Path, out: Path, steps: int, batch_size: int, seed: int, size: int, config: Path,
          extra: tuple[str, ...] = (), save_every: int = 0, start: list[str] | None = None) -> float:
    """Train ``policy`` for ``steps``; returns the training wall time in seconds (all legs together).
    ``start``: the policy's arguments instead of ``POLICIES[policy]["train"]`` (e.g. ``--policy.path=...``).

    A finished run is reused, also one continued to a longer schedule since (then the ``steps`` schedule's
    wall, kept in ``finished_schedules.json``; ``step_checkpoint`` is its model); a run with fewer steps (a
    longer schedule asked for, or a run stopped after one of the checkpoints written every ``save_every``
    steps; 0: only at the end) is continued with ``lerobot-train --resume=true`` (weights, optimizer, RNG
    and data order restored), each leg logged on its own (``training_losses`` joins them).
    """
    save_freq = min(save_every, steps) if save_every > 0 else steps
    log = out.parent / f"{out.name}_train.log"
    done = trained_steps(out)
    if done == steps:
        return json.loads((out / "wall_s.json").read_text())["wall_s"]
    if done > steps:  # continued to a longer schedule since: the shorter one's checkpoint and wall
        wall = finished_schedules(out).get(steps)
        if wall is None or not step_checkpoint(out, steps).is_dir():
            raise SystemExit(f"{ERROR}{out} is trained to {done} steps and holds no finished {steps}-step schedule "
                             f"(its checkpoint and wall): ask for {done} steps or choose another --out")
        return wall
    out.parent.mkdir(parents=True, exist_ok=True)
    note_host(out.parent, f"train/{out.name}")  # from here on this machine trains
    # the start of the current leg and the training time of the legs before it, so that a pause between
    # legs is never counted as training
    started = out.parent / f"{out.name}_train_started.json"
    if done:
        if (out / "wall_s.json").exists():  # a finished shorter schedule
            previous = json.loads((out / "wall_s.json").read_text())["wall_s"]
            record_schedule(out, done, previous)
            (out / "wall_s.json").unlink()  # written again when this leg finishes
        else:  # stopped after a periodic checkpoint: the time until that checkpoint (what came after is redone)
            leg_start = json.loads(started.read_text())
            saved = (out / "checkpoints/last/training_state/training_step.json").resolve().stat().st_mtime
            previous = leg_start.get("before", 0.0) + max(0.0, saved - leg_start["time"])
        started.write_text(json.dumps({"time": time.time(), "before": previous}))
        leg = out.parent / leg_log_name(out, done)
        config = out / "checkpoints/last/pretrained_model/train_config.json"
        wall = previous + cli("lerobot-train", f"--config_path={config}", "--resume=true", f"--steps={steps}",
                              f"--save_freq={save_freq}", log=leg, echo=True)
        (out / "wall_s.json").write_text(json.dumps({"wall_s": wall, "legs": [previous, wall - previous]}))
        record_schedule(out, steps, wall)
        return wall
    if out.exists():  # a run stopped before its first checkpoint: start it again
        shutil.rmtree(out)
    for stale in out.parent.glob(leg_log_name(out)):  # legs of a run no longer there
        stale.unlink()
    policy_args = POLICIES[policy]["train"](config, size) if start is None else start
    args = [*policy_args, f"--dataset.repo_id=local/{dataset.name}",
            f"--dataset.root={dataset}", "--dataset.video_backend=pyav", "--policy.device=cpu",
            "--policy.push_to_hub=false", "--num_workers=1", f"--steps={steps}", f"--batch_size={batch_size}",
            f"--save_freq={save_freq}", f"--output_dir={out}", f"--seed={seed}", f"--log_freq={min(25, steps)}", *extra]
    out.parent.mkdir(parents=True, exist_ok=True)
    started.write_text(json.dumps({"time": time.time()}))
    wall = cli("lerobot-train", *args, log=log, echo=True)
    (out / "wall_s.json").write_text(json.dumps({"wall_s": wall}))
    record_schedule(out, steps, wall)
    return wall


def evaluate(checkpoint: Path, task: str, out: Path, episodes: int, max_steps: int, size: int | None,
             setting: list[str], run: bool = True, crop: list[int] | None = None,
             render: str = "lerobot", first_seed: int = EVAL_SEED, jobs: int = 1) -> dict | None:
    """Success of ``checkpoint`` in ``task`` over ``episodes`` episodes (seeds ``first_seed``, ``first_seed`` + 1,
    ...), the policy fed frames resized to ``size`` (None: MetaWorld's 480x480, as plain ``lerobot-eval``)
    from the window ``crop`` of the frame (None: all of it), rendered as ``render`` (``RENDERS``).

    ``metaworld_eval.py`` (LeRobot's evaluation loop), one env at a time (``--eval.batch_size=1``): a
    vectorised batch steps every env until the slowest episode ends, while one at a time each episode
    stops when it is solved; the seeds and success rate are the same either way. Videos in ``out/videos``.
    A finished evaluation of fewer episodes is extended, not redone: the missing seeds run into
    ``out_from<first seed>`` and the episodes join in seed order (one of more episodes than asked is an
    error). An evaluation of another training step of the checkpoint (a run continued to a longer
    schedule) is done again. ``run=False`` only reads a finished evaluation (None when there is none).
    ``jobs`` > 1: this is one of that many evaluations running at once, so it gets that share of the
    cores' threads (``job_threads``).
    """
    step = checkpoint_step(checkpoint)
    successes, max_rewards, wall_s, part, first, at_once = [], [], 0.0, out, first_seed, 1
    while len(successes) < episodes:
        info_file = part / "eval_info.json"
        # (a part written before evaluations recorded their step counts as of this one)
        if info_file.exists() and json.loads((part / "wall_s.json").read_text()).get("train_step", step) != step:
            if not run:
                return None
            shutil.rmtree(part)  # of an earlier checkpoint
        if not info_file.exists():
            if not run:
                return None
            part.parent.mkdir(parents=True, exist_ok=True)
            start = time.time()
            resize = [] if size is None else [f"--observation-size={size}"]
            if crop:
                resize.append("--observation-crop=" + ",".join(map(str, crop)))
            cli("python", str(EXAMPLES / "metaworld_eval.py"), *resize, *RENDERS[render],
                f"--max-episode-steps={max_steps}", f"--policy.path={checkpoint}", "--policy.device=cpu", *setting,
                "--env.type=metaworld", f"--env.task={task}", f"--eval.n_episodes={episodes - len(successes)}",
                "--eval.batch_size=1", f"--seed={first}", f"--output_dir={part}", log=part.parent / f"{part.name}.log",
                env=job_threads(jobs))
            (part / "wall_s.json").write_text(json.dumps({"wall_s": round(time.time() - start, 1), "train_step": step,
                                                          "jobs": jobs}))
        info = json.loads(info_file.read_text())
        done = [bool(s) for task_info in info["per_task"] for s in task_info["metrics"]["successes"]]
        if len(successes) + len(done) > episodes:
            raise SystemExit(f"{ERROR}{part} holds {len(done)} episodes from seed {first}, more than the "
                             f"{episodes} asked for in all: ask for {len(successes) + len(done)} or choose another "
                             "--out")
        successes += done
        max_rewards += [round(float(r), 3) for t in info["per_task"] for r in t["metrics"]["max_rewards"]]
        timing = json.loads((part / "wall_s.json").read_text())
        wall_s += timing["wall_s"]
        at_once = max(at_once, timing.get("jobs", 1))
        first = first_seed + len(successes)
        part = out.parent / f"{out.name}_from{first}"
    return {"success": sum(successes) / len(successes), "episodes": len(successes),
            "seeds": list(range(first_seed, first_seed + len(successes))), "successes": successes,
            "max_rewards": max_rewards, "max_steps": max_steps, "wall_s": round(wall_s, 1), "train_step": step,
            "jobs": at_once}


def job_threads(jobs: int) -> dict | None:
    """The environment of one of ``jobs`` evaluations run at once: each gets its share of this process's
    cores for PyTorch's and OpenMP's threads and for Mesa's software renderer (llvmpipe, MuJoCo's EGL
    without a GPU); None for one evaluation alone (this process's environment, every thread)."""
    if jobs == 1:
        return None
    share = str(max(1, len(os.sched_getaffinity(0)) // jobs))
    return {**os.environ, "OMP_NUM_THREADS": share, "MKL_NUM_THREADS": share, "LP_NUM_THREADS": share}


def render_flags(render: str) -> dict[str, bool | int | None]:
    """``record``'s (and ``set_render``'s) render arguments for ``--render`` (``RENDERS``)."""
    return {"shadows": render in ("lerobot", "shadows"), "reflections": render == "lerobot",
            "multisampling": render in ("lerobot", "no-shadows"),
            "shadow_size": SHADOW_MAP if render == "shadows" else None}


def recorded_render(recording: dict) -> str:
    """The ``--render`` a recording summary was made with."""
    from record_metaworld_demos import render_settings

    flags = dict(zip(("shadows", "reflections", "multisampling", "shadow_size"), render_settings(recording),
                     strict=True))
    return next(name for name in RENDERS if render_flags(name) == flags)


def closed_loop(checkpoint: Path, task: str, instruction: str, seeds: list[int], max_steps: int, size: int,
                out: Path, run: bool = True, crop: list[int] | None = None, render: str = "lerobot",
                jobs: int = 1) -> dict | None:
    """RT-1 in ``task``'s env told ``instruction``, one episode per seed, at most ``max_steps`` steps each.

    LeRobot's env (with the frames and cap of ``metaworld_eval.py``), processors and policy; kept in
    ``out`` (JSON) and reused by a re-run with the same instruction, seeds and cap; ``run=False`` only
    reads that (None when there is none). ``jobs``: how many loops ran at once (``closed_loops``), recorded.
    """
    if out.exists():
        kept = json.loads(out.read_text())
        if (kept["instruction"], kept["seeds"], kept["max_steps"]) == (instruction, seeds, max_steps):
            return kept
    if not run:
        return None
    import numpy as np
    import torch
    from lerobot.envs.metaworld import MetaworldEnv
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors
    from metaworld_eval import patch_metaworld_env, restore_metaworld_env
    from metaworld_goal_view import TASKS as GOAL_TASKS
    from metaworld_goal_view import final_error

    from lerobot_rt1 import RT1Policy

    policy = RT1Policy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    patch_metaworld_env(max_steps, size, crop, **render_flags(render))
    try:
        solved_in, errors, start = [], [], time.time()
        env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
        for seed in seeds:
            observation, _ = env.reset(seed=seed)
            policy.reset()
            ended = None
            for step in range(1, max_steps + 1):
                batch = preprocess_observation({k: np.asarray(v)[None] for k, v in observation.items()})
                batch["task"] = [instruction]
                with torch.inference_mode():
                    action = post(policy.select_action(pre(batch)))[0].numpy()
                (observation, _, terminated, truncated, info), ended = step_measuring_end(
                    env, action, lambda: final_error(env, task) if task in GOAL_TASKS else {})
                if info.get("is_success"):
                    solved_in.append(step)
                    break
                if terminated or truncated:
                    break
            if task in GOAL_TASKS:  # where it ended, against the goal the camera shows as a dot
                end = ended if ended is not None else final_error(env, task)  # (not reset: ran out of steps)
                errors.append({"seed": seed, "success": bool(info.get("is_success")), **end})
        env.close()
    finally:  # a recording later in this process must get LeRobot's own full frames
        restore_metaworld_env()
    result = {"task": task, "instruction": instruction, "seeds": seeds, "max_steps": max_steps,
              "success": len(solved_in) / len(seeds), "solved_in_steps": solved_in,
              "wall_s": round(time.time() - start, 1), "jobs": jobs}
    if errors:
        result["final_error"] = errors
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return result


def closed_loops(calls: list[dict], jobs: int) -> Iterator[dict | None]:
    """``closed_loop(**call)`` of each of ``calls``, yielded in order; with ``jobs`` > 1, the loops not kept
    yet run ``jobs`` at a time, each in a process of its own with its share of the cores' threads
    (``job_threads``), and each result records ``jobs`` (its wall overlaps the others')."""
    if jobs == 1:
        yield from (closed_loop(**call) for call in calls)
        return
    kept = [closed_loop(**{**call, "run": False}) for call in calls]
    todo = [k is None and call["run"] for k, call in zip(kept, calls, strict=True)]
    if not any(todo):
        yield from kept
        return
    share = {k: v for k, v in job_threads(jobs).items() if k.endswith("_NUM_THREADS")}
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_use_threads,
                             initargs=(share,)) as pool:
        pending = [pool.submit(closed_loop, **call, jobs=jobs) if run else None
                   for call, run in zip(calls, todo, strict=True)]
        try:
            for k, future in zip(kept, pending, strict=True):
                yield k if future is None else future.result()
        finally:  # a failed loop (or a stopped study) starts no more
            for future in pending:
                if future is not None:
                    future.cancel()


def _use_threads(share: dict[str, str]) -> None:
    """Start of a process of ``closed_loops``: its threads for PyTorch, OpenMP and Mesa's llvmpipe."""
    import torch

    os.environ.update(share)
    torch.set_num_threads(int(share["OMP_NUM_THREADS"]))


def fit_on_heldout(args: argparse.Namespace, tasks: list[str], recording: dict) -> dict:
    """RT-1's fit on ``--heldout-demos`` new expert demonstrations of each task (recorded once into
    ``out/heldout``, with the training recording's frames, render and step cap) at every ``--fit-every``
    steps' checkpoint (``heldout_fit.py``)."""
    from heldout_fit import heldout_fit
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS
    from record_metaworld_demos import record

    root = args.out / "heldout"
    if not (root / "recording_summary.json").exists():
        record(root, tasks, args.heldout_demos, args.size, max_steps=args.record_max_steps, seed=HELDOUT_SEED,
               crop=args.crop, **render_flags(args.render))
    heldout = json.loads((root / "recording_summary.json").read_text())
    if {t: v["episodes"] for t, v in heldout["tasks"].items()} != dict.fromkeys(tasks, args.heldout_demos):
        raise SystemExit(f"{ERROR}{root} holds other held-out demonstrations than --heldout-demos "
                         f"{args.heldout_demos} of each task: remove it or choose another --out")
    check_unseen(heldout, range(args.eval_first_seed, args.eval_first_seed + args.eval_episodes))
    for task, kept in heldout["tasks"].items():
        shared = set(kept["seeds"]) & set(recording["tasks"][task]["seeds"])
        if shared:
            raise SystemExit(f"{ERROR}held-out seeds {sorted(shared)} of {task} are also its training seeds")
    runs = args.out / "rt1" / "checkpoints"
    saved = {int(d.name): d / "pretrained_model" for d in runs.iterdir() if d.name.isdigit()}
    fit = heldout_fit({s: d for s, d in saved.items() if s % args.fit_every == 0 and s <= args.steps}, root,
                      args.heldout_frames,
                      args.out / f"heldout_fit_{args.heldout_frames}", {t: args.heldout_demos for t in tasks},
                      {t: TASK_DESCRIPTIONS[t] for t in tasks})
    return {"demos": args.heldout_demos, "seeds": {t: v["seeds"] for t, v in heldout["tasks"].items()},
            "expert_failures_skipped": {t: v["expert_failures_skipped"] for t, v in heldout["tasks"].items()},
            "record_wall_s": heldout["wall_s"], **fit}


def step_measuring_end(env, action, measure):
    """``env.step(action)`` and, when the step ended the episode, ``measure()`` of the state it ended in
    (else None): LeRobot's ``MetaworldEnv`` resets a terminated episode inside ``step``, so anything read
    afterwards sees the next episode's scene."""
    measured = []
    reset = env.reset

    def measure_then_reset(*args, **kwargs):
        measured.append(measure())
        return reset(*args, **kwargs)

    env.reset = measure_then_reset
    try:
        result = env.step(action)
    finally:
        del env.reset  # the class's own method again
    return result, (measured[0] if measured else None)


# Published MT50 scores (percent), 50 demonstrations per task and 10 evaluation episodes per task: SmolVLA's
# Table 2 (Shukor et al., 2025) and Evo-1 (2025). "Avg" is the plain mean of the group scores; a group score
# is given only where it is quoted here (SmolVLA-0.45B: (82.5 + 41.8 + 45.0 + 60.0) / 4 = 57.3).
PUBLISHED_MT50 = {
    "Diffusion Policy": {"avg": 10.5},
    "TinyVLA": {"avg": 31.6},
    "pi0": {"avg": 50.5},
    "SmolVLA-0.45B": {"easy": 82.5, "medium": 41.8, "hard": 45.0, "very_hard": 60.0, "avg": 57.3},
    "SmolVLA-2.25B": {"avg": 68.2},
    "Evo-1": {"avg": 80.6},
}
SHORT_OF = 0.5  # tasks solved less often than this are listed under "where it falls short"


def mean_success(evals: dict, tasks: list[str]) -> float | None:
    """Mean success over ``tasks``; None until every task is evaluated."""
    return sum(evals[t]["success"] for t in tasks) / len(tasks) if all(t in evals for t in tasks) else None


def difficulty_groups(tasks: list[str]) -> dict[str, list[str]]:
    """LeRobot's MetaWorld difficulty groups (``metaworld_config.json``: easy, medium, hard, very_hard) of which
    every task is in ``tasks``; empty unless the tasks cover a whole group (MT50 covers all four)."""
    from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS

    return {group: list(members) for group, members in DIFFICULTY_TO_TASKS.items()
            if members and set(members) <= set(tasks)}


def check_unseen(recording: dict, seeds: range) -> None:
    """A one-line error unless no task's demonstrations (kept or skipped) used one of the evaluation ``seeds``
    (the recorder gives the ``i``-th task's attempt ``a`` the seed ``1000 * i + a``, so beyond ten tasks the
    default evaluation seeds 10000.. are the eleventh task's first demonstrations)."""
    for task, recorded in recording["tasks"].items():
        used = sorted(set(seeds) & {*recorded["seeds"], *recorded.get("skipped_seeds", [])})
        if used:
            highest = max(s for r in recording["tasks"].values() for s in (*r["seeds"], *r.get("skipped_seeds", [])))
            raise SystemExit(f"{ERROR}the evaluation seeds {seeds.start}-{seeds.stop - 1} include {task}'s "
                             f"demonstration seeds {used}: pass --eval-first-seed above {highest}")


def tasks_to_evaluate(tasks: list[str], eval_groups: list[str] | None) -> set[str]:
    """The tasks the evaluation stage runs: all of ``tasks``, or those of the difficulty groups
    ``eval_groups`` (``--eval-groups``), each of which must lie wholly within ``tasks``."""
    if not eval_groups:
        return set(tasks)
    groups = difficulty_groups(tasks)
    unknown = [g for g in eval_groups if g not in groups]
    if unknown:
        raise SystemExit(f"{ERROR}--eval-groups {unknown}: expected difficulty groups whose tasks are all "
                         f"among --tasks, here {list(groups) or 'none'}")
    return {t for g in eval_groups for t in groups[g]}


def all_four_groups(groups: dict[str, list[str]]) -> bool:
    """Whether ``groups`` (``difficulty_groups``) are all of MT50's four: the published "Avg", the mean of the
    group means, is defined only then (on a subset it would weigh other groups)."""
    from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS

    return set(groups) == {g for g, members in DIFFICULTY_TO_TASKS.items() if members}


def group_success(evals: dict, groups: dict[str, list[str]]) -> dict:
    """Each group's mean success and, as published MT50 tables score it ("Avg"), the plain mean of the group
    means (not of the tasks); None where a group is not fully evaluated yet, or the groups are not all four."""
    per_group = {group: mean_success(evals, members) for group, members in groups.items()}
    done = [m for m in per_group.values() if m is not None]
    group_mean = sum(done) / len(done) if all_four_groups(groups) and len(done) == len(groups) else None
    return {"groups": per_group, "group_mean": group_mean}


def group_frame_sheets(frames: Path, run: str, groups: dict[str, list[str]], evals: dict) -> None:
    """``frames/<run>_group_<group>.jpg`` for each difficulty group whose tasks are all evaluated: each task's
    frame sheet (``<run>_<task>.jpg``: first and last frame of every episode) as one row, labelled with the
    task and its success."""
    from PIL import Image, ImageDraw

    for group, members in groups.items():
        sheets = [frames / f"{run}_{task}.jpg" for task in members]
        if not all(task in evals for task in members) or not all(sheet.exists() for sheet in sheets):
            continue
        rows = [Image.open(sheet).convert("RGB") for sheet in sheets]
        label_w = 230
        out = Image.new("RGB", (label_w + max(r.width for r in rows), sum(r.height for r in rows)), "white")
        draw, y = ImageDraw.Draw(out), 0
        for task, row in zip(members, rows, strict=True):
            out.paste(row, (label_w, y))
            e = evals[task]
            draw.text((6, y + row.height // 2 - 12), f"{task}\n{round(e['success'] * e['episodes'])}/{e['episodes']}",
                      fill="black")
            y += row.height
        out.save(frames / f"{run}_group_{group}.jpg", quality=80)


def published_comparison(results: dict, cols: list[tuple[str, str, str]], groups: dict[str, list[str]]) -> list[str]:
    """results.md's lines setting the MT50 group scores beside the published ones (``PUBLISHED_MT50``), and,
    per group, the tasks solved less often than ``SHORT_OF`` with how far their failed episodes got (the
    median of their best reward, against that of the task's solved episodes: the reward's scale differs by
    task, and an episode can succeed below its top)."""
    def pct(m: float | None) -> str:
        return "-" if m is None else f"{m:.1f}"

    names = [*groups, "avg"]
    lines = ["", "Beside the published MT50 scores (percent; \"Avg\" is the mean of the four group scores; "
             "published: 50 demonstrations and 10 episodes per task):", "",
             "| policy | " + " | ".join(f"{g.replace('_', ' ')} ({len(m)})" for g, m in groups.items())
             + f" | Avg | pooled over {len(results['tasks'])} |", "|---|" + "---|" * (len(names) + 1)]
    for method, scores in PUBLISHED_MT50.items():
        lines.append(f"| {method} (published) | " + " | ".join(pct(scores.get(n)) for n in names) + " | - |")
    for name, setting, label in cols:
        scored = results["policies"][name]["group_success"][setting]
        own = [scored["groups"][g] for g in groups] + [scored["group_mean"], results["policies"][name]
                                                       ["mean_success"][setting]]
        lines.append(f"| **{label}, here** | " + " | ".join(pct(None if m is None else 100 * m) for m in own) + " |")
    for name, setting, label in cols:
        evals = results["policies"][name]["eval"].get(setting, {})
        short = {g: [t for t in members if t in evals and evals[t]["success"] < SHORT_OF]
                 for g, members in groups.items()}
        if not any(short.values()):
            continue
        lines += ["", f"Where {label} falls short (under {SHORT_OF:.0%} of episodes; in brackets the median best "
                  "reward of its failed episodes against that of its solved ones, MetaWorld's shaped reward whose "
                  "scale differs by task, and the expert failures skipped in recording):"]
        for group, tasks in short.items():
            if not tasks:
                continue
            cells = []
            for task in tasks:
                e = evals[task]
                best = {ok: [r for r, solved in zip(e.get("max_rewards", []), e["successes"], strict=False)
                             if solved == ok] for ok in (False, True)}
                reward = " vs ".join(f"{statistics.median(best[ok]):.1f}" if best[ok] else "-" for ok in (False, True))
                skipped = results["recording"]["tasks"].get(task, {}).get("expert_failures_skipped", "-")
                cells.append(f"{task.removesuffix('-v3')} {round(e['success'] * e['episodes'])}/{e['episodes']} "
                             f"({reward}; {skipped})")
            lines.append(f"- {group.replace('_', ' ')}: " + ", ".join(cells))
    return lines


def spearman(x: list[float], y: list[float]) -> float | None:
    """Spearman's rank correlation of ``x`` and ``y``; None where either is constant (or too short)."""
    try:
        return statistics.correlation(x, y, method="ranked")
    except statistics.StatisticsError:
        return None


def recorded_episode_tasks(recording: dict) -> list[str]:
    """The task of each episode of a recording, in the order stored: task by task in the recording's order,
    and, for a recording that extends another (``--extend-recording``), the extended recording's episodes
    first, then the added ones, again task by task."""
    before = recording.get("extends", {}).get("episodes", {})
    tasks = recording["tasks"]
    return ([t for t in tasks for _ in range(before.get(t, 0))]
            + [t for t, v in tasks.items() for _ in range(v["episodes"] - before.get(t, 0))])


def demonstration_grasps(dataset: Path, recording: dict) -> dict[str, float]:
    """Per task, the fraction of its demonstrations in which the expert closes the gripper partway through:
    a gripper command (``action[3]``) at or below 0 followed by one above 0. These are the tasks whose
    expert picks up or grips an object at a moment it chooses; the others keep one gripper command
    throughout (open, or closed to push with). Episodes are matched to tasks by their stored order
    (``recorded_episode_tasks``, checked against each episode's instruction by ``episode_spans``)."""
    import numpy as np
    import pyarrow.parquet as pq
    from heldout_fit import episode_spans
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    spans = episode_spans(dataset, recorded_episode_tasks(recording),
                          {t: v["description"] for t, v in recording["tasks"].items()})
    meta = LeRobotDatasetMetadata(f"local/{dataset.name}", root=dataset)
    grip = np.empty(meta.total_frames, np.float32)
    for file in sorted({meta.get_data_file_path(e) for e in range(meta.total_episodes)}):
        table = pq.read_table(dataset / file, columns=["index", "action"])  # not the frames: only the commands
        grip[table["index"].to_numpy()] = np.stack(table["action"].to_numpy(zero_copy_only=False))[:, 3]
    closes: dict[str, list[bool]] = {t: [] for t in recording["tasks"]}
    for task, start, end in spans:
        g = grip[start:end]
        closes[task].append(bool(np.any((g[:-1] <= 0) & (g[1:] > 0))))
    return {t: sum(c) / len(c) if c else 0.0 for t, c in closes.items()}


def grasp_lines(results: dict, groups: dict[str, list[str]]) -> list[str]:
    """results.md's line on RT-1's success in the tasks whose expert grasps (``demonstration_grasps``: in at
    least half of the demonstrations) against the others, overall and by group."""
    rt1 = results["policies"].get("rt1", {}).get("eval", {}).get("default", {})
    grasps = results.get("demonstration_grasps", {})
    if not grasps or any(t not in rt1 for t in grasps):
        return []
    grasping = {t for t in grasps if grasps[t] >= 0.5}

    def rate(members: list[str]) -> str:
        if not members:
            return "- (no task)"
        n = len(members)
        return f"{statistics.fmean(rt1[t]['success'] for t in members):.0%} ({n} task{'s' if n > 1 else ''})"

    line = (f"Grasping: RT-1's mean success is {rate(sorted(grasping))} where the expert closes the gripper partway "
            f"through (in at least half of its demonstrations), {rate(sorted(set(grasps) - grasping))} where it "
            "keeps one gripper command throughout")
    if groups:
        line += " (by group, grasping against not: " + "; ".join(
            f"{g.replace('_', ' ')} {rate([t for t in m if t in grasping])} against "
            f"{rate([t for t in m if t not in grasping])}" for g, m in groups.items()) + ")"
    return ["", line + "."]


def seen_configs_lines(results: dict, groups: dict[str, list[str]]) -> list[str]:
    """results.md's lines on RT-1 in the configurations its demonstrations were recorded in (``--seen-configs``),
    beside its score on unseen seeds: what a protocol of fixed configurations would report."""
    seen = results.get("seen_configs")
    if not seen or not seen["evals"]:
        return []
    evals, unseen = seen["evals"], results["policies"].get("rt1", {}).get("eval", {}).get("default", {})

    def pct(m: float | None) -> str:
        return "-" if m is None else f"{100 * m:.1f}"

    line = (f"On the demonstrations' own configurations (the first {seen['episodes']} demonstration seeds of each "
            f"task, RT-1's closed loop of the checks): {len(evals)} of {len(results['tasks'])} tasks run, mean "
            f"{pct(sum(e['success'] for e in evals.values()) / len(evals))} %")
    if groups:
        scored = group_success(unseen, groups)
        line += "; by group (these configurations / unseen seeds): " + ", ".join(
            f"{g.replace('_', ' ')} {pct(seen['groups'][g])} / {pct(scored['groups'][g])}" for g in groups)
        line += (f"; mean of the group means {pct(seen['group_mean'])} / {pct(scored['group_mean'])}")
    return ["", line + "."]


def heldout_lines(results: dict, groups: dict[str, list[str]]) -> list[str]:
    """results.md's lines on RT-1's fit to held-out demonstrations (``fit_on_heldout``), checkpoint by
    checkpoint: by group where the tasks make whole groups, else by task."""
    fit = results["heldout_fit"]
    steps, per_task = fit["steps"], fit["tasks"]
    rows = groups or {t: [t] for t in per_task}
    lines = ["", f"Held-out fit: RT-1's token cross-entropy (its training loss) on {fit['demos']} new expert "
             f"demonstrations of each task (seeds from {HELDOUT_SEED}, {fit['frames_per_task']} frames a task, eval "
             "mode), at each checkpoint; the last column is the token accuracy at the last one:", "",
             "| | " + " | ".join(f"step {s}" for s in steps) + " | token accuracy |",
             "|---|" + "---|" * (len(steps) + 1)]
    for row, members in rows.items():
        ce = [statistics.fmean(per_task[t]["ce"][k] for t in members) for k in range(len(steps))]
        acc = statistics.fmean(per_task[t]["token_acc"][-1] for t in members)
        lines.append(f"| {row.replace('_', ' ')} | " + " | ".join(f"{c:.2f}" for c in ce) + f" | {acc:.0%} |")
    rt1 = results["policies"].get("rt1", {}).get("eval", {}).get("default", {})
    both = [t for t in per_task if t in rt1]
    rho = spearman([per_task[t]["token_acc"][-1] for t in both], [rt1[t]["success"] for t in both]) if both else None
    if rho is not None:
        lines += ["", f"Across the {len(both)} tasks, held-out token accuracy at step {steps[-1]} and success rank "
                  f"together with Spearman's rho = {rho:.2f}."]
    return lines


def plot_heldout(results: dict, groups: dict[str, list[str]], path: Path) -> None:
    """heldout_fit.png: the held-out cross-entropy by checkpoint (per group, or per task), and each task's
    held-out token accuracy at the last checkpoint against its success."""
    import matplotlib.pyplot as plt

    fit = results["heldout_fit"]
    steps, per_task = fit["steps"], fit["tasks"]
    rows = groups or {t: [t] for t in per_task}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for k, (row, members) in enumerate(rows.items()):
        axes[0].plot(steps, [statistics.fmean(per_task[t]["ce"][i] for t in members) for i in range(len(steps))],
                     marker="o", color=f"C{k}", label=row.replace("_", " "))
    losses = results["policies"].get("rt1", {}).get("loss_curve")
    if losses:
        axes[0].plot(*zip(*losses, strict=True), color="grey", lw=0.6, alpha=0.6, label="training loss (all tasks)")
    axes[0].set_xlabel("training step")
    axes[0].set_ylabel("token cross-entropy")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    axes[0].set_title("held-out demonstrations")
    rt1 = results["policies"].get("rt1", {}).get("eval", {}).get("default", {})
    for k, (row, members) in enumerate(rows.items()):
        done = [t for t in members if t in rt1]
        axes[1].scatter([per_task[t]["token_acc"][-1] for t in done], [rt1[t]["success"] for t in done],
                        color=f"C{k}", label=row.replace("_", " "))
        for t in done:
            if rt1[t]["success"] < SHORT_OF:
                axes[1].annotate(t.removesuffix("-v3"), (per_task[t]["token_acc"][-1], rt1[t]["success"]),
                                 fontsize=6, xytext=(2, 2), textcoords="offset points")
    axes[1].set_xlabel(f"held-out token accuracy, step {steps[-1]}")
    axes[1].set_ylabel("success (unseen seeds)")
    axes[1].set_ylim(-0.05, 1.05)
    axes[1].set_title("fit against success, per task")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def columns(results: dict) -> list[tuple[str, str, str]]:
    """(policy, setting, label) of every policy setting in ``results``, in POLICIES order."""
    out = []
    for name, spec in POLICIES.items():
        if name in results["policies"]:
            for setting in spec["settings"]:
                label = spec["label"] if len(spec["settings"]) == 1 else f"{spec['label']} ({setting})"
                out.append((name, setting, label))
    return out


def write_results(results: dict, results_dir: Path) -> None:
    """results.json, results.md and results.png from what is finished (unfinished cells say so)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results_dir.mkdir(parents=True, exist_ok=True)
    tasks, cols = results["tasks"], columns(results)
    groups = difficulty_groups(tasks)
    for name, entry in results["policies"].items():
        entry["mean_success"] = {s: mean_success(entry["eval"].get(s, {}), tasks) for s in POLICIES[name]["settings"]}
        if groups:
            entry["group_success"] = {s: group_success(entry["eval"].get(s, {}), groups)
                                      for s in POLICIES[name]["settings"]}
    (results_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    def cell(name: str, setting: str, task: str) -> str:
        e = results["policies"][name]["eval"].get(setting, {}).get(task)
        if e:
            return f"{round(e['success'] * e['episodes'])}/{e['episodes']}"
        return "not run yet" if task in evaluated else "outside --eval-groups"

    ev, size = results["eval"], results["size"]
    evaluated = tasks_to_evaluate(tasks, ev.get("groups"))
    first = ev.get("first_seed", EVAL_SEED)
    lines = [f"Success on seeds {first}-{first + ev['episodes'] - 1} (no demonstration used them), "
             f"episodes capped at {ev['max_steps']} steps for every policy, frames {size}x{size}"
             + (f" from the window (top, left, height, width) {tuple(results['crop'])} of MetaWorld's 480x480"
                if results.get("crop") else "")
             + f", rendered {RENDER_WORDS[recorded_render(results['recording'])]} in recording and evaluation alike.",
             "", "| task | instruction | " + " | ".join(["demonstrations", *(label for *_, label in cols)]) + " |",
             "|---|---|---|" + "---|" * len(cols)]
    for task in tasks:
        recorded = results["recording"]["tasks"].get(task, {})
        demos = f"{recorded['episodes']} ({recorded['expert_failures_skipped']} skipped)" if recorded else "-"
        lines.append(f"| {task} | {results['instructions'][task]} | "
                     + " | ".join([demos, *(cell(n, s, task) for n, s, _ in cols)]) + " |")
    means = [results["policies"][n]["mean_success"][s] for n, s, _ in cols]
    def shown(m: float | None) -> str:
        return f" {'-' if m is None else f'**{m:.0%}**'} |"

    lines.append(("| **mean over tasks (pooled)** | | |" if groups else "| **mean** | | |")
                 + "".join(shown(m) for m in means))
    for group, members in groups.items():
        lines.append(f"| **{group.replace('_', ' ')} ({len(members)} tasks)** | | |" + "".join(
            shown(results["policies"][n]["group_success"][s]["groups"][group]) for n, s, _ in cols))
    if all_four_groups(groups):
        lines.append("| **mean of the group means (published \"Avg\")** | | |" + "".join(
            shown(results["policies"][n]["group_success"][s]["group_mean"]) for n, s, _ in cols))
    if groups:
        lines += published_comparison(results, cols, groups)
    for check in results.get("language_swap", []):
        lines += ["", f"Language swap, RT-1 in `{check['env_task']}`: its own instruction "
                  f"{check['right']['success']:.0%}, the instruction of `{check['wrong_task']}` "
                  f"{check['wrong']['success']:.0%} ({len(check['right']['seeds'])} unseen seeds)."]
    for check in results.get("paraphrase", []):
        lines += ["", f"Paraphrase, RT-1 in `{check['task']}`: its own instruction \"{check['own']['instruction']}\" "
                  f"{check['own']['success']:.0%}, told \"{check['paraphrase']['instruction']}\" (never in training) "
                  f"{check['paraphrase']['success']:.0%} ({len(check['own']['seeds'])} unseen seeds)."]
    lines += grasp_lines(results, groups)
    if results.get("heldout_fit"):
        lines += heldout_lines(results, groups)
    for check in results.get("seen_vs_unseen", []):
        lines += ["", f"Seen vs unseen, RT-1 in `{check['task']}`: the demonstrations' own seeds "
                  f"{check['seen']['success']:.0%}, unseen seeds {check['unseen']['success']:.0%}."]
        failed = [e for e in check["unseen"].get("final_error", []) if not e["success"]]
        if failed:
            cm = {k: 100 * statistics.median(e[k] for e in failed)
                  for k in ("distance_m", "along_ray_m", "across_ray_m")}
            lines[-1] += (f" Its {len(failed)} unseen failures end a median {cm['distance_m']:.1f} cm from the goal: "
                          f"{cm['along_ray_m']:.1f} cm along the camera ray through the goal, {cm['across_ray_m']:.1f} "
                          "cm across it.")
    lines += seen_configs_lines(results, groups)
    full = results.get("act_full_frames")
    if full:
        resized = results["policies"].get("act", {}).get("eval", {}).get("chunk", {}).get(full["task"])
        against = ""
        if resized:
            against = f", against {resized['success']:.0%} with the {size}x{size} frames it was trained on"
        lines += ["", f"ACT fed MetaWorld's 480x480 frames (plain `lerobot-eval`, as in the three-task round) in "
                  f"`{full['task']}`: {full['success']:.0%}{against}."]
    scaling = results.get("scaling")
    if scaling and scaling["runs"]:
        runs = sorted(scaling["runs"].values(), key=lambda r: r["demos"])
        precision = {"bf16 autocast" if r.get("use_amp", True) else "fp32" for r in runs}
        points = ", ".join(f"{r['demos']} demos {r['success']:.0%} ({sum(r['successes'])}/{r['episodes']})"
                           + (f" ({'bf16' if r.get('use_amp', True) else 'fp32'})" if len(precision) > 1 else "")
                           for r in runs)
        trained = f" in {precision.pop()}" if len(precision) == 1 else ""
        size = scaling["recording"]["size"]
        lines += ["", f"Data scaling, RT-1 on `{scaling['task']}` alone, {size}x{size} frames, {scaling['steps']} "
                      f"steps{trained}: {points}."]

    def so_far(name: str, setting: str) -> str:  # an evaluation still running reports the tasks done
        done = len(results["policies"].get(name, {}).get("eval", {}).get(setting, {}))
        return f" ({done} of {len(tasks)} tasks so far)" if done < len(tasks) else ""

    def at_once(name: str, setting: str) -> str:  # --eval-jobs: the tasks' walls overlap
        jobs = max((e.get("jobs", 1) for e in results["policies"][name]["eval"].get(setting, {}).values()), default=1)
        return f" (the sum of the tasks' evaluations, up to {jobs} at a time)" if jobs > 1 else ""

    walls = results["wall_s"]
    parts = [f"recording {walls['record'] / 60:.1f} min"] + [
        f"{POLICIES[n]['label']} training {w / 60:.1f} min" for n, w in walls.get("train", {}).items()] + [
        f"{label} evaluation {walls['eval'][f'{n}/{s}'] / 60:.1f} min{at_once(n, s)}{so_far(n, s)}"
        for n, s, label in cols if f"{n}/{s}" in walls.get("eval", {})]
    lines += ["", f"Training: {results['steps']} steps, batch {results['batch_size']}, seed {results['seed']}. "
              "Wall time (2 CPU cores): " + ", ".join(parts) + "."]
    (results_dir / "results.md").write_text("\n".join(lines) + "\n")

    # per task, then the training loss, then (where that stage ran) data scaling; fifty tasks get a wider
    # panel, upright names and their difficulty groups marked
    scaled = bool(scaling and scaling["runs"])
    many = len(tasks) > 12
    ratios = [7 if many else 3, 1.2] + ([1] if scaled else [])
    fig, axes = plt.subplots(1, len(ratios), figsize=(sum(ratios) * 17 / 5.2, 5.2 if many else 4.2),
                             gridspec_kw={"width_ratios": ratios})
    width = 0.8 / max(len(cols), 1)
    for k, (name, setting, label) in enumerate(cols):  # a column keeps its slot and colour while others run
        evals = results["policies"][name]["eval"].get(setting, {})
        if not evals:  # not evaluated: no bars and no legend entry (results.md says why)
            continue
        xs = [i + (k - (len(cols) - 1) / 2) * width for i, t in enumerate(tasks) if t in evals]
        axes[0].bar(xs, [evals[t]["success"] for t in tasks if t in evals], width, label=label, color=f"C{k}")
    names = [t.removesuffix("-v3") for t in tasks]
    if many:
        axes[0].set_xticks(range(len(tasks)), names, rotation=90, fontsize=8)
    else:
        axes[0].set_xticks(range(len(tasks)), names, rotation=25, ha="right")
    axes[0].set_xlim(-0.6, len(tasks) - 0.4)
    if groups and many:
        first = 0
        for group, members in groups.items():
            last = first + len(members)
            if first:
                axes[0].axvline(first - 0.5, color="0.5", lw=0.8, ls=":")
            axes[0].text((first + last - 1) / 2, 1.07, f"{group.replace('_', ' ')} ({len(members)})", ha="center",
                         fontsize=9)
            first = last
    axes[0].set_ylim(0, 1.13 if groups and many else 1.05)
    axes[0].set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    axes[0].set_ylabel("success rate")
    if axes[0].containers:
        axes[0].legend(fontsize=8, ncol=len(axes[0].containers), loc="lower right" if many else "best")
    axes[0].set_title("success per task (lerobot-eval loop, unseen seeds)", pad=18 if groups and many else 6)
    for name, entry in results["policies"].items():
        if entry["loss_curve"]:
            spec = POLICIES[name]
            axes[1].plot(*zip(*entry["loss_curve"], strict=True), label=f"{spec['label']} ({spec['loss']})")
    axes[1].set_xlabel("training step")
    axes[1].set_yscale("log")
    if axes[1].lines:
        axes[1].legend(fontsize=8)
    axes[1].set_title("training loss")
    if scaled:
        points = sorted((int(n), r["success"], r["episodes"]) for n, r in scaling["runs"].items())
        demos, rates, episodes = zip(*points, strict=True)
        stderr = [(p * (1 - p) / e) ** 0.5 for p, e in zip(rates, episodes, strict=True)]  # binomial
        axes[2].errorbar(demos, rates, yerr=stderr, marker="o", capsize=3)
        axes[2].set_xscale("log")
        axes[2].minorticks_off()
        axes[2].set_xticks(demos, [str(n) for n in demos])
        axes[2].set_ylim(0, 1.05)
        axes[2].set_xlabel("demonstrations")
        axes[2].set_title(f"RT-1 data scaling ({scaling['task']}, ±1 s.e.)")
    fig.tight_layout()
    fig.savefig(results_dir / "results.png", dpi=100)
    plt.close(fig)
    if results.get("heldout_fit"):
        plot_heldout(results, groups, results_dir / "heldout_fit.png")


def previous_results(results_dir: Path, results: dict) -> dict:
    """The ``results.json`` already in ``results_dir`` if it reports this same study (tasks, recording
    seeds, steps, batch size, seed, frames, evaluation protocol), else {}. What it reports and this run
    cannot read from its cache under ``--out`` (a machine without the earlier outputs) stays reported
    instead of vanishing from the committed files."""
    path = results_dir / "results.json"
    if not path.exists():
        return {}
    previous = json.loads(path.read_text())
    return previous if study_identity(previous) == study_identity(results) else {}


def study_identity(results: dict) -> dict:
    """What makes two results.json the same study: tasks, steps, batch size, seed, frames, evaluation
    protocol and each task's recording seeds."""
    seeds = {t: v.get("seeds") for t, v in results.get("recording", {}).get("tasks", {}).items()}
    evaluation = {"groups": None, **results.get("eval", {})}  # (results written before --eval-groups: every task)
    return {**{k: results.get(k) for k in ("tasks", "steps", "batch_size", "seed", "size", "crop")},
            "eval": evaluation, "recording seeds": seeds, "rt1_args": results.get("rt1_args") or []}


def keep_reported(results: dict, previous: dict) -> None:
    """Copy into ``results`` what ``previous`` reports: the policies' columns, walls and checks (each
    replaced when this run trains the policy or finds its training finished under ``--out``) and the
    scaling points (replaced when evaluated again)."""
    results["policies"].update(previous.get("policies", {}))
    for stage in ("train", "eval"):
        results["wall_s"][stage].update(previous.get("wall_s", {}).get(stage, {}))
    results.update({k: previous[k] for k in ("language_swap", "seen_vs_unseen", "paraphrase", "heldout_fit",
                                             "act_full_frames", "scaling", "seen_configs", "hosts")
                    if k in previous})


def study_parser() -> argparse.ArgumentParser:
    """The study's command line (also what ``round2.py`` checks its arms' commands against)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=REPO / "outputs/metaworld_mt10", help="datasets, runs, evaluations")
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results/mt10", help="tables and plots")
    parser.add_argument("--tasks", nargs="+", default=["mt10"], help="task names, or mt3 / mt10")
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES),
                        help="the policies to train and evaluate (finished runs of the others are still reported)")
    parser.add_argument("--config", type=Path, default=REPO / "configs/metaworld_mt10.json", help="RT-1's config")
    parser.add_argument("--episodes", type=int, default=20, help="demonstrations per task")
    parser.add_argument("--task-episodes", nargs="*", metavar="TASK=N", help="per-task exceptions to --episodes")
    parser.add_argument("--extend-recording", type=Path,
                        help="start the recording from a copy of this finished one (same tasks, size, crop) and "
                             "record only the demonstrations it lacks")
    parser.add_argument("--record-max-steps", type=int, default=250,
                        help="expert episodes not solved within this many steps are skipped (and counted)")
    parser.add_argument("--size", type=int, default=96, help="stored frame size (= RT-1 image_size)")
    parser.add_argument("--render", choices=list(RENDERS), default="lerobot",
                        help="how MuJoCo draws the frames of the recording and of every evaluation: LeRobot's scene, "
                             "without shadows and reflections, or also without anti-aliasing (flat)")
    parser.add_argument("--record-noise", type=float, default=0.0, metavar="STD",
                        help="record with DART noise on the executed position commands (the clean action is stored)")
    parser.add_argument("--record-noise-hold", type=int, default=4, help="steps each noise draw is held")
    parser.add_argument("--crop", nargs=4, type=int, metavar=("TOP", "LEFT", "HEIGHT", "WIDTH"),
                        help="window of the 480x480 frame resized to --size, in recording and evaluation "
                             "(default: the whole frame)")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--save-every", type=int, default=500,
                        help="checkpoint every N training steps, so a stopped run resumes there (0: at the end only)")
    parser.add_argument("--rt1-amp", choices=["config", "on", "off"], default="config",
                        help="RT-1's bf16 autocast: as --config says, or on / off (off is faster on CPUs without "
                             "native bfloat16); a finished run is reused whatever it used, and reported with it")
    parser.add_argument("--rt1-arg", dest="rt1_args", action="append", metavar="--policy.FIELD=VALUE",
                        help="one more lerobot-train argument for RT-1, repeatable (an arm's change to the config: "
                             "--rt1-arg=--policy.n_obs_steps=4 --rt1-arg=--policy.history_stride=2)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--eval-max-steps", type=int, default=250, help="step cap of every evaluation episode")
    parser.add_argument("--eval-first-seed", type=int, default=EVAL_SEED,
                        help="the evaluation episodes' seeds start here; none may be a seed of the task's own "
                             "demonstrations (task i's attempt a uses 1000 * i + a: above 10 tasks, start higher)")
    parser.add_argument("--eval-groups", nargs="+", metavar="GROUP",
                        help="evaluate only the tasks of these difficulty groups (easy, medium, hard, very_hard), "
                             "to split the evaluation stage; the other tasks' finished evaluations are still "
                             "reported (default: every task)")
    parser.add_argument("--eval-jobs", type=int, default=1,
                        help="evaluations (and the checks' closed loops) run at once, each in its own process "
                             "with its share of the cores' threads (the seeds and episodes are the same; on a small "
                             "machine, a few single-threaded evaluations keep the cores busier than one using all)")
    parser.add_argument("--swap", nargs="*",
                        default=["drawer-open-v3:drawer-close-v3", "window-open-v3:window-close-v3"],
                        help="ENV_TASK:OTHER_TASK pairs: RT-1 in ENV_TASK told OTHER_TASK's instruction")
    parser.add_argument("--seen", nargs="*", default=["reach-v3", "push-v3"], help="tasks of the seen/unseen check")
    parser.add_argument("--seen-configs", type=int, default=0, metavar="N",
                        help="checks stage: RT-1 in every task on the configurations of its first N demonstrations "
                             "(their seeds), what a protocol of fixed configurations measures, scored by group as "
                             "the published table (0: not run)")
    parser.add_argument("--paraphrase", nargs="*", default=[], metavar="TASK=TEXT",
                        help="RT-1 in TASK told TEXT, a rewording of its instruction never seen in training, "
                             "against its own instruction (same unseen seeds)")
    parser.add_argument("--heldout-demos", type=int, default=0,
                        help="checks stage: record this many more expert demonstrations of each task (seeds from "
                             f"{HELDOUT_SEED}) and measure RT-1's token cross-entropy on them at every --fit-every "
                             "steps' checkpoint (0: skip)")
    parser.add_argument("--heldout-frames", type=int, default=48, help="frames per task of that measurement")
    parser.add_argument("--fit-every", type=int, default=5000, help="training steps between the checkpoints measured")
    parser.add_argument("--act-check", default="button-press-topdown-v3",
                        help="task where ACT is also evaluated on full 480x480 frames (empty: skip)")
    parser.add_argument("--scaling-task", default="reach-v3")
    parser.add_argument("--scaling-demos", nargs="*", type=int, default=[10, 25, 50, 100])
    parser.add_argument("--scaling-steps", type=int, default=2000)
    parser.add_argument("--scaling-eval-episodes", type=int, default=30,
                        help="episodes per scaling point (seeds from 10000 on, as every evaluation): points a few "
                             "episodes apart need more than the study's 10 to be told apart")
    parser.add_argument("--until", choices=["record", "train", "eval", "checks", "scaling"], default="scaling",
                        help="stop after this stage")
    parser.add_argument("--scaling-only", action="store_true",
                        help="run only the data-scaling stage (it records its own demonstrations) and add it to "
                             "the study's existing --results/results.json")
    return parser


def main() -> None:
    args = study_parser().parse_args()

    from lerobot.envs.metaworld import TASK_DESCRIPTIONS
    from record_metaworld_demos import episode_counts, record

    tasks = [t for name in args.tasks for t in TASK_SETS.get(name, [name])]
    unknown = sorted(set(tasks) - set(TASK_DESCRIPTIONS))
    if unknown:
        raise SystemExit(f"{ERROR}unknown MetaWorld task(s) {unknown}; known: {sorted(TASK_DESCRIPTIONS)}, "
                         f"or a set: {list(TASK_SETS)}")
    if args.act_check and args.act_check not in tasks:
        raise SystemExit(f"{ERROR}--act-check {args.act_check} is not one of the tasks {tasks}")
    evaluated = tasks_to_evaluate(tasks, args.eval_groups)
    if args.eval_jobs < 1:
        raise SystemExit(f"{ERROR}--eval-jobs {args.eval_jobs}: expected at least 1 evaluation at a time")
    paraphrases = [tuple(item.split("=", 1)) for item in args.paraphrase]
    for item, pair in zip(args.paraphrase, paraphrases, strict=True):
        if len(pair) != 2 or pair[0] not in tasks or not pair[1].strip() or pair[1] == TASK_DESCRIPTIONS[pair[0]]:
            raise SystemExit(f"{ERROR}--paraphrase {item!r}: expected TASK=TEXT with TASK one of the tasks and TEXT "
                             "another wording than its own instruction")
    if args.scaling_only:
        previous = args.results / "results.json"
        if not previous.exists():
            raise SystemExit(f"{ERROR}--scaling-only adds to {previous}, which does not exist: run the study first "
                             "or point --results at its results")
        args.out.mkdir(parents=True, exist_ok=True)
        scaling(args, json.loads(previous.read_text()))
        return
    try:
        counts = episode_counts(tasks, args.episodes, args.task_episodes)
    except ValueError as error:
        raise SystemExit(f"{ERROR}--task-episodes: {error}") from None
    args.out.mkdir(parents=True, exist_ok=True)
    dataset = args.out / "dataset"
    if not (dataset / "recording_summary.json").exists():
        if dataset.exists():  # a recording that stopped: `record` continues from its last snapshot, if any
            shutil.rmtree(dataset)
        note_host(args.out, "record")
        record(dataset, tasks, counts, args.size, max_steps=args.record_max_steps, seed=0, crop=args.crop,
               extend=args.extend_recording, **render_flags(args.render),
               action_noise=args.record_noise, noise_hold=args.record_noise_hold)
    recording = json.loads((dataset / "recording_summary.json").read_text())
    held = {t: v["episodes"] for t, v in recording["tasks"].items()}
    noise = recording.get("action_noise", {}).get("std", 0.0)
    if (list(held.items()), recording["size"], recording.get("crop"), recorded_render(recording), noise) != (
            list(counts.items()), args.size, args.crop, args.render, args.record_noise):
        raise SystemExit(f"{ERROR}{dataset} holds {held} demonstrations at {recording['size']} px, crop "
                         f"{recording.get('crop')}, render {recorded_render(recording)}, action noise {noise}, not "
                         f"{counts} at {args.size} px, crop {args.crop}, render {args.render}, action noise "
                         f"{args.record_noise}: choose another --out")
    check_unseen(recording, range(args.eval_first_seed, args.eval_first_seed + args.eval_episodes))
    results = {"tasks": tasks, "instructions": {t: TASK_DESCRIPTIONS[t] for t in tasks}, "steps": args.steps,
               "batch_size": args.batch_size, "seed": args.seed, "size": args.size, "crop": args.crop,
               "rt1_args": list(args.rt1_args or []),
               "eval": {"episodes": args.eval_episodes, "max_steps": args.eval_max_steps,
                        "first_seed": args.eval_first_seed, "groups": args.eval_groups},
               "recording": recording, "demonstration_grasps": demonstration_grasps(dataset, recording),
               "policies": {},
               "wall_s": {"record": recording["wall_s"], "train": {}, "eval": {}}}
    keep_reported(results, previous_results(args.results, results))
    add_host(results, args.out, "record")
    write_results(results, args.results)
    if args.until == "record":
        return

    def checkpoint(name: str) -> Path:  # the model of --steps, also where the run was continued since
        return step_checkpoint(args.out / name, args.steps)

    # `--policies` chooses what runs; what other runs finished (same steps) is reported too, never redone
    for name in POLICIES:  # train everything first: an evaluation needs no other policy
        if name in args.policies:
            wall = train(name, dataset, args.out / name, args.steps, args.batch_size, args.seed, args.size,
                         args.config, extra=rt1_amp(args) if name == "rt1" else (), save_every=args.save_every)
        elif trained_steps(args.out / name) == args.steps:
            wall = json.loads((args.out / name / "wall_s.json").read_text())["wall_s"]
        else:
            continue
        results["wall_s"]["train"][name] = round(wall, 1)
        add_host(results, args.out, f"train/{name}")
        reported = results["policies"].get(name, {}).get("eval", {})  # kept until evaluated again below
        curve = [(s, loss) for s, loss in training_losses(args.out / name, min(25, args.steps)) if s <= args.steps]
        results["policies"][name] = {"label": POLICIES[name]["label"], "train_wall_s": round(wall, 1),
                                     "loss_name": POLICIES[name]["loss"], "eval": reported, "loss_curve": curve}
        write_results(results, args.results)
    if args.until == "train":
        return

    (args.results / "eval").mkdir(parents=True, exist_ok=True)
    seeds = "" if args.eval_first_seed == EVAL_SEED else f"_seed{args.eval_first_seed}"
    runs = [(name, setting, overrides, task, args.out / "eval" / f"{name}_{setting}_{args.steps}{seeds}" / task)
            for name in results["policies"] for setting, overrides in POLICIES[name]["settings"].items()
            for task in tasks]
    # --eval-jobs evaluations at once (each a process of its own); reported in this order as they finish
    with ThreadPoolExecutor(max_workers=args.eval_jobs) as pool:
        pending = [pool.submit(evaluate, checkpoint(name), task, run, args.eval_episodes, args.eval_max_steps,
                               args.size, overrides, run=name in args.policies and task in evaluated, crop=args.crop,
                               render=args.render, first_seed=args.eval_first_seed, jobs=args.eval_jobs)
                   for name, setting, overrides, task, run in runs]
        try:
            for (name, setting, _, task, run), future in zip(runs, pending, strict=True):
                result = future.result()
                if result is None:
                    continue
                evals = results["policies"][name]["eval"].setdefault(setting, {})
                evals[task] = result
                results["wall_s"]["eval"][f"{name}/{setting}"] = round(sum(e["wall_s"] for e in evals.values()), 1)
                shutil.copy(run / "eval_info.json", args.results / f"eval/{name}_{setting}_{task}.json")
                first_and_last_frames(run / "videos", args.results / f"frames/{name}_{setting}_{task}.jpg", size=100)
                group_frame_sheets(args.results / "frames", f"{name}_{setting}", difficulty_groups(tasks), evals)
                write_results(results, args.results)
        finally:  # a failed evaluation ends the stage: the ones not started yet never start
            for future in pending:
                future.cancel()
    if args.until == "eval" or evaluated != set(tasks):  # (the checks follow the whole evaluation)
        return

    rt1_here = "rt1" in args.policies or trained_steps(args.out / "rt1") == args.steps
    if "rt1" in results["policies"] and rt1_here:  # (else the checks stay as reported earlier)
        run_rt1 = "rt1" in args.policies
        results["language_swap"], results["seen_vs_unseen"], results["paraphrase"] = [], [], []
        unseen = list(range(args.eval_first_seed, args.eval_first_seed + args.eval_episodes))
        # each check is two closed loops: (results section, its fields, {name: (env task, instruction, seeds, file)})
        pairs = []  # the paraphrases first: the one check no earlier run of a study may have reported
        for task, text in paraphrases:
            pairs.append(("paraphrase", {"task": task},
                          {side: (task, instruction, unseen, f"{task}_{kind}.json") for side, kind, instruction in
                           (("own", "own_words", TASK_DESCRIPTIONS[task]), ("paraphrase", "paraphrase", text))}))
        for pair in args.swap:
            env_task, wrong_task = pair.split(":")
            pairs.append(("language_swap", {"env_task": env_task, "wrong_task": wrong_task},
                          {side: (env_task, TASK_DESCRIPTIONS[t], unseen, f"{env_task}_told_{t}.json")
                           for side, t in (("right", env_task), ("wrong", wrong_task))}))
        for task in args.seen:
            seen_seeds = recording["tasks"][task]["seeds"][: args.eval_episodes]
            pairs.append(("seen_vs_unseen", {"task": task},
                          {kind: (task, TASK_DESCRIPTIONS[task], seeds, f"{task}_{kind}.json")
                           for kind, seeds in (("seen", seen_seeds), ("unseen", unseen))}))
        checks = args.out / f"checks_{args.steps}"
        if args.seen_configs:  # one "pair" of a side per task: its demonstrations' own first configurations
            for task in tasks:
                pairs.append(("seen_configs", {}, {task: (task, TASK_DESCRIPTIONS[task],
                                                          recording["tasks"][task]["seeds"][: args.seen_configs],
                                                          f"{task}_seen{args.seen_configs}.json")}))
        loops = closed_loops([
            {"checkpoint": checkpoint("rt1"), "task": task, "instruction": instruction, "seeds": seeds,
             "max_steps": args.eval_max_steps, "size": args.size, "out": checks / name, "run": run_rt1,
             "crop": args.crop, "render": args.render}
            for _, _, sides in pairs for task, instruction, seeds, name in sides.values()], args.eval_jobs)
        seen_configs = {}
        for section, fields, sides in pairs:
            done = [next(loops) for _ in sides]
            if section == "seen_configs":
                if done[0]:
                    seen_configs.update(dict(zip(sides, done, strict=True)))
                    results["seen_configs"] = {"episodes": args.seen_configs, "evals": seen_configs,
                                               **group_success(seen_configs, difficulty_groups(tasks))}
                    write_results(results, args.results)
            elif all(done):
                results[section].append({**fields, **dict(zip(sides, done, strict=True))})
                write_results(results, args.results)
        if args.heldout_demos and run_rt1:
            results["heldout_fit"] = fit_on_heldout(args, tasks, recording)
            write_results(results, args.results)
    act_here = "act" in args.policies or trained_steps(args.out / "act") == args.steps
    if "act" in results["policies"] and act_here and args.act_check:
        # the three-task round's ACT hovered beside the button: plain lerobot-eval fed it MetaWorld's 480x480
        # frames after training on 96x96 ones (LeRobot's ACT does not resize). The same model both ways:
        run = args.out / "eval" / f"act_chunk_{args.steps}_480px" / args.act_check
        full = evaluate(checkpoint("act"), args.act_check, run, args.eval_episodes, args.eval_max_steps, None, [],
                        run="act" in args.policies)
        if full:
            results["act_full_frames"] = {"task": args.act_check, "setting": "chunk", **full}
            write_results(results, args.results)
    if args.until == "checks" or not args.scaling_demos:
        return
    scaling(args, results)


def scaling(args: argparse.Namespace, results: dict) -> None:
    """RT-1 on one task alone, from the first N of one recording's demonstrations, at fixed steps."""
    from record_metaworld_demos import record

    task = args.scaling_task
    scaling_data = args.out / f"scaling_{task}"
    run_rt1 = "rt1" in args.policies
    if not (scaling_data / "recording_summary.json").exists():
        if not run_rt1:
            return
        if scaling_data.exists():
            shutil.rmtree(scaling_data)
        record(scaling_data, [task], max(args.scaling_demos), args.size, max_steps=args.record_max_steps, seed=0,
               crop=args.crop, **render_flags(args.render))
    recording = json.loads((scaling_data / "recording_summary.json").read_text())
    if (recording["size"], recording.get("crop")) != (args.size, args.crop):
        raise SystemExit(f"{ERROR}{scaling_data} holds {recording['size']} px demonstrations, crop "
                         f"{recording.get('crop')}, not {args.size} px, crop {args.crop}: choose another --out")
    # points reported earlier stay reported (with their own episode count) until re-evaluated here; a
    # curve of other frames (size, crop) or steps is replaced, never mixed with this one
    before = results.get("scaling") or {}
    earlier = before.get("recording", {})
    same = ((before.get("task"), before.get("steps"), earlier.get("size"), earlier.get("crop"))
            == (task, args.scaling_steps, args.size, args.crop))
    results["scaling"] = {"task": task, "steps": args.scaling_steps,
                          "runs": {n: r for n, r in before.get("runs", {}).items()
                                   if same and int(n) in args.scaling_demos},
                          "recording": recording}
    for n in sorted(args.scaling_demos):
        out = args.out / f"scaling_{task}_runs" / f"demos_{n}"
        if not run_rt1 and trained_steps(out) != args.scaling_steps:
            continue
        episodes = "[" + ",".join(map(str, range(n))) + "]"
        wall = train("rt1", scaling_data, out, args.scaling_steps, args.batch_size, args.seed, args.size, args.config,
                     extra=(f"--dataset.episodes={episodes}", *rt1_amp(args)), save_every=args.save_every)
        run = args.out / f"scaling_{task}_runs" / f"eval_demos_{n}"
        result = evaluate(step_checkpoint(out, args.scaling_steps), task, run, args.scaling_eval_episodes,
                          args.eval_max_steps, args.size, [], run=run_rt1, crop=args.crop, render=args.render)
        if result:
            results["scaling"]["runs"][str(n)] = {**result, "demos": n, "train_wall_s": round(wall, 1),
                                                  "use_amp": trained_use_amp(step_checkpoint(out, args.scaling_steps))}
            write_results(results, args.results)


if __name__ == "__main__":
    main()
