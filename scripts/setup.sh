#!/usr/bin/env bash
# Creates .venv (CPython >= 3.11) with ROS 2 Jazzy from PyPI wheels and every src/pprobot_* package
# installed in editable mode. Idempotent: when requirements.lock and the packages' setup files are
# unchanged since the last successful run, it only checks and returns (a few seconds).
# Needs: python3 >= 3.11 with venv and pip, and access to PyPI. Env: PYTHON (interpreter), VENV (path).
# The interpreter: PYTHON, else the distribution's /usr/bin/python3 when it is >= 3.11 with venv (the
# platform's interpreter, as ROS 2 uses it; on the project machine it runs the nodes' and the offline
# experiment's Python 12-20 % faster than the shared-libpython pyenv build first on PATH:
# bench/README.md, "The interpreter"), else python3 from PATH. A .venv built on another
# interpreter is rebuilt.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
if [[ -n ${PYTHON:-} ]]; then
    python=$PYTHON
elif /usr/bin/python3 -c 'import sys, venv, ensurepip; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    python=/usr/bin/python3
else
    python=python3
fi
venv=${VENV:-$root/.venv}

"$python" - <<'PY'
import sys
if sys.version_info < (3, 11):
    sys.exit(f"setup.sh: Python >= 3.11 needed, found {sys.version.split()[0]}")
PY

# Compiles the numba kernels, the plant's (pprobot_model.kernel) and the tracker's
# (pprobot_vision.tracker_kernel, for writable and read-only frames), into their caches next to
# the sources (src/pprobot_*/pprobot_*/__pycache__/*.nbi, *.nbc), so that no node or test process
# compiles them at start (about 30 s once after a fresh clone or a change of a kernel's source; a
# second when the caches are valid).
warm_kernel() {
    "$venv/bin/python" - <<'PY'
import time
t0 = time.perf_counter()
from pathlib import Path
from pprobot_model.ensemble import run_ensemble
from pprobot_model.experiment import load_experiment, run_experiment
setup = load_experiment(Path('config/experiments/paper.yaml'))
run_experiment(setup, 0.05)
run_ensemble([setup, setup.replace(seed=1)], 0.05)
from pprobot_model.camera import MarkerRenderer
from pprobot_vision.tracker import MarkerTracker
MarkerRenderer(setup.rig, seed=0)      # each loads its compiled passes at construction: the
MarkerTracker()                        # renderer's, the tracker's for writable and read-only frames
print(f'setup.sh: kernels compiled or loaded from their caches in {time.perf_counter() - t0:.1f} s')
PY
}

# the interpreter a venv runs on, resolved (a pyenv shim or a symlink to the binary itself)
base_of() {
    "$1" -c 'import os, sys; print(os.path.realpath(getattr(sys, "_base_executable", sys.executable)))'
}
base=$(base_of "$python")
stamp_of() {
    { echo "$base"; cat requirements.lock src/pprobot_*/setup.py src/pprobot_*/setup.cfg src/pprobot_*/package.xml; } \
        | sha256sum | cut -d' ' -f1
}
want=$(stamp_of)
stamp_file=$venv/.pprobot-setup-stamp
if [[ -x $venv/bin/python && $(base_of "$venv/bin/python" 2>/dev/null || true) != "$base" ]]; then
    echo "setup.sh: $venv runs on $(base_of "$venv/bin/python" 2>/dev/null || echo '?'), rebuilding it on $base"
    "$python" -m venv --clear "$venv"
fi
if [[ -x $venv/bin/python && -f $stamp_file && $(cat "$stamp_file") == "$want" ]]; then
    echo "setup.sh: $venv is up to date"
    warm_kernel
    exit 0
fi

if [[ ! -x $venv/bin/python ]]; then
    echo "setup.sh: creating $venv on $base"
    "$python" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check)
"${pip[@]}" install --quiet --upgrade pip setuptools wheel
# The packages are installed by uv (from PyPI, pinned here): 9 s where pip took 75 s on the
# project machine. uv reads none of pip's configuration, so pip's index settings (its files and
# PIP_* variables) are handed over, and every index counts alike, as in pip.
"${pip[@]}" install --quiet uv==0.13.15
uv_install() {
    "$venv/bin/python" - "$@" <<'PY'
import ast, os, subprocess, sys
listed = subprocess.run([sys.executable, '-m', 'pip', 'config', 'list'], capture_output=True,
                        text=True, check=True).stdout
rank = {'global': 0, 'install': 1, ':env:': 2}   # pip: the environment over install over global
settings = {}
for line in listed.splitlines():
    key, _, value = line.partition('=')
    section, _, name = key.rpartition('.')
    if section in rank and rank[section] >= settings.get(name, (-1, ''))[0]:
        settings[name] = (rank[section], ast.literal_eval(value))
setting = lambda name: settings.get(name, (0, ''))[1]
options = ['--index-strategy', 'unsafe-best-match']
for name in ('index-url', 'extra-index-url', 'find-links', 'constraint'):
    for value in setting(name).split():
        options += [f'--{name}', value]
if setting('no-index').lower() in ('1', 'true', 'yes', 'on'):
    options.append('--no-index')
env = dict(os.environ, **({'SSL_CERT_FILE': setting('cert')} if setting('cert') else {}))
uv = os.path.join(os.path.dirname(sys.executable), 'uv')
os.execve(uv, [uv, 'pip', 'install', '--quiet', '--compile-bytecode', '--python', sys.executable,
               *options, *sys.argv[1:]], env)
PY
}
uv_install -r requirements.lock
editables=()
for pkg in src/pprobot_*/; do editables+=(-e "$pkg"); done
uv_install --no-deps "${editables[@]}"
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
warm_kernel
echo "$want" > "$stamp_file"
