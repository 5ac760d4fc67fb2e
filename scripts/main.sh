#!/usr/bin/env bash
# The main job on built-in data: creates or reuses .venv, trains a small HRG-Net on the
# synthetic tabletop scenes (generated and cached under the workdir), then evaluates it.
# Extra arguments go to train.py (e.g. --epochs 4).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/env.sh"
cd "$ROOT"
export JAX_COMPILATION_CACHE_DIR="${JAX_COMPILATION_CACHE_DIR:-$ROOT/.cache/jax}"
WORKDIR="${HRG_WORKDIR:-runs/quick}"
"$ROOT/.venv/bin/python" train.py --preset quick --workdir "$WORKDIR" "$@"
"$ROOT/.venv/bin/python" evaluate.py "$WORKDIR" --figures 4
