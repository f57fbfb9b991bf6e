#!/usr/bin/env bash
# Runs the pprobot test suite: sets up .venv when needed (scripts/setup.sh), then pytest.
# Extra arguments go to pytest (e.g. scripts/test.sh -k kinematics -x).
# Needs: what scripts/setup.sh needs. Exit: pytest's exit code.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/setup.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec "$root/.venv/bin/python" -m pytest "$@"
