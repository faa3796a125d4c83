"""How much sooner the evaluation stage ends with `--eval-jobs 2`: the same two task evaluations run one at
a time with every thread, one at a time with the threads of one of two jobs (`--eval-jobs 2`'s share: one
on a 2-core machine), and two at once with that share each; prints JSON.

    MUJOCO_GL=egl python studies/metaworld/time_eval_jobs.py --checkpoint CKPT --tasks reach-v3 pick-place-v3

Each way runs `metaworld_eval.py` (LeRobot's evaluation loop) on the same seeds, so each runs the same
episodes (`same_episodes` checks it from their rewards); time it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

STUDY = Path(__file__).resolve().parent
sys.path.insert(0, str(STUDY.parents[1] / "examples"))

from lerobot_outputs import cli  # noqa: E402
from metaworld_multitask import EXAMPLES, RENDERS, job_threads  # noqa: E402


def evaluation(checkpoint: Path, task: str, out: Path, episodes: int, max_steps: int, size: int, render: str,
               first_seed: int, env: dict | None) -> list[float]:
    """One task's evaluation (as the study's, one env at a time); its episodes' summed rewards."""
    cli("python", str(EXAMPLES / "metaworld_eval.py"), f"--observation-size={size}", *RENDERS[render],
        f"--max-episode-steps={max_steps}", f"--policy.path={checkpoint}", "--policy.device=cpu",
        "--env.type=metaworld", f"--env.task={task}", f"--eval.n_episodes={episodes}", "--eval.batch_size=1",
        f"--seed={first_seed}", f"--output_dir={out}", log=out.parent / f"{out.name}.log", env=env)
    info = json.loads((out / "eval_info.json").read_text())
    return [round(r, 6) for t in info["per_task"] for r in t["metrics"]["sum_rewards"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="a trained policy's pretrained_model folder")
    parser.add_argument("--tasks", nargs=2, default=["reach-v3", "pick-place-v3"], help="the two evaluations")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--size", type=int, default=96, help="the policy's frame size")
    parser.add_argument("--render", choices=list(RENDERS), default="flat")
    parser.add_argument("--first-seed", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=Path("outputs/time_eval_jobs"))
    args = parser.parse_args()
    if not (args.checkpoint / "config.json").exists():
        raise SystemExit(f"{Path(__file__).name}: error: {args.checkpoint} holds no config.json: expected a "
                         "trained policy's pretrained_model folder")
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)

    def run(way: str, task_index: int, env: dict | None) -> list[float]:
        task = args.tasks[task_index]
        return evaluation(args.checkpoint, task, args.out / f"{way}_{task_index}_{task}", args.episodes,
                          args.max_steps, args.size, args.render, args.first_seed, env)

    walls, rewards, share = {}, {}, job_threads(2)
    for way, jobs, env in (("one_at_a_time", 1, None), ("one_at_a_time_with_a_share", 1, share),
                           ("two_at_once", 2, share)):
        start = time.time()
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            rewards[way] = list(pool.map(lambda i, way=way, env=env: run(way, i, env), range(2)))
        walls[way] = round(time.time() - start, 1)
    print(json.dumps({"tasks": args.tasks, "episodes": args.episodes, "max_steps": args.max_steps,
                      "cores": len(os.sched_getaffinity(0)), "share_threads": int(share["OMP_NUM_THREADS"]),
                      "wall_s": walls, "same_episodes": len({json.dumps(r) for r in rewards.values()}) == 1,
                      "speedup_two_at_once": round(walls["one_at_a_time"] / walls["two_at_once"], 2)}))


if __name__ == "__main__":
    main()
