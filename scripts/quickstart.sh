#!/usr/bin/env bash
# The main job, offline: record scripted PushT demos, train a CPU-sized RT-1 with lerobot-train,
# evaluate it with lerobot-eval. Outputs go to outputs/quickstart/ (override with QUICKSTART_DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
.venv/bin/python examples/quickstart.py --output-dir "${QUICKSTART_DIR:-outputs/quickstart}" "$@"
