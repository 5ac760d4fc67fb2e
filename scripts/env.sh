#!/usr/bin/env bash
# Create or reuse .venv with Python >= 3.12 and install hrg-jax with the given extras.
# Usage: scripts/env.sh [extras]   (called by scripts/main.sh and scripts/test.sh)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
EXTRAS="${1:-}"

pip_quiet() {
  # pip install, without the notices about local index folders this machine's config names.
  "$VENV/bin/python" -m pip install -q "$@" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
}

find_python() {
  # jax >= 0.11 needs Python >= 3.12 (MJX on CPU stalls with the jax that 3.11 gets).
  local cands=()
  [[ -n "${HRG_PYTHON:-}" ]] && cands+=("$HRG_PYTHON")
  cands+=(python3.12 python3.13)
  if command -v pyenv >/dev/null 2>&1; then
    local root; root="$(pyenv root)"
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.1[23](\.[0-9]+)?$' | sort -V); do
      cands+=("$root/versions/$v/bin/python3")
    done
  fi
  cands+=(python3)
  for c in "${cands[@]}"; do
    if command -v "$c" >/dev/null 2>&1 || [[ -x "$c" ]]; then
      if "$c" -c 'import sys; sys.exit(0 if (3,12) <= sys.version_info[:2] < (3,14) else 1)' 2>/dev/null; then
        echo "$c"; return 0
      fi
    fi
  done
  return 1
}

if [[ ! -x "$VENV/bin/python" ]] || ! "$VENV/bin/python" -c 'import sys; sys.exit(0 if sys.version_info[:2] >= (3,12) else 1)'; then
  PY="$(find_python)" || {
    echo "error: hrg-jax needs Python 3.12 or 3.13 (jax >= 0.11 requires >= 3.12)." >&2
    echo "Install one, e.g. 'pyenv install 3.12' or your system's python3.12 package," >&2
    echo "or point HRG_PYTHON at its interpreter, then rerun." >&2
    exit 1
  }
  echo "[env] creating .venv with $("$PY" --version) ($PY)" >&2
  rm -rf "$VENV"
  "$PY" -m venv "$VENV"
  pip_quiet --upgrade pip
fi

SPEC="$ROOT"
[[ -n "$EXTRAS" ]] && SPEC="$ROOT[$EXTRAS]"
STAMP="$VENV/.hrg_installed_${EXTRAS:-base}"
HASH="$(cat "$ROOT/pyproject.toml" | sha256sum | cut -c1-16)"
if [[ ! -f "$STAMP" ]] || [[ "$(cat "$STAMP")" != "$HASH" ]]; then
  echo "[env] installing hrg-jax${EXTRAS:+[$EXTRAS]} into .venv" >&2
  pip_quiet -e "$SPEC"
  echo "$HASH" > "$STAMP"
fi
