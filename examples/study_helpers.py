"""What the example studies share: running LeRobot's command lines, reading their logs, frame sheets.

Used by `quickstart.py` and `metaworld_multitask.py`.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

from lerobot_rt1 import scheduling


def cli(name: str, *args: str, log: Path, echo: bool = False) -> float:
    """Run a LeRobot command line (at the normal scheduling class), its output going to ``log`` (and
    to this terminal with ``echo``); returns its wall time."""
    cmd = [str(Path(sys.executable).parent / name), *args]
    print("$ " + " ".join(cmd), flush=True)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    start = time.time()
    with open(log, "wb") as f:
        proc = scheduling.popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        # raw chunks, not lines: progress bars redraw in place with "\r"
        for chunk in iter(lambda: proc.stdout.read1(65536), b""):
            f.write(chunk)
            if echo:
                sys.stdout.buffer.write(chunk)
                sys.stdout.flush()
        proc.wait()
    if proc.returncode != 0:
        raise SystemExit(f"{name} failed; see {log}:\n{log.read_text()[-3000:]}")
    return time.time() - start


def episode_successes(eval_info: dict) -> list[bool]:
    """Success of each ``lerobot-eval`` episode, in order (per-task layout of multi-task envs, or flat)."""
    if "per_task" in eval_info:
        return [bool(s) for task in eval_info["per_task"] for s in task["metrics"]["successes"]]
    return [bool(e["success"]) for e in eval_info["per_episode"]]


def losses(log: Path | str, log_freq: int, first_step: int = 0) -> list[tuple[int, float]]:
    """(step, loss) of each line of a training log (a path, or its text) that started after step
    ``first_step`` (LeRobot prints steps >= 1000 as "1K", so count lines)."""
    text = log.read_text() if isinstance(log, Path) else log
    values = re.findall(r"step:\S+ smpl:\S+ .*?loss:([0-9.]+)", text)
    return [(first_step + (i + 1) * log_freq, float(v)) for i, v in enumerate(values)]


def frame_sheet(videos: Path, size: int = 140):
    """The first (top row) and last (bottom row) frame of each ``lerobot-eval`` episode video under
    ``videos``, in episode order, as one (2 * size, n * size, 3) uint8 array; None without videos."""
    import av
    import numpy as np

    columns = []
    for video in sorted(videos.glob("*/eval_episode_*.mp4"), key=lambda v: int(v.stem.rsplit("_", 1)[1])):
        with av.open(str(video)) as container:
            first = last = None
            for frame in container.decode(video=0):  # keeps two frames, not the whole 500-step episode
                if first is None:
                    first = frame
                last = frame
        columns.append(np.concatenate([np.asarray(f.to_image().resize((size, size))) for f in (first, last)]))
    return np.concatenate(columns, axis=1) if columns else None


def first_and_last_frames(videos: Path, out: Path, size: int = 140) -> None:
    """``frame_sheet`` as a JPEG at ``out`` (nothing is written without videos)."""
    from PIL import Image

    sheet = frame_sheet(videos, size)
    if sheet is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(sheet).save(out, quality=85)
