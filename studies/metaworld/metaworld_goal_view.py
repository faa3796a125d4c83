"""How much of a MetaWorld goal can a policy see? The goal sites of reach / pick-place / push, as LeRobot's
`MetaworldEnv` camera (corner2) shows them at the study's frame size.

    MUJOCO_GL=egl python studies/metaworld/metaworld_goal_view.py     # -> studies/metaworld/results/mt10/goal_view.json

These tasks hide their goal from the state (LeRobot's `agent_pos` is the hand position and gripper);
the only trace of it is the goal site, a 2 cm sphere drawn in the frame. For each task and evaluation
seed this measures, by rendering:

- `dot_pixels`: pixels of the policy's frame that change when the goal site is hidden;
- `px_per_success_radius`: how far the dot moves in the frame when the goal moves sideways by the
  task's success radius (the precision the policy must read off the frame);
- `ray_in_goal_box_m`: the length of the camera ray through the goal inside the task's goal box, i.e.
  how far apart two goals can be that sit on the same pixel;
- `ray_ends_dot_pixels`, `ray_ends_shift_px`: the dot with the goal at the near and the far end of
  that segment: its pixels at each end and how far its centre moves (what is left to tell those goals
  apart is the dot's size);
- `single_view_ceiling`: the success rate a policy that reads the dot's pixel perfectly could reach by
  the best guess along the ray (goals uniform in the box; ``min(1, 2 * radius / ray length)``),
  averaged over many goals: the bound for a policy that reads no depth from the dot's size.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
sys.path.insert(0, str(EXAMPLES))  # the quickstart's recorder, evaluation wrapper and log readers

# task: (success radius in metres and what it measures, as MetaWorld's evaluate_state computes it)
TASKS = {"reach-v3": (0.05, "hand to goal"), "pick-place-v3": (0.07, "object to goal"),
         "push-v3": (0.05, "object to goal")}
REPO = Path(__file__).resolve().parents[2]


def camera(env, name: str) -> tuple[np.ndarray, np.ndarray, float]:
    """World position, rotation (camera axes as columns: right, up, backwards) and vertical field of view."""
    model, data = env.model, env.data
    cam = model.camera(name).id
    return data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy(), float(model.cam_fovy[cam])


def project(point: np.ndarray, pose: tuple, size: int) -> np.ndarray:
    """Pixel (column, row) of a world point in a size x size frame of the camera (before any flip)."""
    position, rotation, fovy = pose
    x, y, z = rotation.T @ (point - position)
    focal = size / 2 / np.tan(np.deg2rad(fovy) / 2)
    return np.array([size / 2 + focal * x / -z, size / 2 - focal * y / -z])


def ray_segment(goal: np.ndarray, position: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple:
    """Both ends of the camera ray through ``goal`` inside the box [low, high] (slab intersection)."""
    direction = (goal - position) / np.linalg.norm(goal - position)
    with np.errstate(divide="ignore"):
        t1, t2 = (low - goal) / direction, (high - goal) / direction
    near, far = np.max(np.minimum(t1, t2)), np.min(np.maximum(t1, t2))
    return goal + near * direction, goal + far * direction


def ray_error(point: np.ndarray, goal: np.ndarray, camera_position: np.ndarray) -> tuple[float, float]:
    """|point - goal| split into its part along the camera ray through the goal and the part across it."""
    direction = (goal - camera_position) / np.linalg.norm(goal - camera_position)
    error = np.asarray(point) - goal
    along = float(abs(error @ direction))
    return along, float(np.linalg.norm(error - (error @ direction) * direction))


def final_error(env, task: str) -> dict:
    """Where an episode of ``task`` ended: the distance the task's success measures (hand or object to the
    goal) and its parts along / across the camera ray through the goal. ``env``: LeRobot's MetaworldEnv."""
    mw = env._env.unwrapped
    point = mw.tcp_center if TASKS[task][1] == "hand to goal" else mw._get_pos_objects()[:3]
    goal = mw._target_pos
    along, across = ray_error(point, goal, camera(mw, env.camera_name)[0])
    return {"distance_m": round(float(np.linalg.norm(point - goal)), 4), "along_ray_m": round(along, 4),
            "across_ray_m": round(across, 4)}


def measure(task: str, seeds: list[int], size: int, samples: int) -> dict:
    import mujoco
    from lerobot.envs.metaworld import MetaworldEnv
    from record_metaworld_demos import resize

    radius, meaning = TASKS[task]
    env = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    env.reset(seed=seeds[0])
    mw = env._env.unwrapped
    low, high = mw.goal_space.low, mw.goal_space.high
    site = mw.model.site("goal")

    def frame(goal_position=None, visible=True) -> np.ndarray:
        saved_pos, saved_rgba = site.pos.copy(), site.rgba.copy()
        if goal_position is not None:
            site.pos[:] = goal_position
        if not visible:
            site.rgba[3] = 0
        mujoco.mj_forward(mw.model, mw.data)
        image = resize(env.render(), size).astype(int)
        site.pos[:], site.rgba[:] = saved_pos, saved_rgba
        mujoco.mj_forward(mw.model, mw.data)
        return image

    per_seed = []
    for seed in seeds:
        env.reset(seed=seed)
        pose = camera(mw, env.camera_name)
        goal = mw._target_pos.copy()
        near, far = ray_segment(goal, pose[0], low, high)
        sideways = np.cross(goal - pose[0], [0.0, 0.0, 1.0])
        sideways *= radius / np.linalg.norm(sideways)
        hidden = frame(visible=False)
        dots = [np.abs(frame(p) - hidden).max(axis=2) > 8 for p in (goal, near, far)]
        centres = [np.argwhere(dot).mean(axis=0) for dot in dots[1:]]
        per_seed.append({
            "seed": seed, "goal": goal.round(4).tolist(),
            "dot_pixels": int(dots[0].sum()),
            "px_per_success_radius": round(float(np.linalg.norm(project(goal + sideways, pose, size)
                                                                - project(goal, pose, size))), 2),
            "ray_in_goal_box_m": round(float(np.linalg.norm(far - near)), 3),
            "ray_ends_dot_pixels": [int(dots[1].sum()), int(dots[2].sum())],
            "ray_ends_shift_px": round(float(np.linalg.norm(centres[0] - centres[1])), 2),
        })
    env.close()
    # the ceiling over many goals of the box (the same camera: it does not move between episodes)
    rng = np.random.default_rng(0)
    goals = low + rng.random((samples, 3)) * (high - low)
    lengths = np.array([np.linalg.norm(np.subtract(*ray_segment(g, pose[0], low, high))) for g in goals])
    ceiling = float(np.minimum(1.0, 2 * radius / np.maximum(lengths, 1e-9)).mean())
    keys = ("dot_pixels", "px_per_success_radius", "ray_in_goal_box_m", "ray_ends_shift_px")
    return {"task": task, "success_radius_m": radius, "success_measures": meaning, "size": size,
            "goal_box": [low.tolist(), high.tolist()], "single_view_ceiling": round(ceiling, 3),
            "median": {k: float(np.median([s[k] for s in per_seed])) for k in keys}, "seeds": per_seed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--size", type=int, default=96, help="the policy's frame size")
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10_000, 10_010)))
    parser.add_argument("--samples", type=int, default=20_000, help="goals drawn for the ceiling")
    parser.add_argument("--output", type=Path, default=Path(__file__).parent / "results/mt10/goal_view.json")
    args = parser.parse_args()
    results = [measure(task, args.seeds, args.size, args.samples) for task in args.tasks]
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2) + "\n")
    for r in results:
        print(json.dumps({"task": r["task"], "single_view_ceiling": r["single_view_ceiling"], **r["median"]}))


if __name__ == "__main__":
    main()
