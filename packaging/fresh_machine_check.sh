#!/usr/bin/env bash
# Does the README's quick start work on a fresh machine? Clones the repository into an empty
# temporary folder, lays shared/ beside the clone the way CI does, and runs the README's two
# commands exactly as written, `./run` and `./run-tests`, with no display and no input.
# Reports each step's outcome and time; exits 0 only if all passed.
#
# Usage: packaging/fresh_machine_check.sh [REPO] [--shared DIR] [--cold-pip-cache] [--keep]
#   REPO              path or URL to clone (default: the repository this script lives in;
#                     a local path clones its committed HEAD: commit, or clone a branch, first)
#   --shared DIR      the shared data to copy beside the clone (default: $MOCAPSEARCH_SHARED,
#                     else ../shared beside this checkout); without it the real-data tests skip
#   --cold-pip-cache  download every Python package again (default: reuse pip's cache)
#   --keep            keep the temporary folder (it is kept anyway when a step fails)
#
# The clone gets its own settings and cache folders (XDG_CONFIG_HOME, XDG_CACHE_HOME), so the
# user's MocapSearch settings and indexes neither help nor suffer. HOME is left alone, since
# Python installs such as pyenv's live under it. It takes a few minutes (the test suite).
set -uo pipefail
HERE="$(cd "$(dirname "$0")/.." && pwd)"
REPO="" SHARED_SRC="${MOCAPSEARCH_SHARED:-}" COLD=0 KEEP=0
while [ $# -gt 0 ]; do
  case "$1" in
    --shared) SHARED_SRC="$2"; shift 2 ;;
    --cold-pip-cache) COLD=1; shift ;;
    --keep) KEEP=1; shift ;;
    -h|--help) sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "fresh_machine_check: unknown option $1" >&2; exit 2 ;;
    *) REPO="$1"; shift ;;
  esac
done
REPO="${REPO:-$HERE}"
[ -z "$SHARED_SRC" ] && [ -d "$HERE/../shared" ] && SHARED_SRC="$(cd "$HERE/../shared" && pwd)"

TMP="$(mktemp -d /tmp/mocapsearch-fresh.XXXXXX)"
CLONE="$TMP/mocapsearch"
LOG="$TMP/log"; mkdir -p "$LOG"
declare -a NAMES=() TIMES=() RESULTS=()
failed=0
t_all=$SECONDS

record() {  # name seconds ok|FAIL [detail]
  NAMES+=("$1"); TIMES+=("$2"); RESULTS+=("$3${4:+ ($4)}")
  [ "$3" = ok ] || failed=1
  printf '%-34s %5s s  %s\n' "$1" "$2" "$3${4:+ ($4)}"
}

# What a fresh machine's shell has: no display (so ./run takes its virtual-screen path), no
# input, CI=true as in CI, nothing of this checkout's venv or shared-data override.
fresh_env=(env -u DISPLAY -u WAYLAND_DISPLAY -u VIRTUAL_ENV -u MOCAPSEARCH_SHARED -u PYTHONPATH
           CI=true XDG_CONFIG_HOME="$TMP/config" XDG_CACHE_HOME="$TMP/cache")
if [ "$COLD" = 0 ]; then
  pip_cache="$(PIP_CACHE_DIR= python3 -m pip cache dir 2>/dev/null || echo "$HOME/.cache/pip")"
  fresh_env+=(PIP_CACHE_DIR="${PIP_CACHE_DIR:-$pip_cache}")
else
  fresh_env+=(PIP_CACHE_DIR="$TMP/pip-cache")
fi
PATH_NO_VENV="$(echo "$PATH" | tr ':' '\n' | grep -v -x -F "$HERE/.venv/bin" | paste -sd:)"
fresh_env+=(PATH="$PATH_NO_VENV")
mkdir -p "$TMP/config" "$TMP/cache"

echo "fresh_machine_check: $REPO -> $CLONE"
echo

t=$SECONDS
if git clone --quiet "$REPO" "$CLONE" >"$LOG/clone.txt" 2>&1; then
  record "git clone" $((SECONDS - t)) ok "$(git -C "$CLONE" log -1 --format='%h %s' | cut -c1-50)"
else
  record "git clone" $((SECONDS - t)) FAIL "$(tail -1 "$LOG/clone.txt")"
fi

if [ "$failed" = 0 ]; then
  t=$SECONDS
  if [ -n "$SHARED_SRC" ] && [ -d "$SHARED_SRC" ]; then
    # As CI lays it: a copy beside the clone, without write bits; the tests find ../shared.
    cp -r "$SHARED_SRC" "$TMP/shared" && chmod -R a-w "$TMP/shared"
    record "shared/ beside the clone" $((SECONDS - t)) ok "$(du -sh "$TMP/shared" | cut -f1) from $SHARED_SRC"
  else
    record "shared/ beside the clone" 0 ok "none found: the real-data tests will skip"
  fi

  # ./run: sets up, opens the window on a virtual screen, saves a screenshot, exits.
  t=$SECONDS
  (cd "$CLONE" && "${fresh_env[@]}" ./run </dev/null) >"$LOG/run.txt" 2>&1
  rc=$?; secs=$((SECONDS - t))
  shot="$CLONE/mocapsearch-demo.png"
  if [ $rc -ne 0 ]; then
    record "./run" $secs FAIL "exit $rc"
  elif [ ! -s "$shot" ]; then
    record "./run" $secs FAIL "exit 0 but no $shot"
  elif ! "$CLONE/.venv/bin/python" "$HERE/packaging/check_png.py" "$shot" >"$LOG/check_png.txt" 2>&1; then
    record "./run" $secs FAIL "$(tail -1 "$LOG/check_png.txt")"
  else
    record "./run" $secs ok "exit 0, screenshot $(sed -n 's/.*: \([0-9]*x[0-9]*\), \([0-9]*\) colours.*/\1, \2 colours/p' "$LOG/check_png.txt")"
    cp "$shot" "$TMP/mocapsearch-demo.png"
  fi

  # ./run-tests: sets up the test extras, runs the whole suite under Xvfb.
  t=$SECONDS
  (cd "$CLONE" && "${fresh_env[@]}" ./run-tests </dev/null) >"$LOG/run-tests.txt" 2>&1
  rc=$?; secs=$((SECONDS - t))
  summary="$(grep -E '^=+ .*(passed|failed|error|no tests ran).* =+$' "$LOG/run-tests.txt" | tail -1 | tr -d '=' | sed 's/^ *//; s/ *$//')"
  if [ $rc -eq 0 ]; then record "./run-tests" $secs ok "${summary:-exit 0}"
  else record "./run-tests" $secs FAIL "exit $rc${summary:+, $summary}"; fi
fi

echo
total=$((SECONDS - t_all))
if [ "$failed" = 0 ]; then
  echo "fresh_machine_check: PASS in ${total} s"
  [ "$KEEP" = 1 ] && echo "kept: $TMP" || { chmod -R u+w "$TMP" 2>/dev/null; rm -rf "$TMP"; }
  exit 0
fi
echo "fresh_machine_check: FAIL in ${total} s; logs in $LOG:"
for f in "$LOG"/*.txt; do echo "--- $f (last lines)"; tail -15 "$f"; done
exit 1
