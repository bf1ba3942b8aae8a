#!/usr/bin/env bash
# The whole test suite: install Debian packages the tests need (mosquitto, chromium), the Python packages, then pytest.
# Playwright drives Debian's /usr/bin/chromium; no browser is downloaded ("playwright install" is never run).
# Usage: scripts/test.sh [--latest] [PYTEST ARGS...]   (no pytest args: also the wheel smoke test, scripts/wheel_smoke.sh;
#        ENCIRCLE_SKIP_WHEEL=1 skips it; ENCIRCLE_TEST_WORKERS=N sets the pytest-xdist workers, default 3, 0 = none)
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
wrc=0
logs="${TMPDIR:-/tmp}"
whole=0
[ $# -eq 0 ] && whole=1
if [ $whole = 1 ]; then
  # the whole suite: the linters and the type checker (configured in pyproject.toml) and the wheel smoke test
  # (build the wheel, install it into a fresh venv, run the demo and the YOLO path from it) run beside pytest;
  # their output follows pytest's
  echo "ruff check, ruff format --check, mypy; wheel smoke test (scripts/wheel_smoke.sh): beside pytest"
  (
    rc_l=0
    "$venv/bin/ruff" check -q . || rc_l=1
    "$venv/bin/ruff" format --check -q . || rc_l=1
    "$venv/bin/mypy" || rc_l=1
    exit $rc_l
  ) > "$logs/encircle-lint.log" 2>&1 &
  lint_pid=$!
  if [ "${ENCIRCLE_SKIP_WHEEL:-0}" != 1 ]; then
    bash scripts/wheel_smoke.sh > "$logs/encircle-wheel-smoke.log" 2>&1 &
    wheel_pid=$!
  fi
fi
# compile the numba kernels once (numba's on-disk cache), so that the workers load them instead of each compiling them
"$venv/bin/python" -c "from encircle.kernels import warmup; print(f'numba kernels compiled in {warmup(parallel=True):.0f} s')" || true
# the whole suite runs in ENCIRCLE_TEST_WORKERS pytest-xdist workers (default 3 on any machine: most of the time is
# real-time missions waiting on the clock; 0 = one process), each test module in one worker (tests/conftest.py),
# and prints the 25 slowest tests
# The ArduCopter SITL flight (tests/integration/test_sitl.py) then runs alone: its checks skip themselves when
# the machine is too loaded for the agents to keep their periods, which the workers beside it would cause.
xdist=()
workers="${ENCIRCLE_TEST_WORKERS:-3}"
sitl=tests/integration/test_sitl.py
if [ $whole = 1 ] && [ "$workers" != 0 ]; then
  xdist=(-n "$workers" --dist loadgroup --durations=25 --ignore="$sitl")
fi
"$venv/bin/python" -m pytest -q "${xdist[@]}" "$@"
rc=$?
if [ ${#xdist[@]} -gt 0 ]; then
  echo "the SITL flight, alone: $sitl"
  "$venv/bin/python" -m pytest -q "$sitl"
  src=$?
  [ $rc -eq 0 ] && rc=$src
fi
if [ $whole = 1 ]; then
  wait $lint_pid || lint_rc=1
  echo "ruff check, ruff format --check, mypy: $([ $lint_rc = 0 ] && echo passed || echo FAILED)"
  cat "$logs/encircle-lint.log"
  [ $rc -eq 0 ] && [ $lint_rc -ne 0 ] && rc=1
  if [ -n "${wheel_pid:-}" ]; then
    wait $wheel_pid || wrc=$?
    echo "wheel smoke test (scripts/wheel_smoke.sh):"
    tail -n 3 "$logs/encircle-wheel-smoke.log"
    if [ $wrc -ne 0 ]; then
      echo "wheel smoke test failed (exit $wrc); full log: $logs/encircle-wheel-smoke.log" >&2
      tail -n 40 "$logs/encircle-wheel-smoke.log" >&2
      [ $rc -eq 0 ] && rc=$wrc
    fi
  fi
fi
set -e
if [ $rc -eq 5 ]; then
  echo "no tests were collected" >&2
  exit 1
fi
exit $rc
