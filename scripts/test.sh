#!/usr/bin/env bash
# The whole test suite: install Debian packages the tests need (mosquitto, chromium), the Python packages, then pytest.
# Playwright drives Debian's /usr/bin/chromium; no browser is downloaded ("playwright install" is never run).
# Usage: scripts/test.sh [--latest] [PYTEST ARGS...]   (no pytest args: also the wheel smoke test, scripts/wheel_smoke.sh;
#        ENCIRCLE_SKIP_WHEEL=1 skips it)
#   default   Python packages pinned by requirements/lock.txt, in .venv (what CI runs)
#   --latest  the newest releases pyproject.toml allows, in .venv-latest (what a new user gets today), to find drift
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
setup_flag=()
venv=.venv
if [ "${1:-}" = "--latest" ]; then
  setup_flag=(--latest)
  venv=.venv-latest
  shift
fi
need_apt=()
command -v mosquitto >/dev/null 2>&1 || [ -x /usr/sbin/mosquitto ] || need_apt+=(mosquitto)
command -v chromium >/dev/null 2>&1 || [ -x /usr/bin/chromium ] || need_apt+=(chromium)   # browser tests (Playwright drives it)
command -v socat >/dev/null 2>&1 || need_apt+=(socat)   # the serial-link test: a pty pair between an agent and its ArduCopter SITL
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "missing Debian packages: ${need_apt[*]} (run: sudo apt-get install ${need_apt[*]})" >&2
  fi
fi
# the broker tests start their own mosquitto; make sure the Debian service is not squatting a port
export PATH="$PATH:/usr/sbin"
bash scripts/setup_env.sh "${setup_flag[@]}" test,qp,fast,ray,lint,docs   # ray: the local-Ray-cluster tests; lint: ruff + mypy; docs: mkdocs
[ ${#setup_flag[@]} -gt 0 ] && "$venv/bin/python" -m pip list --format=freeze 2>/dev/null | grep -E "^(numpy|scipy|pydantic|numba|ray|paho-mqtt|onnxruntime|opencv-python-headless)==" | tr '\n' ' ' && echo
set +e
lint_rc=0
if [ $# -eq 0 ]; then
  # the whole suite: the linters and the type checker first (configured in pyproject.toml)
  echo "ruff check, ruff format --check, mypy"
  "$venv/bin/ruff" check -q . || lint_rc=1
  "$venv/bin/ruff" format --check -q . || lint_rc=1
  "$venv/bin/mypy" || lint_rc=1
fi
"$venv/bin/python" -m pytest -q "$@"
rc=$?
[ $rc -eq 0 ] && [ $lint_rc -ne 0 ] && rc=1
set -e
if [ $rc -eq 5 ]; then
  echo "no tests were collected" >&2
  exit 1
fi
if [ $# -eq 0 ] && [ "${ENCIRCLE_SKIP_WHEEL:-0}" != 1 ]; then
  # the whole suite: also build the wheel and run the demo and the YOLO path from a fresh install of it
  echo "wheel smoke test (scripts/wheel_smoke.sh)"
  set +e
  bash scripts/wheel_smoke.sh > "${TMPDIR:-/tmp}/encircle-wheel-smoke.log" 2>&1
  wrc=$?
  set -e
  tail -n 3 "${TMPDIR:-/tmp}/encircle-wheel-smoke.log"
  if [ $wrc -ne 0 ]; then
    echo "wheel smoke test failed (exit $wrc); full log: ${TMPDIR:-/tmp}/encircle-wheel-smoke.log" >&2
    tail -n 40 "${TMPDIR:-/tmp}/encircle-wheel-smoke.log" >&2
    [ $rc -eq 0 ] && rc=$wrc
  fi
fi
exit $rc
