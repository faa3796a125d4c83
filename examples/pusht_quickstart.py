"""The whole pipeline on PushT, offline on a CPU in a few minutes: data -> lerobot-train -> lerobot-eval.

It shows the pipeline, not a solved task (300 CPU steps on a crude scripted expert do not solve
PushT); `quickstart.py` is the one that solves a task.

1. Record scripted PushT demonstrations into a LeRobotDataset (v3).
2. Train a CPU-sized RT-1 (`configs/pusht_quickstart.json`) with LeRobot's own `lerobot-train`.
3. Evaluate the checkpoint in LeRobot's `pusht` gym env with `lerobot-eval` (writes videos).

    python examples/pusht_quickstart.py --output-dir outputs/pusht_quickstart [--episodes 20 --steps 300]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from record_pusht_demos import record
from scheduling import lerobot_command, quiet_torchcodec_warning

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    quiet_torchcodec_warning()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=REPO / "outputs/pusht_quickstart")
    parser.add_argument("--episodes", type=int, default=20, help="scripted demonstrations to record")
    parser.add_argument("--max-steps", type=int, default=100, help="steps per demonstration")
    parser.add_argument("--steps", type=int, default=300, help="training steps")
    parser.add_argument("--eval-episodes", type=int, default=2)
    parser.add_argument("--eval-length", type=int, default=100, help="env steps per eval episode")
    args = parser.parse_args()

    out = args.output_dir.resolve()
    if out.exists():
        print(f"Removing the previous quickstart run in {out}")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    start = time.time()

    print(f"[1/3] Recording {args.episodes} scripted PushT episodes", flush=True)
    record(out / "dataset", args.episodes, args.max_steps, seed=0)

    print(f"[2/3] Training RT-1 for {args.steps} steps with lerobot-train", flush=True)
    lerobot_command(
        "lerobot-train",
        f"--config_path={REPO / 'configs/pusht_quickstart.json'}",
        f"--dataset.root={out / 'dataset'}",
        f"--steps={args.steps}",
        f"--save_freq={args.steps}",
        f"--output_dir={out / 'train'}",
        echo=True,
    )
    checkpoint = out / "train/checkpoints/last/pretrained_model"

    print(f"[3/3] Evaluating in LeRobot's pusht env with lerobot-eval ({args.eval_episodes} episodes)", flush=True)
    lerobot_command(
        "lerobot-eval",
        f"--policy.path={checkpoint}",
        "--policy.device=cpu",
        "--env.type=pusht",
        f"--env.episode_length={args.eval_length}",
        f"--eval.n_episodes={args.eval_episodes}",
        "--eval.batch_size=1",
        f"--output_dir={out / 'eval'}",
        echo=True,
    )
    info = json.loads((out / "eval/eval_info.json").read_text())["overall"]
    print(
        f"\nDone in {time.time() - start:.0f} s.\n"
        f"  dataset:    {out / 'dataset'}\n"
        f"  checkpoint: {checkpoint}\n"
        f"  train logs: {out / 'train'} (loss per step above)\n"
        f"  eval:       {out / 'eval/eval_info.json'}  avg max coverage {info['avg_max_reward']:.3f}, "
        f"success {info['pc_success']:.0f}%\n"
        f"  videos:     {', '.join(info['video_paths'])}"
    )


if __name__ == "__main__":
    main()
