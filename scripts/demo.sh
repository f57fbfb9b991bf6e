#!/usr/bin/env bash
# The README's first command. On a fresh machine: sets up .venv (scripts/setup.sh), runs the
# paper's experiment (config/experiments/paper.yaml) on the ROS 2 node graph for 20 s while
# recording every topic (scripts/run_graph.sh --record), writes the report (pprobot report:
# metrics.json, Fig. 12/13-style plots, torques, loop statistics), decodes the bag with the
# independent mcap reader, prints the metrics and the paths of the bag and the plots.
#
# Exit 0 only if it worked: the graph ran and stopped cleanly, steady_state_error_px <= 0.6 and
# every stream in the bag has >= 99.5 % of rate x duration messages.
#
# Needs: what scripts/setup.sh needs (python3 >= 3.11, PyPI), GNU coreutils, 2 free cores.
# Usage: scripts/demo.sh [OUT_DIR] (default out/demo-<date-time>; must not exist)
# Env: DEMO_DURATION (s, default 20), DEMO_EXPERIMENT (default paper).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
out=${1:-out/demo-$(date +%Y%m%d-%H%M%S)}
duration=${DEMO_DURATION:-20}
experiment=${DEMO_EXPERIMENT:-paper}
if [[ -e $out ]]; then echo "demo: $out exists: not overwriting it" >&2; exit 2; fi

bash scripts/setup.sh
mkdir -p "$out"
out=$(cd "$out" && pwd)
bag=$out/bag

echo "demo: running the '$experiment' experiment on the graph for $duration s, recording $bag"
bash scripts/run_graph.sh --experiment "$experiment" --duration "$duration" --record "$bag" \
    --log-dir "$out/logs" --domain-id auto --health-timeout 30

echo "demo: report"
"$root/.venv/bin/pprobot" report "$bag" --out "$out/report" --verify-mcap \
    --rig config/rig.yaml

"$root/.venv/bin/python" - "$out/report/metrics.json" <<'PY'
import json
import sys

m = json.load(open(sys.argv[1]))
problems = []
sse = m.get('steady_state_error_px')
if sse is None or not sse <= 0.6:
    problems.append(f'steady_state_error_px = {sse} (want <= 0.6 px)')
for topic, s in m['streams'].items():
    frac = s.get('fraction_of_nominal')
    if frac is not None and frac < 0.995:
        problems.append(f'{topic}: {s["count"]} messages, {100 * frac:.2f} % of rate x duration '
                        f'(want >= 99.5 %)')
if not m.get('bag_check', {}).get('agrees_with_rosbags'):
    problems.append('the mcap reader does not agree with rosbags')
print(f'demo: steady_state_error_px = {sse:.3f} px' if sse is not None else 'demo: no metrics')
for p in problems:
    print(f'demo: FAILED: {p}', file=sys.stderr)
sys.exit(1 if problems else 0)
PY

echo "demo: bag:     $bag"
echo "demo: metrics: $out/report/metrics.json"
for png in "$out"/report/*.png; do echo "demo: plot:    $png"; done
echo "demo: logs:    $out/logs"
echo "demo: ok"
