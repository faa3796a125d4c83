#!/usr/bin/env bash
# The test command: set up .venv if needed, then run the suite on CPU, offline.
#   bash scripts/test.sh                         # every test
#   bash scripts/test.sh tests/test_x.py -k y    # a selection (any pytest arguments)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
if [ $# -eq 0 ]; then set -- tests; fi
# --durations: the slowest tests and their times close every run (CI time is budgeted).
.venv/bin/python -m pytest -q -p no:cacheprovider --durations=20 "$@"
