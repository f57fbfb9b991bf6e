#!/usr/bin/env bash
# Creates .venv (CPython >= 3.11) with ROS 2 Jazzy from PyPI wheels and every src/pprobot_* package
# installed in editable mode. Idempotent: when requirements.lock and the packages' setup files are
# unchanged since the last successful run, it only checks and returns (a few seconds).
# Needs: python3 >= 3.11 with venv and pip, and access to PyPI. Env: PYTHON (interpreter), VENV (path).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
python=${PYTHON:-python3}
venv=${VENV:-$root/.venv}

"$python" - <<'PY'
import sys
if sys.version_info < (3, 11):
    sys.exit(f"setup.sh: Python >= 3.11 needed, found {sys.version.split()[0]}")
PY

stamp_of() {
    cat requirements.lock src/pprobot_*/setup.py src/pprobot_*/setup.cfg src/pprobot_*/package.xml \
        | sha256sum | cut -d' ' -f1
}
want=$(stamp_of)
stamp_file=$venv/.pprobot-setup-stamp
if [[ -x $venv/bin/python && -f $stamp_file && $(cat "$stamp_file") == "$want" ]]; then
    echo "setup.sh: $venv is up to date"
    exit 0
fi

if [[ ! -x $venv/bin/python ]]; then
    echo "setup.sh: creating $venv"
    "$python" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check)
"${pip[@]}" install --quiet --upgrade pip setuptools wheel
"${pip[@]}" install --quiet -r requirements.lock
editables=()
for pkg in src/pprobot_*/; do editables+=(-e "$pkg"); done
"${pip[@]}" install --quiet --no-deps "${editables[@]}"
# Smoke check: the RMW loads and a node can be created (fails loudly if the fastrtps extra is missing).
"$venv/bin/python" - <<'PY'
import rclpy
rclpy.init()
node = rclpy.create_node('pprobot_setup_check')
node.destroy_node()
rclpy.shutdown()
import cv2, numpy, rosbags, pprobot_model  # noqa: F401
print('setup.sh: rclpy', rclpy.get_rmw_implementation_identifier(), 'ok')
PY
echo "$want" > "$stamp_file"
