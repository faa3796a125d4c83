"""Reading what LeRobot's command lines leave behind: the loss curve of a `lerobot-train` log, each
`lerobot-eval` episode's success, and a sheet of every evaluation video's first and last frame.

Used by `quickstart.py` and the MetaWorld studies (`studies/metaworld/`).
"""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

from scheduling import lerobot_command


def cli(name: str, *args: str, log: Path, echo: bool = False, env: dict | None = None) -> float:
    """Run a LeRobot command line (``lerobot_command``, in environment ``env``; default: this process's), its
    output going to ``log`` (and to this terminal with ``echo``); returns its wall time. A failure ends the
    script with the end of the log."""
    start = time.time()
    if not echo:  # (with echo, lerobot_command prints it)
        print("$ " + " ".join([name, *args]), flush=True)
    try:
        lerobot_command(name, *args, log=log, echo=echo, env=env)
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"{name} failed; see {log}:\n{e.output[-3000:]}") from None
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
