#!/usr/bin/env bash
# The test command: set up .venv if needed, then run the whole suite on CPU, offline.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
.venv/bin/python -m pytest -q -p no:cacheprovider tests "$@"
