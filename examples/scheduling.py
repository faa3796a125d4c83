"""Keep scripts that write LeRobot video datasets from running, and starting jobs, at real-time priority.

As root (a Docker container's default), PyAV's SVT-AV1 encoder, which LeRobot uses to write video
datasets, switches the thread that encodes to SCHED_FIFO priority 99 and leaves it there. Everything
that thread does afterwards, and every process it starts (``lerobot-train``, ``lerobot-eval``), then
runs real-time: spinning OpenMP/BLAS threads never yield, and two such jobs on a small machine starve
each other and everything else.

Tools for scripts (recorders, studies, tests), never called by the policy itself: a robot's
control loop may run real-time on purpose, and importing or running the policy leaves that alone.

- ``with preserve_scheduling(): dataset.save_episode()`` restores the calling thread's scheduling
  class and priority after the write.
- ``run(cmd)`` / ``popen(cmd)`` start a process at the normal class (SCHED_OTHER), whatever the
  calling thread's class is, and with a short OpenMP spin-wait (``GOMP_SPINCOUNT``, unless the
  environment already sets it or ``OMP_WAIT_POLICY``): PyTorch's CPU threads otherwise spin ~300,000
  times before they sleep, and two jobs sharing the cores spend each other's time spinning.
- ``lerobot_command(name, *args)`` runs one of LeRobot's command lines that way, offline, with
  ``CPU_TRAINING_ENV``: the one way this project's scripts and tests launch them.
- ``quiet_torchcodec_warning()``: on a machine without the FFmpeg libraries torchcodec loads, LeRobot
  warns with torchcodec's ~40-line loading traceback each time it picks a video decoder; a script's own
  process, and the command lines it echoes, show one line instead (the full text stays in the logs).

Where the platform has no ``sched_*`` calls (macOS, Windows), both are plain pass-throughs.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

SUPPORTED = all(hasattr(os, name) for name in ("sched_getscheduler", "sched_setscheduler", "sched_getparam"))
SHARING_SPINCOUNT = "5000"
REALTIME = tuple(getattr(os, name) for name in ("SCHED_FIFO", "SCHED_RR") if hasattr(os, name))


def current_scheduling(pid: int = 0) -> tuple[int, int] | None:
    """(policy, priority) of ``pid`` (0: the calling thread), or None where unsupported."""
    if not SUPPORTED:
        return None
    return os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority


@contextlib.contextmanager
def preserve_scheduling() -> Iterator[None]:
    """Restore the calling thread's scheduling class and priority when the block ends."""
    before = current_scheduling()
    try:
        yield
    finally:
        if before is not None and current_scheduling() != before:
            os.sched_setscheduler(0, before[0], os.sched_param(before[1]))


def reset_to_normal_scheduling() -> None:
    """Move the calling thread from a real-time class to SCHED_OTHER (a no-op otherwise)."""
    if SUPPORTED and os.sched_getscheduler(0) in REALTIME:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _normal_child(kwargs: dict) -> dict:
    env = dict(os.environ if kwargs.get("env") is None else kwargs["env"])
    if "OMP_WAIT_POLICY" not in env and "GOMP_SPINCOUNT" not in env:
        env["GOMP_SPINCOUNT"] = SHARING_SPINCOUNT
    kwargs["env"] = env
    if SUPPORTED:
        if "preexec_fn" in kwargs:
            raise ValueError("preexec_fn is taken: the child's scheduling is reset there.")
        kwargs["preexec_fn"] = reset_to_normal_scheduling
    return kwargs


def run(cmd: Sequence[str], **kwargs) -> subprocess.CompletedProcess:
    """``subprocess.run`` with the child at the normal scheduling class and a short OpenMP spin."""
    return subprocess.run(cmd, **_normal_child(kwargs))


def popen(cmd: Sequence[str], **kwargs) -> subprocess.Popen:
    """``subprocess.Popen`` with the child at the normal scheduling class and a short OpenMP spin."""
    return subprocess.Popen(cmd, **_normal_child(kwargs))


CPU_TRAINING_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": "2147483647"}
"""glibc settings that keep a CPU training step's freed memory in the process: without them glibc hands
the step's large blocks back to the kernel, and every step faults in and zeroes fresh pages again (the
same numbers either way; the process keeps its peak memory resident). ``lerobot_command`` sets them for
the commands it starts; in a shell, put them before ``lerobot-train``."""


TORCHCODEC_NOTE = ("LeRobot: torchcodec cannot load here (no FFmpeg libraries it supports); videos are decoded "
                   "with PyAV.")
_TORCHCODEC_START, _TORCHCODEC_END = b"Could not load libtorchcodec", b"Falling back to 'pyav'"


class _OneLineTorchcodecWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if "libtorchcodec" in str(record.msg):
            record.msg, record.args = TORCHCODEC_NOTE, ()
        return True


def quiet_torchcodec_warning() -> None:
    """Show LeRobot's torchcodec warning (``lerobot.utils.import_utils``) as ``TORCHCODEC_NOTE`` in this process."""
    logger = logging.getLogger("lerobot.utils.import_utils")
    if not any(isinstance(f, _OneLineTorchcodecWarning) for f in logger.filters):
        logger.addFilter(_OneLineTorchcodecWarning())


class _Echo:
    """A child's output to this terminal as it comes (progress bars redraw with "\r"), with LeRobot's
    torchcodec warning block (from its first line to "Falling back to 'pyav'") shown as one line."""

    def __init__(self):
        self._pending, self._skipping = b"", False

    def write(self, chunk: bytes) -> None:
        lines = (self._pending + chunk).split(b"\n")
        self._pending = lines.pop()
        out = []
        for line in lines:
            if not self._skipping and _TORCHCODEC_START in line:
                self._skipping = True
                out.append(TORCHCODEC_NOTE.encode())
            if not self._skipping:
                out.append(line)
            elif _TORCHCODEC_END in line:
                self._skipping = False
        text = b"".join(line + b"\n" for line in out)
        if not self._skipping and _TORCHCODEC_START[:8] not in self._pending:
            text, self._pending = text + self._pending, b""
        sys.stdout.buffer.write(text)
        sys.stdout.flush()


def lerobot_command(name: str, *args: str, log: Path | None = None, echo: bool = False,
                    env: dict | None = None, timeout: float | None = None) -> str:
    """Run one of LeRobot's command lines (``lerobot-train``, ``lerobot-eval``, ...) of this Python
    environment, offline, at the normal scheduling class (``popen``), with ``CPU_TRAINING_ENV``; returns
    its output (also written to ``log``, and to this terminal with ``echo``). Offline and headless MuJoCo
    unless ``env`` (default: this process's environment) says otherwise. A failure raises
    ``subprocess.CalledProcessError`` carrying the output. The echo shows LeRobot's torchcodec warning as one
    line (``quiet_torchcodec_warning``); the log and the returned output keep all of it."""
    exe = Path(sys.executable).parent / name
    cmd = [str(exe) if exe.exists() else name, *args]
    defaults = {**CPU_TRAINING_ENV, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "TOKENIZERS_PARALLELISM": "false"}
    child_env = {**defaults, **(os.environ if env is None else env)}
    if echo:
        print("$ " + " ".join(cmd), flush=True)
    output = bytearray()
    echoed = _Echo() if echo else None
    proc = popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=child_env)
    killer = threading.Timer(timeout, proc.kill) if timeout is not None else None  # fires even if it is silent
    if killer is not None:
        killer.start()
    with open(log, "wb") if log is not None else contextlib.nullcontext() as f:
        # raw chunks, not lines: progress bars redraw in place with "\r"
        for chunk in iter(lambda: proc.stdout.read1(65536), b""):
            output += chunk
            if f is not None:
                f.write(chunk)
            if echoed is not None:
                echoed.write(chunk)
        proc.wait()
    if killer is not None:
        killer.cancel()
    text = output.decode(errors="replace")
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, cmd, output=text)
    return text
