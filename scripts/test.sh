#!/usr/bin/env bash
# The whole test suite: creates or reuses .venv (Python >= 3.12), installs the test and
# torch extras, runs pytest. README's Quick start and .ci/run both call this script.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/env.sh" test,torch
cd "$ROOT"
export JAX_COMPILATION_CACHE_DIR="${JAX_COMPILATION_CACHE_DIR:-$ROOT/.cache/jax}"
exec "$ROOT/.venv/bin/python" -m pytest "$@"
