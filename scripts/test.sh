#!/usr/bin/env bash
# Runs the pprobot test suite: sets up .venv when needed (scripts/setup.sh), then pytest in two
# phases:
#   1. the tests that start no node (pytest -m "not node"), on every core with pytest-xdist
#      (-n auto --dist loadfile: the tests of one file on one worker);
#   2. the node tests (-m node), one at a time, alone on the machine: their real-time loops
#      would compete with the first phase's computations for the cores.
# Extra arguments go to pytest, to both phases (e.g. scripts/test.sh tests/model -k kinematics -x).
# Arguments that choose the markers themselves (-m) make it one phase: pytest "$@" as given.
# Needs: what scripts/setup.sh needs. Exit: 0 when every phase passed or found nothing to run
# (pytest's 5) and one ran tests; else the first failing phase's pytest exit code.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/setup.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
pytest=("$root/.venv/bin/python" -m pytest)
for arg in "$@"; do
    if [[ $arg == -m || $arg == -m* || $arg == --markexpr* ]]; then
        exec "${pytest[@]}" "$@"
    fi
done
codes=()
echo "test.sh: phase 1 of 2, the tests that start no node, on every core"
"${pytest[@]}" -m 'not node' -n auto --dist loadfile "$@" && codes+=(0) || codes+=($?)
echo "test.sh: phase 2 of 2, the node tests, one at a time"
"${pytest[@]}" -m node "$@" && codes+=(0) || codes+=($?)
echo "test.sh: pytest exit codes ${codes[0]} (no node), ${codes[1]} (node)"
for code in "${codes[@]}"; do
    if (( code != 0 && code != 5 )); then exit "$code"; fi
done
if (( codes[0] == 5 && codes[1] == 5 )); then exit 5; fi
exit 0
