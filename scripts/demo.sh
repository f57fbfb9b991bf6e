#!/usr/bin/env bash
# The README's first command. On a fresh machine: sets up .venv (scripts/setup.sh), runs the
# paper's experiment (config/experiments/paper.yaml) on the ROS 2 node graph for 20 s while
# recording every topic (scripts/run_graph.sh --record), writes the report (pprobot report:
# metrics.json, Fig. 12/13-style plots, torques, loop statistics), decodes the bag with the
# independent mcap reader, prints the metrics and the paths of the bag and the plots.
#
# Two modes of time (README "Two modes of time"):
#   default     real time: the nodes keep the rig's 2 kHz on wall-clock deadlines, so how many
#               samples each stream gets depends on how the host schedules two virtual CPUs.
#   --lockstep  simulated time paced by the plant (run_graph.sh --lockstep): 20 simulated
#               seconds, whatever the host does; the result is that of
#               `pprobot experiment --vision rendered`, and the bag holds every tick.
#
# Exit 0 when the experiment's result holds: the graph ran and stopped cleanly,
# steady_state_error_px <= 0.6, the mcap reader agrees with rosbags and, with --lockstep, the
# bag holds every tick (2000 per simulated second on the 2 kHz streams). In real time a stream
# under 99.5 % of rate x duration prints a WARNING naming the stream, the machine's steal and
# load and the empty 2 kHz loop's figures (bench/floor.py, run then), and suggests --lockstep;
# with --strict it fails the demo instead.
#
# Needs: what scripts/setup.sh needs (python3 >= 3.11, PyPI), GNU coreutils, 2 free cores for
# real time (lockstep needs none).
# Usage: scripts/demo.sh [--lockstep] [--strict] [OUT_DIR] (default out/demo-<date-time>; must not exist)
# Env: DEMO_DURATION (s, default 20), DEMO_EXPERIMENT (default paper).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
lockstep=0
strict=0
out=
while [[ $# -gt 0 ]]; do
    case $1 in
        --lockstep) lockstep=1; shift ;;
        --strict) strict=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        -*) echo "demo: unknown option $1 (see --help)" >&2; exit 2 ;;
        *) [[ -z $out ]] || { echo "demo: one OUT_DIR only" >&2; exit 2; }; out=$1; shift ;;
    esac
done
out=${out:-out/demo-$(date +%Y%m%d-%H%M%S)}
duration=${DEMO_DURATION:-20}
experiment=${DEMO_EXPERIMENT:-paper}
if [[ -e $out ]]; then echo "demo: $out exists: not overwriting it" >&2; exit 2; fi

bash scripts/setup.sh
mkdir -p "$out"
out=$(cd "$out" && pwd)
bag=$out/bag
mode_args=()
mode=real-time
if [[ $lockstep == 1 ]]; then mode_args=(--lockstep); mode=lockstep; fi

steal_ticks() { awk '/^cpu /{print $9 + 0; s=0; for (i = 2; i <= 9; i++) s += $i; print s}' /proc/stat; }
read -r -d '' steal0 total0 < <(steal_ticks; printf '\0') || true
echo "demo: running the '$experiment' experiment on the graph ($mode) for $duration s, recording $bag"
bash scripts/run_graph.sh "${mode_args[@]}" --experiment "$experiment" --duration "$duration" \
    --record "$bag" --log-dir "$out/logs" --domain-id auto --health-timeout 30
read -r -d '' steal1 total1 < <(steal_ticks; printf '\0') || true
steal_percent=$(awk -v a="$steal0" -v b="$steal1" -v c="$total0" -v d="$total1" \
    'BEGIN { printf "%.2f", (d > c) ? 100 * (b - a) / (d - c) : 0 }')
load=$(cut -d' ' -f1-3 /proc/loadavg)

echo "demo: report"
"$root/.venv/bin/pprobot" report "$bag" --out "$out/report" --verify-mcap \
    --rig config/rig.yaml

floor=$out/platform.json
DEMO_LOCKSTEP=$lockstep DEMO_STRICT=$strict DEMO_DURATION_S=$duration DEMO_STEAL=$steal_percent \
DEMO_LOAD=$load DEMO_FLOOR=$floor DEMO_PYTHON=$root/.venv/bin/python DEMO_ROOT=$root \
"$root/.venv/bin/python" - "$out/report/metrics.json" "$bag" <<'PY'
import json
import os
import subprocess
import sys

m = json.load(open(sys.argv[1]))
lockstep, strict = os.environ['DEMO_LOCKSTEP'] == '1', os.environ['DEMO_STRICT'] == '1'
problems, warnings = [], []
sse = m.get('steady_state_error_px')
if sse is None or not sse <= 0.6:
    problems.append(f'steady_state_error_px = {sse} (want <= 0.6 px)')
if not m.get('bag_check', {}).get('agrees_with_rosbags'):
    problems.append('the mcap reader does not agree with rosbags')
if lockstep:
    # every tick of simulated time, once per stream (a resent tick may repeat: count stamps)
    from pprobot_tools.report import read_series
    s = read_series(sys.argv[2])
    ticks = int(round(float(os.environ['DEMO_DURATION_S']) / 0.0005))
    # the 2 kHz streams (ground_truth comes every ground_truth_period_s, 5 ms by default)
    for name, stamps in (('joint_states', s.stamp_ns.get('/pprobot/joint_states', [])),
                         ('motor_torques', s.tau_ns)):
        got = len(set(int(x) for x in stamps))
        print(f'demo: {name}: {got} ticks of {ticks} ({got / (ticks * 0.0005):.1f} per simulated second)')
        if got != ticks:
            problems.append(f'{name}: {got} distinct ticks in the bag, want {ticks}')
else:
    short = [(t, st) for t, st in m['streams'].items()
             if st.get('fraction_of_nominal') is not None and st['fraction_of_nominal'] < 0.995]
    if short:
        floor = os.environ['DEMO_FLOOR']
        try:
            with open(floor, 'w') as f:
                subprocess.run([os.environ['DEMO_PYTHON'], os.path.join(os.environ['DEMO_ROOT'],
                                'bench', 'floor.py'), '--duration', '3', '--mode', 'sleep'],
                               stdout=f, check=True, timeout=60)
            sleep = json.load(open(floor))['sleep']
            empty = (f'the empty 2 kHz loop just now: {sleep["periods_gt_1ms_per_1e5"]:.0f} periods '
                     f'> 1 ms per 1e5, p99 period deviation {sleep["period_deviation_us"]["p99"]:.0f} us')
        except Exception as exc:          # the warning must not hide the result
            empty = f'the empty-loop measurement failed ({exc})'
        for topic, st in short:
            warnings.append(f'{topic}: {st["count"]} messages, {100 * st["fraction_of_nominal"]:.2f} % '
                            f'of rate x duration (want >= 99.5 %)')
        warnings.append(f'machine during the run: steal {os.environ["DEMO_STEAL"]} %, load average '
                        f'{os.environ["DEMO_LOAD"]}; {empty}')
        warnings.append('the host did not give the real-time graph its two cores; for a result '
                        'that does not depend on the host run: scripts/demo.sh --lockstep')
        if strict:
            problems += warnings[:len(short)]
print(f'demo: steady_state_error_px = {sse:.3f} px' if sse is not None else 'demo: no metrics')
for w in warnings:
    print(f'demo: WARNING: {w}', file=sys.stderr)
for p in problems:
    print(f'demo: FAILED: {p}', file=sys.stderr)
sys.exit(1 if problems else 0)
PY

echo "demo: bag:     $bag"
echo "demo: metrics: $out/report/metrics.json"
for png in "$out"/report/*.png; do echo "demo: plot:    $png"; done
echo "demo: logs:    $out/logs"
echo "demo: ok"
