#!/usr/bin/env bash
# The main job: install what is needed, then run the paper's mission end to end on the built-in defaults.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
bash scripts/setup_env.sh fast
exec .venv/bin/encircle demo "$@"
