"""No real-time priority leaks: recorders restore the writing thread, started jobs run SCHED_OTHER."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import scheduling
from helpers import make_dataset, train_args

EXAMPLES = Path(__file__).parents[1] / "examples"

needs_root_sched = pytest.mark.skipif(
    not scheduling.SUPPORTED or os.geteuid() != 0,
    reason="needs root and the sched_* calls: only root can enter SCHED_FIFO, as the video encoder does",
)


@contextlib.contextmanager
def realtime_thread(priority: int = 1):
    """This thread at SCHED_FIFO for the block, as LeRobot's video encoder leaves it when run as root."""
    before = scheduling.current_scheduling()
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    try:
        yield
    finally:
        os.sched_setscheduler(0, before[0], os.sched_param(before[1]))


def child_policy(**kwargs) -> int:
    proc = scheduling.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                          capture_output=True, text=True, check=True, **kwargs)
    return int(proc.stdout)


def test_helpers_are_pass_throughs_at_the_normal_class():
    before = scheduling.current_scheduling()
    with scheduling.preserve_scheduling():
        pass
    scheduling.reset_to_normal_scheduling()
    assert scheduling.current_scheduling() == before
    if scheduling.SUPPORTED:
        assert child_policy() == os.sched_getscheduler(0)
    spin = scheduling.run([sys.executable, "-c", "import os; print(os.environ.get('GOMP_SPINCOUNT'))"],
                          capture_output=True, text=True, check=True, env={**os.environ, "GOMP_SPINCOUNT": "7"})
    assert spin.stdout.strip() == "7"  # a user's own setting wins
    with pytest.raises(ValueError, match="preexec_fn"):
        scheduling.run(["true"], preexec_fn=lambda: None)


@needs_root_sched
def test_preserve_scheduling_restores_the_thread():
    before = scheduling.current_scheduling()
    with scheduling.preserve_scheduling():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        assert scheduling.current_scheduling() == (os.SCHED_FIFO, 5)
    assert scheduling.current_scheduling() == before


@needs_root_sched
def test_started_processes_run_normal_from_a_realtime_thread():
    with realtime_thread():
        assert child_policy() == os.SCHED_OTHER
        import subprocess  # what an unprotected start gives, so the check above can fail

        plain = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                               capture_output=True, text=True, check=True)
        assert int(plain.stdout) == os.SCHED_FIFO


@needs_root_sched
def test_recorder_restores_the_thread_and_lerobot_train_runs_normal(tmp_path):
    sys.path.insert(0, str(EXAMPLES))
    from record_pusht_demos import record

    before = scheduling.current_scheduling()
    record(tmp_path / "pusht", episodes=1, max_steps=6, seed=0)  # a video dataset, written in this thread
    assert scheduling.current_scheduling() == before
    make_dataset(tmp_path / "tiny", n_episodes=1, episode_length=4, video=True)  # the tests' builder
    assert scheduling.current_scheduling() == before
    # lerobot-train started the project's way, from a thread left real-time (as an unprotected writer would)
    with realtime_thread():
        proc = scheduling.popen([str(Path(sys.executable).parent / "lerobot-train"),
                                 *train_args(tmp_path / "pusht", tmp_path / "run", steps=1)],
                                stdout=open(os.devnull, "w"), stderr=open(os.devnull, "w"))
    try:
        seen = []
        for _ in range(5):
            seen.append(os.sched_getscheduler(proc.pid))
            time.sleep(0.2)
        assert seen == [os.SCHED_OTHER] * 5
    finally:
        proc.kill()
        proc.wait()


def _timed(cmds: list[list[str]]) -> float:
    start = time.time()
    procs = [scheduling.popen(c, stdout=open(os.devnull, "w"), stderr=open(os.devnull, "w")) for c in cmds]
    codes = [p.wait() for p in procs]
    assert codes == [0] * len(cmds), codes
    return time.time() - start


@pytest.mark.slow
@pytest.mark.serial
def test_two_trainings_share_the_machine(tmp_path):
    """Two CPU-sized trainings started after an in-process video recording, at once, finish within
    4x the wall time of one alone (2x on an idle 2-core machine, with room for a busy host; real-time
    children would starve each other: 0 steps in minutes)."""
    sys.path.insert(0, str(EXAMPLES))
    from record_pusht_demos import record

    record(tmp_path / "pusht", episodes=3, max_steps=20, seed=0)
    exe = str(Path(sys.executable).parent / "lerobot-train")

    def cmd(name, steps=12):
        return [exe, *train_args(tmp_path / "pusht", tmp_path / name, steps=steps, batch_size=8)]

    _timed([cmd("warm", steps=2)])  # file caches and imports warm, as for the runs that follow
    alone = _timed([cmd("alone")])
    together = _timed([cmd("a"), cmd("b")])
    print(f"one alone {alone:.1f} s, two at once {together:.1f} s ({together / alone:.2f}x)")
    assert together <= 4 * alone, f"two at once took {together:.1f} s, one alone {alone:.1f} s"



def test_lerobot_command_timeout_ends_a_silent_command():
    start = time.time()
    with pytest.raises(subprocess.CalledProcessError) as error:
        scheduling.lerobot_command("python", "-c", "import time; time.sleep(60)", timeout=2)
    assert error.value.returncode == -9 and time.time() - start < 30
    assert scheduling.lerobot_command("python", "-c", "print(42)", timeout=60).strip() == "42"
