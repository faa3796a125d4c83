"""How much sooner the evaluation stage ends with `--eval-jobs 2`: the same two task evaluations run one at
a time with every thread, one at a time with the threads of one of two jobs (`--eval-jobs 2`'s share: one
on a 2-core machine), and two at once with that share each; prints JSON.

    MUJOCO_GL=egl python studies/metaworld/time_eval_jobs.py --checkpoint CKPT --tasks reach-v3 pick-place-v3

Each way runs `metaworld_eval.py` (LeRobot's evaluation loop) on the same seeds, so each runs the same
episodes (`same_episodes` checks it from their successes and best rewards); time it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from metaworld_multitask import RENDERS, evaluate, job_threads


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

    def run(way: str, task_index: int, jobs: int) -> tuple:  # the study's evaluation; its episodes' outcomes
        task = args.tasks[task_index]
        e = evaluate(args.checkpoint, task, args.out / f"{way}_{task_index}_{task}", args.episodes, args.max_steps,
                     args.size, [], render=args.render, first_seed=args.first_seed, jobs=jobs)
        return e["successes"], e["max_rewards"]

    walls, outcomes = {}, {}
    for way, at_once, jobs in (("one_at_a_time", 1, 1), ("one_at_a_time_with_a_share", 1, 2), ("two_at_once", 2, 2)):
        start = time.time()
        with ThreadPoolExecutor(max_workers=at_once) as pool:
            outcomes[way] = list(pool.map(lambda i, way=way, jobs=jobs: run(way, i, jobs), range(2)))
        walls[way] = round(time.time() - start, 1)
    print(json.dumps({"tasks": args.tasks, "episodes": args.episodes, "max_steps": args.max_steps,
                      "cores": len(os.sched_getaffinity(0)), "share_threads": int(job_threads(2)["OMP_NUM_THREADS"]),
                      "wall_s": walls, "same_episodes": len({json.dumps(o) for o in outcomes.values()}) == 1,
                      "speedup_two_at_once": round(walls["one_at_a_time"] / walls["two_at_once"], 2)}))


if __name__ == "__main__":
    main()
