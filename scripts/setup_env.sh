#!/usr/bin/env bash
# Create .venv (Python 3.12) with lerobot_policy_rt1 installed in editable mode and its test extras.
# Idempotent: a second run re-installs only if pyproject.toml changed, then checks the imports.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
  for candidate in "${PYTHON:-}" python3.12 "$(command -v pyenv >/dev/null && PYENV_VERSION=3.12.1 pyenv which python3.12 2>/dev/null)"; do
    if [ -n "$candidate" ] && "$candidate" -c 'import sys; assert sys.version_info[:2] >= (3, 12)' 2>/dev/null; then
      echo "$candidate"; return 0
    fi
  done
  echo "Python >= 3.12 not found (lerobot 0.6 needs it); set PYTHON=/path/to/python3.12" >&2
  return 1
}

if [ ! -x .venv/bin/python ]; then
  py=$(find_python)
  echo "Creating .venv with $py"
  "$py" -m venv .venv
fi
# pip re-resolves every dependency even when nothing changed (~1 min): skip it while pyproject.toml is the
# one the last install used.
stamp=.venv/.installed-pyproject.sha256
if [ "$(cat "$stamp" 2>/dev/null)" != "$(sha256sum pyproject.toml)" ]; then
  # torch's CUDA build and its CUDA libraries fill ~6.5 GB of .venv, and pip's wheel cache would keep
  # another ~3 GB copy of them: on a short disk, install without the cache, and say when even that
  # will not fit (pip's own "No space left on device" does not say what needed the room).
  free_gb=$(df -Pk . "${TMPDIR:-/tmp}" 2>/dev/null \
    | awk 'NR > 1 { gb = int($4 / 1048576); if (min == "" || gb < min) min = gb } END { print min }') || true
  free_gb=${free_gb:-16}  # (df could not tell: install as usual)
  pip_flags=(--quiet)
  if [ "$free_gb" -lt 16 ]; then
    pip_flags+=(--no-cache-dir)
  fi
  if [ "$free_gb" -lt 8 ]; then
    echo "Warning: ${free_gb} GB free on the disk of $(pwd) or ${TMPDIR:-/tmp}; installing torch and lerobot into .venv needs ~8 GB" >&2
  fi
  .venv/bin/python -m pip install "${pip_flags[@]}" --upgrade pip
  echo "Installing lerobot_policy_rt1 and its dependencies into .venv (first run downloads torch, a few minutes)"
  .venv/bin/python -m pip install "${pip_flags[@]}" -e ".[test]"
  sha256sum pyproject.toml > "$stamp"
fi
.venv/bin/python -c "import lerobot, torch, lerobot_rt1; print(f'lerobot {lerobot.__version__}, torch {torch.__version__}: ready')"
