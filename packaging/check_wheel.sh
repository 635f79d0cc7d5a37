#!/usr/bin/env bash
# Build the wheel and the sdist, check what is inside them, install the wheel into a fresh
# virtual environment and use it from there: --help, index and query on a copy of the demo
# library, the window on a virtual screen (--screenshot), and the demo library inside
# site-packages when it is read-only (its index must go to the user cache).
#
# Usage: packaging/check_wheel.sh [--keep]      (--keep: leave the temporary folder)
# Needs: the checkout's .venv (./run-tests makes it), xvfb-run; pip reaches PyPI for the
# fresh environment's dependencies.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
KEEP=0; [ "${1:-}" = "--keep" ] && KEEP=1
[ -x "$PY" ] || { echo "check_wheel: no $PY; run ./run-tests once first" >&2; exit 1; }

TMP="$(mktemp -d /tmp/mocapsearch-wheel.XXXXXX)"
chmod 755 "$TMP"
cleanup() { if [ "$KEEP" = 1 ]; then echo "check_wheel: kept $TMP"; else rm -rf "$TMP"; fi; }
trap cleanup EXIT
t0=$SECONDS
step() { echo; echo "== $* ($((SECONDS - t0)) s)"; }
fail() { echo "check_wheel: FAIL: $*" >&2; exit 1; }

step "build sdist and wheel into dist/"
"$PY" -c 'import build' 2>/dev/null || "$PY" -m pip install -q build
rm -f "$ROOT"/dist/mocapsearch-*
"$PY" -m build --outdir "$ROOT/dist" "$ROOT" >"$TMP/build.log" 2>&1 || { cat "$TMP/build.log" >&2; fail "python -m build"; }
WHEEL="$(ls "$ROOT"/dist/mocapsearch-*.whl)"; SDIST="$(ls "$ROOT"/dist/mocapsearch-*.tar.gz)"
ls -l "$WHEEL" "$SDIST"

step "what the wheel and the sdist hold"
"$PY" - "$WHEEL" "$SDIST" "$ROOT" <<'EOF'
import sys, tarfile, zipfile
from pathlib import Path
wheel, sdist, root = sys.argv[1], sys.argv[2], Path(sys.argv[3])
names = zipfile.ZipFile(wheel).namelist()
tops = sorted({n.split("/")[0] for n in names})
print("wheel top level:", tops)
bad = [t for t in tops if t != "mocapsearch" and not t.endswith(".dist-info")]
assert not bad, f"the wheel puts {bad} at the top of site-packages"
demo = sorted(p.name for p in (root / "resources" / "demo").iterdir() if p.suffix in {".bvh", ".md"})
inwheel = sorted(n.rsplit("/", 1)[1] for n in names if n.startswith("mocapsearch/resources/demo/"))
assert inwheel == demo, f"demo library in the wheel differs: {set(demo) ^ set(inwheel)}"
for need in ("mocapsearch/resources/icon.svg", "mocapsearch/__init__.py", "mocapsearch/core/cli.py",
             "mocapsearch/app/main.py"):
    assert need in names, f"{need} missing from the wheel"
print(f"wheel: {len(names)} files, {len(inwheel)} demo files, icon, core, app")
members = tarfile.open(sdist).getnames()
base = members[0].split("/")[0]
rel = {m[len(base) + 1:] for m in members}
for need in ("pyproject.toml", "README.md", "run", "run-tests", "tools/setup.sh", "resources/icon.svg",
             "resources/demo/README.md", "mocapsearch_pkg/__init__.py", "core/cli.py", "app/main.py"):
    assert need in rel, f"{need} missing from the sdist"
assert sum(r.startswith("resources/demo/") and r.endswith(".bvh") for r in rel) == sum(d.endswith(".bvh") for d in demo)
print(f"sdist: {len(members)} entries; tools/ {'and tests/ ' if any(r.startswith('tests/') for r in rel) else ''}included")
EOF

step "fresh virtual environment, pip install the wheel"
# The system's Python where it will do (as on a user's machine, and readable by 'nobody' for
# the read-only step below), else the one the checkout's .venv was made with; MS_PYTHON overrides.
BASEPY="${MS_PYTHON:-}"
if [ -z "$BASEPY" ]; then
  if /usr/bin/python3 -c 'import sys, venv, ensurepip; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
    BASEPY=/usr/bin/python3
  else
    BASEPY="$("$PY" -c 'import sys; print(getattr(sys, "_base_executable", sys.executable))')"
  fi
fi
echo "base Python: $BASEPY ($("$BASEPY" --version))"
"$BASEPY" -m venv "$TMP/venv"
"$TMP/venv/bin/python" -m pip install -q "$WHEEL" >"$TMP/pip.log" 2>&1 || { cat "$TMP/pip.log" >&2; fail "pip install the wheel"; }
"$TMP/venv/bin/python" -m pip list 2>/dev/null | grep -i -E '^(mocapsearch|numpy|h5py|pyside6[-_a-z]*|vispy|pyqtgraph) '
MS="$TMP/venv/bin/mocapsearch"
cd "$TMP"   # away from the checkout, so nothing can be imported from it
SITE_DEMO="$("$TMP/venv/bin/python" -c 'from importlib.resources import files; print(files("mocapsearch.resources") / "demo")')"
case "$SITE_DEMO" in "$TMP/venv/"*) ;; *) fail "demo library found at $SITE_DEMO, not inside the fresh venv";; esac
"$TMP/venv/bin/python" -c 'import core' 2>/dev/null && fail "a top-level 'core' package is importable"
"$TMP/venv/bin/python" -c 'import app' 2>/dev/null && fail "a top-level 'app' package is importable"
echo "demo library: $SITE_DEMO"

step "mocapsearch --help / --version"
"$MS" --help >"$TMP/help.txt" && head -3 "$TMP/help.txt"
"$MS" --version

step "mocapsearch index / query on a copy of the demo library"
export HOME="$TMP/home" XDG_CACHE_HOME="$TMP/home/.cache" XDG_CONFIG_HOME="$TMP/home/.config"
mkdir -p "$HOME"
cp -r "$SITE_DEMO" "$TMP/demo-copy"
"$MS" index "$TMP/demo-copy" -q
[ -f "$TMP/demo-copy/.mocapsearch/index.h5" ] || fail "no index beside the demo copy"
"$MS" query "$TMP/demo-copy/wave-right-hand_slow-large.bvh" --library "$TMP/demo-copy" --top 3 -q

step "mocapsearch gui --screenshot (virtual screen), demo library from site-packages"
xvfb-run -a -s "-screen 0 1600x1000x24" "$MS" gui --screenshot "$TMP/shot.png"
"$PY" "$ROOT/packaging/check_png.py" "$TMP/shot.png"
mkdir -p "$ROOT/dist"; cp "$TMP/shot.png" "$ROOT/dist/wheel-screenshot.png"

# As root every folder counts as writable, so the read-only case is tried as 'nobody'.
as_nobody() { setpriv --reuid=nobody --regid="$(id -g nobody)" --clear-groups \
  env HOME="$NOBODY_HOME" XDG_CACHE_HOME="$NOBODY_HOME/.cache" XDG_CONFIG_HOME="$NOBODY_HOME/.config" "$@"; }
NOBODY_HOME="$TMP/nobody-home"
chmod -R a+rX "$TMP/venv"   # readable by all, writable by root only: an installed program
if [ "$(id -u)" != 0 ] || ! id nobody >/dev/null 2>&1 || ! command -v setpriv >/dev/null; then
  step "read-only install: skipped (needs root, the user nobody and setpriv)"
elif ! as_nobody "$TMP/venv/bin/python" -c 'import mocapsearch' 2>/dev/null; then
  step "read-only install: skipped ($BASEPY cannot be run by nobody; set MS_PYTHON)"
else
  step "read-only install: index of the site-packages demo goes to the user cache (as nobody)"
  mkdir -p "$NOBODY_HOME"; chown nobody "$NOBODY_HOME"
  rm -rf "$SITE_DEMO/.mocapsearch"
  as_nobody "$MS" index "$SITE_DEMO" -q 2>&1 | tee "$TMP/ro.txt"
  grep -q "read-only" "$TMP/ro.txt" || fail "no read-only note from index"
  ls "$NOBODY_HOME"/.cache/mocapsearch/libraries/demo-*/index.h5 || fail "no index in the user cache"
  [ ! -e "$SITE_DEMO/.mocapsearch" ] || fail "an index was written into site-packages"
  as_nobody xvfb-run -a -s "-screen 0 1600x1000x24" "$MS" gui --screenshot "$NOBODY_HOME/shot.png"
  "$PY" "$ROOT/packaging/check_png.py" "$NOBODY_HOME/shot.png"
fi

step "PASS: the wheel installs and works ($(du -k "$WHEEL" | cut -f1) KiB wheel)"
