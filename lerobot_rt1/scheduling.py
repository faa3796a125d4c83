"""Keep scripts that write LeRobot video datasets from running, and starting jobs, at real-time priority.

As root (a Docker container's default), PyAV's SVT-AV1 encoder, which LeRobot uses to write video
datasets, switches the thread that encodes to SCHED_FIFO priority 99 and leaves it there. Everything
that thread does afterwards, and every process it starts (``lerobot-train``, ``lerobot-eval``), then
runs real-time: spinning OpenMP/BLAS threads never yield, and two such jobs on a small machine starve
each other and everything else.

Two tools, for scripts (recorders, studies, tests), never called by the policy itself: a robot's
control loop may run real-time on purpose, and importing or running the policy leaves that alone.

- ``with preserve_scheduling(): dataset.save_episode()`` restores the calling thread's scheduling
  class and priority after the write.
- ``run(cmd)`` / ``popen(cmd)`` start a process at the normal class (SCHED_OTHER), whatever the
  calling thread's class is, and with a short OpenMP spin-wait (``GOMP_SPINCOUNT``, unless the
  environment already sets it or ``OMP_WAIT_POLICY``): PyTorch's CPU threads otherwise spin ~300,000
  times before they sleep, and two jobs sharing the cores spend each other's time spinning. On
  2 cores, two small trainings at once took 5.3x the wall time of one alone with the default spin and
  1.8x with 5,000 spins, while one alone ran as fast (``tests/test_scheduling.py`` measures it).

Where the platform has no ``sched_*`` calls (macOS, Windows), both are plain pass-throughs.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from collections.abc import Iterator, Sequence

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
