"""Which window of LeRobot's 480x480 MetaWorld frame holds every task's workspace? For the crop arm of MT50
round 2: a crop puts more of the 96 px on the workspace, but only if no task's objects, goal or hand path
leave it.

    MUJOCO_GL=egl python studies/metaworld/workspace_crop.py --tasks mt50 --seeds 3   # JSON on stdout

For each task and seed this drives the scripted expert (state only) and projects, through the env's camera,
the hand at every step, the objects at the start and the end, and the goal, into the frame as the policy
sees it (``pixel``: LeRobot flips the rendered frame on both axes). It prints each task's bounding box (top,
left, bottom, right, in pixels), the box of them all, and the square crop (``--crop TOP LEFT SIZE SIZE``)
that holds it with ``--margin`` pixels to spare, moved inside the frame. Points are centres: an object's
body reaches a few pixels beyond, which the margin is for.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[2] / "examples"))
from metaworld_goal_view import camera, project  # noqa: E402

FRAME = 480  # LeRobot's MetaworldEnv frame


def pixel(point: np.ndarray, pose: tuple) -> tuple[float, float]:
    """(row, column) of a world point in the frame LeRobot's MetaworldEnv returns (flipped on both axes)."""
    column, row = project(np.asarray(point), pose, FRAME)
    return FRAME - 1 - row, FRAME - 1 - column


def task_points(task: str, seeds: list[int], max_steps: int) -> np.ndarray:
    """(N, 2) pixels (row, column): the hand's path under the expert, the objects at start and end, the goal."""
    from lerobot.envs.metaworld import MetaworldEnv
    from record_metaworld_demos import set_render

    env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    set_render(env, shadows=False, reflections=False, multisampling=False)  # the geometry, at the cheapest frames
    points = []
    for seed in seeds:
        env.reset(seed=seed)
        mw = env._env.unwrapped
        pose = camera(mw, env.camera_name)
        world = [mw._target_pos.copy(), *np.reshape(mw._get_pos_objects(), (-1, 3))]
        for _ in range(max_steps):
            raw = env._env._get_obs()
            _, _, terminated, truncated, info = env.step(np.clip(env.expert_policy.get_action(raw), -1, 1))
            world.append(mw.tcp_center.copy())
            if info.get("is_success") or terminated or truncated:
                break
        world += list(np.reshape(mw._get_pos_objects(), (-1, 3)))
        points += [pixel(point, pose) for point in world]
    env.close()
    return np.array(points)


def square_crop(box: tuple[float, float, float, float], margin: int) -> list[int]:
    """[top, left, size, size] of the smallest square holding ``box`` (top, left, bottom, right) plus
    ``margin``, moved inside the frame."""
    top, left, bottom, right = box
    size = min(FRAME, int(np.ceil(max(bottom - top, right - left) + 2 * margin)))
    top = int(np.clip(round((top + bottom) / 2 - size / 2), 0, FRAME - size))
    left = int(np.clip(round((left + right) / 2 - size / 2), 0, FRAME - size))
    return [top, left, size, size]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["mt50"], help="task names, or mt50")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 100000.. of each task (the evaluation's)")
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--margin", type=int, default=24, help="pixels to spare around the box")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")  # the experts' "Constant(s) may be too high"
    from metaworld_multitask import TASK_SETS

    tasks = [t for name in args.tasks for t in TASK_SETS.get(name, [name])]
    seeds = list(range(100_000, 100_000 + args.seeds))
    boxes = {}
    for task in tasks:
        points = task_points(task, seeds, args.max_steps)
        boxes[task] = [round(float(v), 1) for v in (*points.min(axis=0), *points.max(axis=0))]
    every = np.array(list(boxes.values()))
    union = (every[:, 0].min(), every[:, 1].min(), every[:, 2].max(), every[:, 3].max())
    crop = square_crop(union, args.margin)
    top, left, size = crop[:3]
    outside = [t for t, (t0, l0, b0, r0) in boxes.items()
               if not (top <= t0 and left <= l0 and b0 <= top + size and r0 <= left + size)]
    print(json.dumps({"frame": FRAME, "seeds": seeds, "margin": args.margin, "boxes": boxes,
                      "union": [round(float(v), 1) for v in union], "crop": crop,
                      "pixels_gained": round(FRAME / crop[2], 2), "outside": outside}))


if __name__ == "__main__":
    main()
