#!/usr/bin/env bash
# First-use setup, shared by ./run and ./run-tests: a .venv in the checkout with the
# package installed editable, reinstalled whenever pyproject.toml changes.
# Usage: source tools/setup.sh [extras]     (extras: "gui", "gui,test")
set -euo pipefail
MS_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
MS_VENV="$MS_ROOT/.venv"
MS_EXTRAS="${1:-}"

# Debian/Ubuntu packages the Qt window and its OpenGL need (Mesa's software renderer
# where there is no GPU) and the virtual X server the tests run it on.
MS_APT_PACKAGES="xvfb xauth libgl1 libegl1 libgl1-mesa-dri libxkbcommon-x11-0 libxcb-cursor0
  libxcb-icccm4 libxcb-image0 libxcb-keysyms1 libxcb-randr0 libxcb-render-util0 libxcb-shape0
  libxcb-xinerama0 libfontconfig1 libdbus-1-3"

ms_system_packages() {
  command -v dpkg >/dev/null 2>&1 || return 0   # not Debian: the README lists what to install
  local missing=()
  for p in $MS_APT_PACKAGES; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then sudo="sudo"; else
      echo "setup: please install these system packages: ${missing[*]}" >&2; return 0; fi
  fi
  echo "setup: installing system packages: ${missing[*]}" >&2
  $sudo apt-get update -qq >&2 || true
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
}

ms_python() {
  for py in python3.13 python3.12 python3.11 python3.10 python3; do
    if command -v "$py" >/dev/null 2>&1 && "$py" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
      echo "$py"; return 0
    fi
  done
  echo "MocapSearch needs Python 3.10 or newer (python3 -m venv); install it first (Debian: apt-get install python3 python3-venv)" >&2
  return 1
}

ms_system_packages

if [ ! -x "$MS_VENV/bin/python" ]; then
  py="$(ms_python)"
  echo "setup: creating $MS_VENV with $py" >&2
  "$py" -m venv "$MS_VENV" || {
    echo "setup: could not create a virtual environment; on Debian/Ubuntu: apt-get install python3-venv" >&2; exit 1; }
  "$MS_VENV/bin/python" -m pip install -q --upgrade pip >&2
fi

stamp="$MS_VENV/.mocapsearch-installed"
want="$(cat "$MS_ROOT/pyproject.toml" "$MS_ROOT/mocapsearch_pkg/__init__.py" | sha256sum | cut -c1-16) extras=$MS_EXTRAS"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  spec="$MS_ROOT"
  [ -n "$MS_EXTRAS" ] && spec="$MS_ROOT[$MS_EXTRAS]"
  echo "setup: installing MocapSearch and its dependencies into .venv" >&2
  log="$MS_VENV/pip-install.log"
  if ! "$MS_VENV/bin/python" -m pip install -q -e "$spec" >"$log" 2>&1; then
    cat "$log" >&2
    echo "setup: installing the Python packages failed (log above, kept in $log)" >&2
    exit 1
  fi
  echo "$want" > "$stamp"
fi
export PATH="$MS_VENV/bin:$PATH"
