"""What each MetaWorld render costs a frame on this CPU: LeRobot's default (shadows, reflections, 4x
multisampling), shadows only (no reflections, no multisampling: the MT50 round-2 arm), no shadows, and flat;
prints JSON (median ms a frame per render and task, and each render's median relative to flat, measured in
the same run).

    MUJOCO_GL=egl python studies/metaworld/time_renders.py --tasks reach-v3 pick-place-v3 assembly-v3

Each render steps one env of each task with random actions and times only its frames (``render()`` after
each step); the renders alternate frame by frame, so a slower stretch of the machine hits them alike.
Time it on an otherwise idle machine, one heavy job at a time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
sys.path.insert(0, str(EXAMPLES))

from metaworld_multitask import RENDERS, render_flags  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["reach-v3", "pick-place-v3", "assembly-v3"])
    parser.add_argument("--frames", type=int, default=60, help="timed frames per render and task")
    parser.add_argument("--renders", nargs="+", default=list(RENDERS), choices=list(RENDERS))
    args = parser.parse_args()

    import numpy as np
    from lerobot.envs.metaworld import MetaworldEnv
    from record_metaworld_demos import set_render

    rng = np.random.default_rng(0)
    result = {"cpu": os.uname().machine, "cores": len(os.sched_getaffinity(0)), "frames": args.frames,
              "ms_per_frame": {}, "relative_to_flat": {}}
    for task in args.tasks:
        envs = {}
        for render in args.renders:
            env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
            flags = render_flags(render)
            if not all(flags.values()):
                set_render(env, **flags)
            env.reset(seed=0)
            env.render()  # the renderer is made; untimed
            envs[render] = env
        times = {render: [] for render in args.renders}
        for _ in range(args.frames):
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            for render, env in envs.items():
                env.step(action)
                start = time.perf_counter()
                env._env.render()
                times[render].append(time.perf_counter() - start)
        for env in envs.values():
            env.close()
        result["ms_per_frame"][task] = {r: round(1000 * statistics.median(t), 2) for r, t in times.items()}
    if "flat" in args.renders:
        for render in args.renders:
            ratios = [result["ms_per_frame"][t][render] / result["ms_per_frame"][t]["flat"] for t in args.tasks]
            result["relative_to_flat"][render] = round(statistics.median(ratios), 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
