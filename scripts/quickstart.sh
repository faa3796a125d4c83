#!/usr/bin/env bash
# The main job, offline: record scripted MetaWorld demonstrations (button-press-topdown-v3), train a
# CPU-sized RT-1 with lerobot-train, evaluate it with lerobot-eval on 10 unseen seeds, draw
# quickstart.png. Outputs go to outputs/quickstart/ (override with QUICKSTART_DIR); extra arguments go
# to examples/quickstart.py (e.g. --seed 1001).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
.venv/bin/python examples/quickstart.py --output-dir "${QUICKSTART_DIR:-outputs/quickstart}" "$@"
