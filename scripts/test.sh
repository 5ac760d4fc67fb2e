#!/usr/bin/env bash
# The whole test suite: creates or reuses .venv (Python >= 3.12), installs the test and
# torch extras, runs pytest in two worker processes. README's Quick start and .ci/run both
# call this script.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/env.sh" test,torch
cd "$ROOT"
export JAX_COMPILATION_CACHE_DIR="${JAX_COMPILATION_CACHE_DIR:-$ROOT/.cache/jax}"
# Two workers (pytest-xdist), each running whole test files, so module fixtures are built once:
# XLA compiles a program on one core, and cold compiles are most of a clean clone's run (2-core
# EPYC, nothing compiled: 1,434-1,520 s on 2026-12-24, 682-801 s warm; where they go:
# docs/PERFORMANCE.md "Where the cold suite's minutes go"; two files back to back: 154 s
# against 201 s in one process). HRG_TEST_WORKERS=0 runs in this process; a later -n in the
# arguments wins.
exec "$ROOT/.venv/bin/python" -m pytest -n "${HRG_TEST_WORKERS:-2}" --dist loadfile "$@"
