"""The main job, offline on a 2-core CPU in under 15 minutes: RT-1 learns to press a button in MetaWorld.

1. Record scripted-expert demonstrations of `button-press-topdown-v3` in LeRobot's own `MetaworldEnv`
   (`record_metaworld_demos.py`: its camera, the policy's resize, the env's instruction; rendered without
   MuJoCo's shadows and reflections, ~3x cheaper a frame on a CPU).
2. Train a CPU-sized RT-1 (`configs/quickstart.json`) on them with LeRobot's `lerobot-train`.
3. Evaluate the checkpoint with LeRobot's evaluation loop (`metaworld_eval.py`, rendered the same way) on
   episodes whose seeds no demonstration used.
4. Draw `quickstart.png`: the first and last frame of every evaluation episode, and the loss curve.

    MUJOCO_GL=egl python examples/quickstart.py --output-dir outputs/quickstart [--seed 1000]

Each stage prints its progress and wall time; `summary.json` keeps the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")  # before LeRobot imports datasets (the recorder)

from lerobot_outputs import cli, episode_successes, frame_sheet, losses
from scheduling import quiet_torchcodec_warning

from lerobot_rt1.model_card import write_model_card

REPO = Path(__file__).resolve().parents[1]
EVAL_SEED = 10_000  # demonstrations use seeds 0.. (record_metaworld_demos.py), evaluation 10000..


def draw(sheet, successes: list[bool], curve: list[tuple[int, float]], success_rate: float, out: Path) -> None:
    """One PNG: the eval episodes' first (top) and last (bottom) frames, and the training loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    width = max(8.0, len(successes) * 1.1)
    sheet_height = width * 2 / max(1, len(successes)) + 0.7  # two rows of square frames, and the title
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(width, sheet_height + 3.2),
                                   gridspec_kw={"height_ratios": [sheet_height, 3.2]})
    if sheet is not None:
        ax1.imshow(sheet)
        width = sheet.shape[1] / max(1, len(successes))
        for i, ok in enumerate(successes):
            ax1.text((i + 0.5) * width, -6, "success" if ok else "failed", ha="center", va="bottom",
                     color="green" if ok else "red", fontsize=9)
    ax1.set_axis_off()
    ax1.set_title(f"lerobot-eval: {success_rate:.0%} success over {len(successes)} unseen seeds "
                  "(top: first frame, bottom: last frame)", pad=18)
    ax2.plot([s for s, _ in curve], [v for _, v in curve])
    ax2.set_xlabel("training step")
    ax2.set_ylabel("action-token cross-entropy")
    ax2.set_yscale("log")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main() -> None:
    quiet_torchcodec_warning()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=REPO / "outputs/quickstart")
    parser.add_argument("--task", default="button-press-topdown-v3", help="a MetaWorld v3 task")
    parser.add_argument("--episodes", type=int, default=20, help="demonstrations to record")
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the config's)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--eval-max-steps", type=int, default=None,
                        help="end an unsolved episode after this many steps (default: MetaWorld's 500)")
    parser.add_argument("--seed", type=int, default=1000, help="training seed")
    parser.add_argument("--record-seed", type=int, default=0,
                        help="first seed of the demonstrations (each further try takes the next one)")
    parser.add_argument("--config", type=Path, default=REPO / "configs/quickstart.json")
    parser.add_argument("--dataset", type=Path, help="use this earlier recording instead of recording again")
    args = parser.parse_args()
    from record_metaworld_demos import record  # imports MetaWorld and MuJoCo: after --help

    config = json.loads(args.config.read_text())
    episodes, steps = args.episodes, args.steps or config["steps"]
    size = config["policy"]["image_size"][0]
    out = args.output_dir.resolve()
    if out.exists():
        print(f"Removing the previous quickstart run in {out}")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    walls, start = {}, time.time()

    dataset = out / "dataset"
    if args.dataset is None:
        print(f"[1/4] Recording {episodes} scripted-expert demonstrations of {args.task} ({size}x{size} frames)",
              flush=True)
        t = time.time()
        recording = record(dataset, [args.task], episodes, size, max_steps=200, seed=args.record_seed,
                           verbose=False, shadows=False)
        walls["record_s"] = round(time.time() - t, 1)
        print(f"      {walls['record_s']:.0f} s", flush=True)
        if max(recording["tasks"][args.task]["seeds"]) >= EVAL_SEED:
            parser.exit(2, f"{parser.prog}: error: the demonstrations reached seed {EVAL_SEED}, where evaluation "
                           "starts: give a lower --record-seed\n")
    else:
        dataset = args.dataset.resolve()
        recording = json.loads((dataset / "recording_summary.json").read_text())
        episodes = recording["tasks"][args.task]["episodes"]
        print(f"[1/4] Using the recording in {dataset} ({episodes} demonstrations of {args.task})", flush=True)
        walls["record_s"] = 0.0

    print(f"[2/4] Training RT-1 for {steps} steps with lerobot-train (loss every {config['log_freq']} steps)",
          flush=True)
    walls["train_s"] = round(cli("lerobot-train", f"--config_path={args.config}", f"--dataset.root={dataset}",
                                 f"--steps={steps}", f"--save_freq={steps}", f"--seed={args.seed}",
                                 f"--output_dir={out / 'train'}", log=out / "train.log", echo=True), 1)
    checkpoint = out / "train/checkpoints/last/pretrained_model"
    print(f"      {walls['train_s']:.0f} s", flush=True)

    print(f"[3/4] Evaluating with lerobot-eval: {args.eval_episodes} episodes, seeds {EVAL_SEED}.."
          f"{EVAL_SEED + args.eval_episodes - 1}", flush=True)
    # LeRobot's evaluation loop, through metaworld_eval.py: rendered without shadows and reflections as the
    # demonstrations were, and each video frame reuses the frame rendered for the policy.
    capped = [] if args.eval_max_steps is None else [f"--max-episode-steps={args.eval_max_steps}"]
    walls["eval_s"] = round(cli("python", str(Path(__file__).parent / "metaworld_eval.py"), "--no-shadows", *capped,
                                f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=metaworld",
                                f"--env.task={args.task}", f"--eval.n_episodes={args.eval_episodes}",
                                "--eval.batch_size=1", f"--seed={EVAL_SEED}", f"--output_dir={out / 'eval'}",
                                log=out / "eval.log", echo=True), 1)
    info = json.loads((out / "eval/eval_info.json").read_text())
    success = info["overall"]["pc_success"] / 100
    successes = episode_successes(info)
    write_model_card(checkpoint, out / "eval/eval_info.json", env=f"metaworld {args.task}")
    print(f"      {walls['eval_s']:.0f} s", flush=True)

    print("[4/4] Drawing the evaluation frames and the loss curve", flush=True)
    curve = losses(out / "train.log", config["log_freq"])
    picture = out / "quickstart.png"
    draw(frame_sheet(out / "eval/videos"), successes, curve, success, picture)
    walls["total_s"] = round(time.time() - start, 1)
    summary = {"task": args.task, "instruction": recording["tasks"][args.task]["description"],
               "demonstrations": episodes, "demonstration_seeds": recording["tasks"][args.task]["seeds"],
               "steps": steps, "training_seed": args.seed, "eval_seeds": list(range(EVAL_SEED, EVAL_SEED +
                                                                                       args.eval_episodes)),
               "success": success, "successes": successes, "final_loss": curve[-1][1] if curve else None,
               "wall": walls}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    videos = sorted(str(p) for p in (out / "eval/videos").glob("**/*.mp4"))
    print(
        f"\nRT-1 pressed the button in {sum(successes)} of {len(successes)} new episodes ({success:.0%}); "
        f"{walls['total_s'] / 60:.1f} min in all (record {walls['record_s']:.0f} s, train {walls['train_s']:.0f} s, "
        f"eval {walls['eval_s']:.0f} s).\n"
        f"  picture:    {picture}\n"
        f"  dataset:    {dataset}\n"
        f"  checkpoint: {checkpoint}\n"
        f"  logs:       {out / 'train.log'}, {out / 'eval.log'}\n"
        f"  eval:       {out / 'eval/eval_info.json'}\n"
        f"  videos:     {videos[0] if videos else '-'} ... ({len(videos)} in all)\n"
        f"  summary:    {out / 'summary.json'}"
    )


if __name__ == "__main__":
    main()
