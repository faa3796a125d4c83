#!/usr/bin/env bash
# The test command: set up .venv if needed, then run the suite on CPU, offline.
#   bash scripts/test.sh                         # every test
#   bash scripts/test.sh tests/test_x.py -k y    # a selection (any pytest arguments), in one process
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
# --durations: the slowest tests and their times close every run (CI time is budgeted).
pytest=(.venv/bin/python -m pytest -q -p no:cacheprovider --durations=20)
if [ $# -gt 0 ]; then
    exec "${pytest[@]}" "$@"
fi
# The whole suite: a pytest-xdist worker per core (at most 4), each process single-threaded (the
# tests' CPU-sized models run as fast on one thread, while two 2-thread jobs on two cores slow each
# other 5-10x); then the `serial` tests (one times itself against the whole machine, one runs two
# DDP ranks), alone, with torch's own thread count.
OMP_NUM_THREADS=1 "${pytest[@]}" -n auto --maxprocesses=4 --dist worksteal -m "not serial" tests
"${pytest[@]}" -m serial tests
