#!/usr/bin/env bash
# First-use setup, shared by ./run and ./run-tests: a .venv in the checkout with the
# package installed editable, reinstalled whenever pyproject.toml changes.
# Usage: source tools/setup.sh [extras]     (extras: e.g. "test")
set -euo pipefail
MS_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
MS_VENV="$MS_ROOT/.venv"
MS_EXTRAS="${1:-}"

ms_python() {
  for py in python3.13 python3.12 python3.11 python3.10 python3; do
    if command -v "$py" >/dev/null 2>&1 && "$py" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
      echo "$py"; return 0
    fi
  done
  echo "MocapSearch needs Python 3.10 or newer (python3 -m venv); install it first (Debian: apt-get install python3 python3-venv)" >&2
  return 1
}

if [ ! -x "$MS_VENV/bin/python" ]; then
  py="$(ms_python)"
  echo "setup: creating $MS_VENV with $py" >&2
  "$py" -m venv "$MS_VENV" || {
    echo "setup: could not create a virtual environment; on Debian/Ubuntu: apt-get install python3-venv" >&2; exit 1; }
  "$MS_VENV/bin/python" -m pip install -q --upgrade pip >&2
fi

stamp="$MS_VENV/.mocapsearch-installed"
want="$(cat "$MS_ROOT/pyproject.toml" | sha256sum | cut -c1-16) extras=$MS_EXTRAS"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  spec="$MS_ROOT"
  [ -n "$MS_EXTRAS" ] && spec="$MS_ROOT[$MS_EXTRAS]"
  echo "setup: installing MocapSearch and its dependencies into .venv" >&2
  "$MS_VENV/bin/python" -m pip install -q -e "$spec" >&2
  echo "$want" > "$stamp"
fi
export PATH="$MS_VENV/bin:$PATH"
