"""What each MetaWorld render costs a frame on this CPU: LeRobot's default (shadows, reflections, 4x
multisampling), no shadows, flat, and shadows only (no reflections, no multisampling, the MT50 round-2 arm's
shadow map), and shadows only at other shadow-map sizes; prints JSON (median ms a frame per render and task,
and each render's median relative to flat, measured in the same run).

    MUJOCO_GL=egl python studies/metaworld/time_renders.py --tasks reach-v3 pick-place-v3 assembly-v3

Each render is timed in a process of its own: several MuJoCo renderers in one process disturb one another's
frames and times. A process steps one env with random actions and times only its frames (``render()``
after each step). The renders take turns in ``--rounds`` rounds, each in another order, so a slower
stretch of the machine hits them alike. Time it on an otherwise idle machine, one heavy job at a time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
sys.path.insert(0, str(EXAMPLES))

from metaworld_multitask import RENDERS, render_flags  # noqa: E402


def variants(renders: list[str], shadow_sizes: list[int]) -> dict[str, dict]:
    """{name: ``set_render`` settings}: each of ``renders``, then shadows only at each of ``shadow_sizes``."""
    out = {render: render_flags(render) for render in renders}
    for size in shadow_sizes:
        out[f"shadows@{size}"] = {**render_flags("shadows"), "shadow_size": size}
    return out


def time_frames(task: str, flags: dict, frames: int) -> list[float]:
    """Seconds each of ``frames`` renders of ``task``'s env takes under ``flags``, in this process."""
    import numpy as np
    from lerobot.envs.metaworld import MetaworldEnv
    from record_metaworld_demos import is_lerobot_render, set_render

    env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    if not is_lerobot_render(**flags):
        set_render(env, **flags)
    env.reset(seed=0)
    env.render()  # the renderer is made; untimed
    rng, times = np.random.default_rng(0), []
    for _ in range(frames):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        start = time.perf_counter()
        env._env.render()
        times.append(time.perf_counter() - start)
    env.close()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["reach-v3", "pick-place-v3", "assembly-v3"])
    parser.add_argument("--frames", type=int, default=40, help="timed frames per render, task and round")
    parser.add_argument("--rounds", type=int, default=3, help="turns each render takes, in rotating order")
    parser.add_argument("--renders", nargs="+", default=list(RENDERS), choices=list(RENDERS))
    parser.add_argument("--shadow-sizes", nargs="*", type=int, default=[4096, 2048],
                        help="also time shadows only with these shadow maps (MetaWorld's own is 4096)")
    parser.add_argument("--one", nargs=2, metavar=("TASK", "FLAGS_JSON"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:  # a child: one render of one task, its frame times as JSON
        print(json.dumps(time_frames(args.one[0], json.loads(args.one[1]), args.frames)))
        return

    renders = variants(args.renders, args.shadow_sizes)
    result = {"cpu": os.uname().machine, "cores": len(os.sched_getaffinity(0)), "frames": args.frames,
              "rounds": args.rounds, "settings": renders, "ms_per_frame": {}, "relative_to_flat": {}}
    names = list(renders)
    for task in args.tasks:
        times = {name: [] for name in names}
        for round_ in range(args.rounds):
            for name in names[round_ % len(names):] + names[:round_ % len(names)]:
                child = subprocess.run([sys.executable, __file__, "--one", task, json.dumps(renders[name]),
                                        f"--frames={args.frames}"], capture_output=True, text=True, check=True)
                times[name] += json.loads(child.stdout.splitlines()[-1])
        result["ms_per_frame"][task] = {n: round(1000 * statistics.median(t), 2) for n, t in times.items()}
    if "flat" in renders:
        for name in names:
            ratios = [result["ms_per_frame"][t][name] / result["ms_per_frame"][t]["flat"] for t in args.tasks]
            result["relative_to_flat"][name] = round(statistics.median(ratios), 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
