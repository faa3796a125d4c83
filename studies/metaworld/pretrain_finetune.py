"""Does starting from pretrained weights pay? An ML45-style split of MetaWorld, as Google's data cannot be
fetched here: RT-1 pretrained on 45 tasks (the MT50 study's recording without ML45's five test tasks), then
fine-tuned on each held-out task from 10 demonstrations with ``lerobot-train --policy.path``, against the
same model trained from scratch (``--config_path``) on the same 10 demonstrations for the same steps, batch
and seed; each evaluated with LeRobot's loop on 10 seeds no demonstration used.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 python studies/metaworld/pretrain_finetune.py --until pretrain --pretrain-steps 10000

Stages (each cached under ``--out``, resumable; ``--until`` stops after one; results rewritten as runs land):

1. the recording: the MT50 study's (``metaworld_multitask.py --tasks mt50 ... --until record``), read in place;
2. ``pretrain``: one RT-1 (``--config``) on every episode of the 45 training tasks, in legs (raise
   ``--pretrain-steps`` by 10,000 a leg; each resumes the last checkpoint, saved every 500 steps);
3. ``finetune``: per held-out task, the pretrained model and a new one on its first ``--demos``
   demonstrations for ``--finetune-steps`` (``--tasks`` limits a stage to some of them);
4. ``eval``: both per task, ``--eval-episodes`` seeds from ``--eval-first-seed``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from metaworld_multitask import REPO, evaluate, train, trained_steps  # noqa: E402
from paired import paired_episodes, sign_test  # noqa: E402

HELD_OUT = ["bin-picking-v3", "box-close-v3", "hand-insert-v3", "door-lock-v3", "door-unlock-v3"]  # ML45's test tasks
ARMS = {"pretrained": "pretrained on 45 tasks, fine-tuned", "scratch": "from scratch"}


def episodes_by_task(recording: Path) -> dict[str, list[int]]:
    """{task name: its episode indices} of the recording, from its summary (the order the recorder wrote)."""
    summary = json.loads((recording / "recording_summary.json").read_text())
    episodes, start = {}, 0
    for task, info in summary["tasks"].items():
        episodes[task] = list(range(start, start + info["episodes"]))
        start += info["episodes"]
    return episodes


def check_recording(recording: Path, held_out: list[str]) -> dict[str, list[int]]:
    """The recording's episodes per task, checked against the dataset's own episode tasks."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    if not (recording / "recording_summary.json").is_file():
        raise SystemExit(f"{recording} holds no finished recording: run the MT50 study's record stage first")
    episodes = episodes_by_task(recording)
    missing = [t for t in held_out if t not in episodes]
    if missing:
        raise SystemExit(f"held-out tasks {missing} are not in the recording ({len(episodes)} tasks)")
    summary = json.loads((recording / "recording_summary.json").read_text())
    meta = LeRobotDatasetMetadata("local/" + recording.name, root=recording)
    for task, indices in episodes.items():
        for index in (indices[0], indices[-1]):
            tasks = meta.episodes[index]["tasks"]
            if summary["tasks"][task]["description"] not in tasks:
                raise SystemExit(f"episode {index} of the recording is {tasks}, not {task}'s")
    return episodes


def episodes_arg(indices: list[int]) -> str:
    return "--dataset.episodes=[" + ",".join(map(str, indices)) + "]"


def write_results(results: dict, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(results, indent=1))
    lines = ["# Pretrained on 45 MetaWorld tasks vs from scratch, 10 demonstrations of each held-out task", "",
             f"Pretraining: {results['pretrain']['tasks']} tasks, {results['pretrain']['episodes']} episodes, "
             f"{results['pretrain']['steps_done']} of {results['pretrain']['steps']} steps "
             f"({results['pretrain'].get('wall_min', '-')} min). Fine-tuning and scratch: {results['demos']} "
             f"demonstrations, {results['finetune_steps']} steps, batch {results['batch_size']}. Success on "
             f"{results['eval_episodes']} unseen seeds from {results['eval_first_seed']}.", "",
             "| task | " + " | ".join(ARMS.values()) + " |", "|---|" + "---|" * len(ARMS)]
    for task in results["held_out"]:
        cells = []
        for arm in ARMS:
            run = results["runs"].get(task, {}).get(arm, {})
            ev = run.get("eval")
            cells.append(f"{sum(ev['successes'])}/{ev['episodes']}" if ev else
                         ("trained" if run.get("wall_s") else "-"))
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    # the totals and the paired episodes over the tasks where both are evaluated, so that they compare alike
    both = [t for t in results["held_out"] if all(results["runs"].get(t, {}).get(arm, {}).get("eval") for arm in ARMS)]
    if both:
        evals = [{t: results["runs"][t][arm]["eval"] for t in both} for arm in ARMS]
        totals = [f"{sum(sum(e['successes']) for e in ev.values())}/{sum(e['episodes'] for e in ev.values())}"
                  for ev in evals]
        label = "all" if len(both) == len(results["held_out"]) else f"the {len(both)} tasks with both"
        won, lost = paired_episodes(*evals, both)
        lines += [f"| {label} | " + " | ".join(totals) + " |", "",
                  f"Paired episodes (same task, same seed): the fine-tuned model solved {won} that the model from "
                  f"scratch did not, and the reverse {lost}; two-sided sign test p = {sign_test(won, lost):.3f}."]
    lines.append("")
    (folder / "results.md").write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recording", type=Path, default=Path.home() / ".cache/lerobot_rt1/mt50/dataset")
    parser.add_argument("--out", type=Path, default=Path.home() / ".cache/lerobot_rt1/ml45")
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results/ml45")
    parser.add_argument("--config", type=Path, default=REPO / "configs/metaworld_mt50.json")
    parser.add_argument("--held-out", nargs="+", default=HELD_OUT)
    parser.add_argument("--tasks", nargs="*", help="held-out tasks of this finetune / eval stage (default: all)")
    parser.add_argument("--pretrain-steps", type=int, default=10_000)
    parser.add_argument("--finetune-steps", type=int, default=1_500)
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--eval-first-seed", type=int, default=100_000)
    parser.add_argument("--eval-max-steps", type=int, default=500)
    parser.add_argument("--render", default="flat", help="as the recording (metaworld_multitask.RENDERS)")
    parser.add_argument("--until", choices=["pretrain", "finetune", "eval"], default="eval")
    args = parser.parse_args()

    episodes = check_recording(args.recording, args.held_out)
    pretrain_episodes = [i for task, idx in episodes.items() if task not in args.held_out for i in idx]
    results = {"held_out": args.held_out, "demos": args.demos, "finetune_steps": args.finetune_steps,
               "batch_size": args.batch_size, "eval_episodes": args.eval_episodes,
               "eval_first_seed": args.eval_first_seed, "runs": {},
               "pretrain": {"tasks": len(episodes) - len(args.held_out), "episodes": len(pretrain_episodes),
                            "steps": args.pretrain_steps}}
    previous = args.results / "results.json"
    if previous.is_file():
        results["runs"] = json.loads(previous.read_text()).get("runs", {})

    pretrained = args.out / "pretrain"
    wall = train("rt1", args.recording, pretrained, args.pretrain_steps, args.batch_size, args.seed, args.size,
                 args.config, extra=(episodes_arg(pretrain_episodes),), save_every=500)
    results["pretrain"].update(steps_done=trained_steps(pretrained), wall_min=round(wall / 60, 1))
    write_results(results, args.results)
    if args.until == "pretrain":
        return
    start = pretrained / "checkpoints/last/pretrained_model"
    for task in args.tasks or args.held_out:
        demos = episodes[task][: args.demos]
        for arm in ARMS:
            out = args.out / task / arm
            policy = ["--policy.path=" + str(start.resolve())] if arm == "pretrained" else None
            wall = train("rt1", args.recording, out, args.finetune_steps, args.batch_size, args.seed, args.size,
                         args.config, extra=(episodes_arg(demos),), save_every=500, start=policy)
            run = results["runs"].setdefault(task, {}).setdefault(arm, {})
            run.update(wall_s=round(wall, 1), demos=demos, pretrain_step=trained_steps(pretrained))
            write_results(results, args.results)
            if args.until == "eval":
                checkpoint = out / "checkpoints/last/pretrained_model"
                run["eval"] = evaluate(checkpoint, task, args.out / task / f"{arm}_eval", args.eval_episodes,
                                       args.eval_max_steps, args.size, [], render=args.render,
                                       first_seed=args.eval_first_seed)
                write_results(results, args.results)


if __name__ == "__main__":
    main()
