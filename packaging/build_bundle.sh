#!/usr/bin/env bash
# Build the one-folder bundle packaging/dist/mocapsearch/ with PyInstaller, then smoke-test it:
# the window on a virtual screen (--screenshot, checked not to be blank), and index/query on a
# copy of the bundled demo library, all with a bare environment (no venv on PATH).
#
# Usage: packaging/build_bundle.sh [--no-test]
# Needs: the checkout's .venv (./run or ./run-tests makes it; PyInstaller and build are
# installed into it here), xvfb-run for the smoke test.
# Output: packaging/dist/mocapsearch/ (run packaging/dist/mocapsearch/mocapsearch; also holds
# mocapsearch.desktop and icon.svg), packaging/dist/bundle-screenshot.png.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
OUT="$ROOT/packaging/dist"
WORK="$ROOT/packaging/build"
STAGE="$WORK/stage"
BUNDLE="$OUT/mocapsearch"
TEST=1; [ "${1:-}" = "--no-test" ] && TEST=0
[ -x "$PY" ] || { echo "build_bundle: no $PY; run ./run-tests once first" >&2; exit 1; }
t0=$SECONDS
step() { echo; echo "== $* ($((SECONDS - t0)) s)"; }
fail() { echo "build_bundle: FAIL: $*" >&2; exit 1; }

step "PyInstaller and build in .venv"
"$PY" -c 'import PyInstaller, build' 2>/dev/null || "$PY" -m pip install -q "pyinstaller>=6.10" build
"$PY" -m PyInstaller --version

step "the wheel, staged as installed (PyInstaller cannot follow the editable install)"
rm -rf "$WORK/wheel" "$STAGE"; mkdir -p "$WORK"
"$PY" -m build --wheel --outdir "$WORK/wheel" "$ROOT" >"$WORK/build-wheel.log" 2>&1 \
  || { cat "$WORK/build-wheel.log" >&2; fail "python -m build --wheel"; }
"$PY" -m pip install -q --no-deps --no-compile --target "$STAGE" "$WORK"/wheel/mocapsearch-*.whl
ls "$WORK"/wheel/

step "pyinstaller packaging/mocapsearch.spec"
tb=$SECONDS
PYTHONPATH="$STAGE" MS_STAGE="$STAGE" "$PY" -m PyInstaller --noconfirm --clean \
  --distpath "$OUT" --workpath "$WORK/pyinstaller" "$ROOT/packaging/mocapsearch.spec" \
  >"$WORK/pyinstaller.log" 2>&1 || { tail -40 "$WORK/pyinstaller.log" >&2; fail "pyinstaller (log: $WORK/pyinstaller.log)"; }
build_s=$((SECONDS - tb))
cp "$ROOT/packaging/mocapsearch.desktop" "$ROOT/resources/icon.svg" "$BUNDLE/"
EXE="$BUNDLE/mocapsearch"
[ -x "$EXE" ] || fail "no $EXE"
DEMO="$(find "$BUNDLE" -type d -path '*mocapsearch/resources/demo' | head -1)"
[ -n "$DEMO" ] && ls "$DEMO"/*.bvh >/dev/null || fail "no demo library inside the bundle"
[ -n "$(find "$BUNDLE" -path '*vispy/glsl/*' -name '*.glsl' | head -1)" ] || fail "vispy's GLSL files are not in the bundle"
echo "built in ${build_s} s: $(du -sh "$BUNDLE" | cut -f1) in $(find "$BUNDLE" -type f | wc -l) files"

if [ "$TEST" = 1 ]; then
  T="$(mktemp -d /tmp/mocapsearch-bundle.XXXXXX)"
  trap 'rm -rf "$T"' EXIT
  mkdir -p "$T/home"
  # A bare environment: nothing from the venv or the checkout can help the bundle along.
  bare() { env -i HOME="$T/home" PATH=/usr/bin:/bin LANG=C.UTF-8 ${DISPLAY:+DISPLAY=$DISPLAY} "$@"; }
  cd "$T"

  step "smoke test: --version, --help"
  bare "$EXE" --version
  bare "$EXE" --help | head -2

  step "smoke test: gui --screenshot on a virtual screen (the bundled demo library, indexed by the window)"
  rm -rf "$DEMO/.mocapsearch"
  bare xvfb-run -a -s "-screen 0 1600x1000x24" "$EXE" gui --screenshot "$T/shot.png" 2>&1 | tee "$T/gui.log"
  [ -f "$T/shot.png" ] || fail "no screenshot"
  grep -q "Traceback" "$T/gui.log" && fail "the window printed a traceback"
  "$PY" "$ROOT/packaging/check_png.py" "$T/shot.png" || fail "the screenshot is blank"
  cp "$T/shot.png" "$OUT/bundle-screenshot.png"
  rm -rf "$DEMO/.mocapsearch"   # ship the demo library unindexed, as in the wheel

  step "smoke test: index and query on a copy of the demo library (2 worker processes)"
  cp -r "$DEMO" "$T/demo"
  bare "$EXE" index "$T/demo" --jobs 2 -q
  [ -f "$T/demo/.mocapsearch/index.h5" ] || fail "no index beside the demo copy"
  bare "$EXE" query "$T/demo/wave-right-hand_slow-large.bvh" --library "$T/demo" --top 5 -q | tee "$T/query.txt"
  sed -n '3p' "$T/query.txt" | grep -q "wave-right-hand" || fail "the top result is not a right-hand wave"
  bare "$EXE" query "$T/demo/kick_fast-large.bvh" --library "$T/demo" --json --top 1 -q | grep -q '"results"' \
    || fail "query --json"
  bare "$EXE" info "$T/demo/jump_fast-small.bvh" | head -3
  step "PASS: bundle $BUNDLE ($(du -sh "$BUNDLE" | cut -f1), PyInstaller ${build_s} s)"
else
  step "built (not tested): $BUNDLE"
fi
