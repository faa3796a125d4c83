"""Does RT-1 learn? One language-conditioned RT-1 on three MetaWorld tasks, against LeRobot's ACT.

    MUJOCO_GL=egl python examples/metaworld_multitask.py --out outputs/metaworld --results results/metaworld

Stages (each skipped when its output already exists, so a stopped run can be continued):
1. record scripted-expert demonstrations of every task (`record_metaworld_demos.py`);
2. train RT-1 (`configs/metaworld_cpu.json`) on all tasks together with `lerobot-train`;
3. train LeRobot's ACT on the same data, same steps and batch size;
4. evaluate both per task with `lerobot-eval` (success over `--eval-episodes` episodes);
5. language check: RT-1 in one task's env, given another task's instruction, against the right one;
6. write `results.json`, `results.md` and `results.png` (success per task; training loss curves).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from study_helpers import cli, first_and_last_frames, losses

REPO = Path(__file__).resolve().parents[1]
TASKS = ["reach-v3", "button-press-topdown-v3", "drawer-close-v3"]


def trained_steps(out: Path) -> int:
    """Steps of the newest checkpoint under ``out`` (0 when there is none)."""
    state = out / "checkpoints/last/training_state/training_step.json"
    return json.loads(state.read_text())["step"] if state.exists() else 0


def train(policy: str, dataset: Path, out: Path, steps: int, batch_size: int, seed: int, size: int) -> float:
    """Train ``policy`` for ``steps``; returns the training wall time in seconds (all legs together).

    A finished run is reused; a run with fewer steps is continued with ``lerobot-train --resume=true``
    (weights, optimizer, RNG and data order restored; only dropout-type masks differ from one longer run),
    its log appended.
    """
    done = trained_steps(out)
    if done >= steps:
        return json.loads((out / "wall_s.json").read_text())["wall_s"]
    if done:
        log = out.parent / f"{out.name}_train.log"
        previous = json.loads((out / "wall_s.json").read_text())["wall_s"]
        config = out / "checkpoints/last/pretrained_model/train_config.json"
        leg = out.parent / f"{out.name}_train_resume_{done}.log"
        wall = previous + cli("lerobot-train", f"--config_path={config}", "--resume=true", f"--steps={steps}",
                              f"--save_freq={steps}", log=leg)
        with open(log, "a") as f:
            f.write(leg.read_text())
        (out / "wall_s.json").write_text(json.dumps({"wall_s": wall, "legs": [previous, wall - previous]}))
        return wall
    common = [f"--dataset.root={dataset}", f"--steps={steps}", f"--batch_size={batch_size}", f"--save_freq={steps}",
              f"--output_dir={out}", f"--seed={seed}", f"--log_freq={min(25, steps)}"]
    if policy == "rt1":
        args = [f"--config_path={REPO / 'configs/metaworld_cpu.json'}", f"--policy.image_size=[{size},{size}]", *common]
    else:  # LeRobot's ACT, sized for a CPU as RT-1 is: ResNet-18 as usual, transformer width 256 / feed-forward
        # 1024 instead of 512 / 3200 (~2.5x faster steps); chunks of 20 for 50-80-step episodes; no ImageNet
        # download (as RT-1); lr for a short schedule (10x its 1e-5 default, which is meant for ~100k steps)
        args = ["--policy.type=act", f"--dataset.repo_id=local/{dataset.name}", "--dataset.video_backend=pyav",
                "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
                "--policy.chunk_size=20", "--policy.n_action_steps=20", "--policy.dim_model=256",
                "--policy.dim_feedforward=1024", "--policy.optimizer_lr=1e-4", "--policy.optimizer_lr_backbone=1e-4",
                "--num_workers=1", *common]
    out.parent.mkdir(parents=True, exist_ok=True)
    wall = cli("lerobot-train", *args, log=out.parent / f"{out.name}_train.log")
    (out / "wall_s.json").write_text(json.dumps({"wall_s": wall}))
    return wall


def evaluate(checkpoint: Path, task: str, out: Path, episodes: int, length: int, seed: int) -> dict:
    """``lerobot-eval`` success rate of ``checkpoint`` in ``task``, one episode after another (seed, seed + 1, ...).

    One env at a time (``--eval.batch_size=1``): a vectorised batch steps (and renders) every env until the
    slowest episode ends, so one failure costs 500 steps x batch size; one at a time, each episode stops
    when it is solved. The episodes, seeds and success rate are the same either way.

    Videos of the episodes land in ``out/videos``. (LeRobot 0.6.1's ``--eval.recording=true``, which would
    skip the second render per step that the videos cost, drops MetaWorld's ``pixels/top`` camera.)
    """
    info_file = out / "eval_info.json"
    if not info_file.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        wall = cli("lerobot-eval", f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=metaworld",
                   f"--env.task={task}", f"--env.episode_length={length}", f"--eval.n_episodes={episodes}",
                   "--eval.batch_size=1", f"--seed={seed}",
                   f"--output_dir={out}", log=out.parent / f"{out.name}.log")
        (out / "wall_s.json").write_text(json.dumps({"wall_s": wall}))
    overall = json.loads(info_file.read_text())["overall"]
    result = {"success": overall["pc_success"] / 100, "episodes": overall["n_episodes"], "seed": seed}
    if (out / "wall_s.json").exists():
        result["wall_s"] = round(json.loads((out / "wall_s.json").read_text())["wall_s"], 1)
    return result


def closed_loop(checkpoint: Path, task: str, instruction: str, seeds: list[int], length: int, out: Path) -> dict:
    """RT-1 in ``task``'s env told ``instruction``, one episode per seed, at most ``length`` steps each.

    LeRobot's own env, processors and policy, one env at a time; kept in ``out`` (JSON) and reused by a
    re-run with the same instruction, seeds and step cap. Returns the success rate and the steps each
    solved episode took.
    """
    if out.exists():
        kept = json.loads(out.read_text())
        if (kept["instruction"], kept["seeds"], kept["max_steps"]) == (instruction, seeds, length):
            return kept
    import numpy as np
    import torch
    from lerobot.envs.metaworld import MetaworldEnv
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_rt1 import RT1Policy

    policy = RT1Policy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    solved_in = []
    start = time.time()
    for seed in seeds:
        observation, _ = env.reset(seed=seed)
        policy.reset()
        for step in range(1, length + 1):
            batch = preprocess_observation({k: np.asarray(v)[None] for k, v in observation.items()})
            batch["task"] = [instruction]
            with torch.inference_mode():
                action = post(policy.select_action(pre(batch)))[0].numpy()
            observation, _, terminated, truncated, info = env.step(action)
            if info.get("is_success"):
                solved_in.append(step)
                break
            if terminated or truncated:
                break
    env.close()
    result = {"task": task, "instruction": instruction, "seeds": seeds, "max_steps": length,
              "success": len(solved_in) / len(seeds), "solved_in_steps": solved_in,
              "wall_s": round(time.time() - start, 1)}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return result


def write_results(results: dict, out: Path, results_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    tasks = results["tasks"]
    policies = [(n, label) for n, label in (("rt1", "RT-1"), ("act", "ACT")) if n in results]  # ACT may be skipped
    lines = ["| task | instruction | " + " | ".join(f"{label} success" for _, label in policies) + " |",
             "|---|---|" + "---|" * len(policies)]
    for task in tasks:
        cells = [f"{results[n]['eval'][task]['success']:.0%} ({results[n]['eval'][task]['episodes']} ep)"
                 for n, _ in policies]
        lines.append(f"| {task} | {results['instructions'][task]} | " + " | ".join(cells) + " |")
    swap, seen = results["language_swap"], results["seen_vs_unseen"]
    lines += ["", f"Language check, RT-1 in `{swap['env_task']}` (at most {swap['right']['max_steps']} steps, "
              f"{len(swap['right']['seeds'])} unseen seeds): its own instruction {swap['right']['success']:.0%}, "
              f"the instruction of `{swap['wrong_task']}` {swap['wrong']['success']:.0%}.",
              "", f"Generalisation, RT-1 in `{seen['task']}` (same loop): the demonstrations' own seeds "
              f"{seen['seen']['success']:.0%}, unseen seeds {seen['unseen']['success']:.0%}."]
    walls = ", ".join(f"{label} {results[n]['train_wall_s'] / 60:.1f} min" for n, label in policies)
    lines += ["", f"Training: {results['steps']} steps, batch {results['batch_size']}; wall time {walls}."]
    (results_dir / "results.md").write_text("\n".join(lines) + "\n")

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    x = range(len(tasks))
    width = 0.8 / len(policies)
    for k, (name, label) in enumerate(policies):
        shift = (k - (len(policies) - 1) / 2) * width
        evals = [results[name]["eval"][t] for t in tasks]
        bars = ax1.bar([i + shift for i in x], [e["success"] for e in evals], width, label=label)
        ax1.bar_label(bars, [f"{round(e['success'] * e['episodes'])}/{e['episodes']}" if e["episodes"] else "-"
                             for e in evals])
    ax1.set_xticks(list(x), tasks, rotation=10)
    ax1.set_ylim(0, 1.25)
    ax1.set_ylabel("success rate")
    ax1.legend(loc="upper center", ncol=2)
    ax1.set_title("lerobot-eval success per task")
    for name, _ in policies:
        curve = results[name]["loss_curve"]
        if curve:
            label = f"{name.upper()} ({results[name]['loss_name']})"
            ax2.plot([s for s, _ in curve], [v for _, v in curve], label=label)
    ax2.set_xlabel("training step")
    ax2.set_yscale("log")
    ax2.legend()
    ax2.set_title("training loss")
    fig.tight_layout()
    fig.savefig(results_dir / "results.png", dpi=110)
    print((results_dir / "results.md").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=REPO / "outputs/metaworld", help="datasets, runs, eval logs")
    parser.add_argument("--results", type=Path, default=REPO / "results/metaworld", help="tables and plot")
    parser.add_argument("--tasks", nargs="+", default=TASKS)
    parser.add_argument("--episodes", type=int, default=20, help="demonstrations per task")
    parser.add_argument("--size", type=int, default=96, help="stored frame size (= RT-1 image_size)")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--eval-length", type=int, default=150,
                        help="step cap of the closed-loop checks (lerobot-eval's MetaWorld episodes are 500 steps)")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--skip-act", action="store_true")
    args = parser.parse_args()

    sys.path.insert(0, str(Path(__file__).parent))
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS
    from record_metaworld_demos import record

    args.out.mkdir(parents=True, exist_ok=True)
    dataset = args.out / "dataset"
    if not (dataset / "meta/info.json").exists():
        record(dataset, args.tasks, args.episodes, args.size, max_steps=200, seed=0)
    results = {"tasks": args.tasks, "instructions": {t: TASK_DESCRIPTIONS[t] for t in args.tasks},
               "steps": args.steps, "batch_size": args.batch_size, "seed": args.seed,
               "recording": json.loads((dataset / "recording_summary.json").read_text())}
    eval_seed = 10_000  # eval episodes use seeds the demonstrations (0..) never saw
    for name in ("rt1", "act"):
        if name == "act" and args.skip_act:
            continue
        wall = train(name, dataset, args.out / name, args.steps, args.batch_size, args.seed, args.size)
        checkpoint = args.out / name / "checkpoints/last/pretrained_model"
        results[name] = {
            "train_wall_s": round(wall, 1),
            "loss_curve": losses(args.out / f"{name}_train.log", min(25, args.steps)),
            "loss_name": "token cross-entropy" if name == "rt1" else "L1 + KL",
            "eval": {t: evaluate(checkpoint, t, args.out / f"eval_{name}_{args.steps}_{t}", args.eval_episodes,
                                 args.eval_length, eval_seed) for t in args.tasks},
        }
    (args.results / "eval").mkdir(parents=True, exist_ok=True)  # per-episode successes and rewards
    for name in [n for n in ("rt1", "act") if n in results]:
        for t in args.tasks:
            run = args.out / f"eval_{name}_{args.steps}_{t}"
            shutil.copy(run / "eval_info.json", args.results / f"eval/{name}_{args.steps}_{t}.json")
            frames = args.results / f"frames_{name}_{args.steps}_{t}.jpg"
            if not frames.exists() or frames.stat().st_mtime < (run / "eval_info.json").stat().st_mtime:
                first_and_last_frames(run / "videos", frames)  # (re)made when its evaluation is newer
    # RT-1 in one task's env, given its own instruction and then another task's (unseen seeds), and
    # RT-1 on the seeds its demonstrations came from against unseen ones (does it fit, does it generalise?)
    checkpoint = args.out / "rt1/checkpoints/last/pretrained_model"
    run = args.out / f"closed_loop_{args.steps}"
    env_task = args.tasks[1] if len(args.tasks) > 1 else args.tasks[0]
    wrong_task = args.tasks[-1] if len(args.tasks) > 1 else next(t for t in TASK_DESCRIPTIONS if t != env_task)
    unseen = list(range(eval_seed, eval_seed + args.eval_episodes))
    results["language_swap"] = {
        "env_task": env_task, "wrong_task": wrong_task,
        "right": closed_loop(checkpoint, env_task, TASK_DESCRIPTIONS[env_task], unseen, args.eval_length,
                             run / f"{env_task}_right.json"),
        "wrong": closed_loop(checkpoint, env_task, TASK_DESCRIPTIONS[wrong_task], unseen, args.eval_length,
                             run / f"{env_task}_wrong.json"),
    }
    task = args.tasks[0]
    seen = results["recording"]["tasks"][task]["seeds"][: args.eval_episodes]
    results["seen_vs_unseen"] = {
        "task": task,
        "seen": closed_loop(checkpoint, task, TASK_DESCRIPTIONS[task], seen, args.eval_length,
                            run / f"{task}_seen.json"),
        "unseen": closed_loop(checkpoint, task, TASK_DESCRIPTIONS[task], unseen, args.eval_length,
                              run / f"{task}_unseen.json"),
    }
    write_results(results, args.out, args.results)


if __name__ == "__main__":
    main()
