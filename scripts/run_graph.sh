#!/usr/bin/env bash
# Starts the pprobot graph without launch files: plant_node, tracker_node, controller_node and
# reference_node (or a subset), each with the parameter files of a configuration directory
# (rig.yaml, plant.yaml, controller.yaml, reference.yaml, vision.yaml, those present, in that order) and an optional
# experiment overlay applied last; optionally records a bag (pprobot record). Runs for --duration
# seconds or until Ctrl-C / SIGTERM, then stops every process it started, by id, newest first:
# SIGINT, then SIGTERM, then SIGKILL after grace periods.
#
# Each node runs through `ros2 run <pkg> <exe>` when a ROS 2 installation is sourced (ros2 on
# PATH), else through the executable of the virtual environment (.venv/bin, or --venv). One log
# file per process in the log directory, plus `pids` (name and process id of every process
# started) and `env.sh` (the ROS environment of the run, to source in another shell).
#
# Two modes of time. Real time (default): the nodes pace themselves on wall-clock deadlines, as
# the rig does, and --duration counts wall-clock seconds. --lockstep: config/lockstep.yaml goes
# last, the plant owns simulated time (/clock) and steps a tick only when the controller's torque
# for it has arrived; --duration then counts simulated seconds (the plant stops itself after
# them, printing the real-time factor) and the recorder subscribes reliably (every tick in the
# bag). A lockstep run computes what `pprobot experiment --vision rendered` computes.
#
# Health check: within --health-timeout seconds every node started must publish its streams
# (pprobot health); otherwise everything is stopped and the failing node is named. During the
# run, a process that exits ends the run: everything is stopped and the script exits non-zero
# naming it.
#
# Needs: bash, GNU coreutils >= 8.31 (setsid, env --default-signal), a set-up .venv (scripts/setup.sh) or a sourced ROS 2 Jazzy with the pprobot
# packages built (colcon). Exit: 0 ok; 1 a node failed the health check or died during the run;
# 2 bad usage; 3 a process had to be terminated or killed at the stop.
#
# Usage: scripts/run_graph.sh [options]
#   --config-dir DIR       parameter files (default: config/ of this repository)
#   --experiment FILE|NAME overlay applied last (NAME: DIR/experiments/NAME.yaml), e.g. paper
#   --duration S           run for S seconds (simulated seconds with --lockstep; default: until Ctrl-C)
#   --lockstep             lockstep simulated time (see above)
#   --record BAG           record every /pprobot topic and /diagnostics into BAG (must not exist)
#   --storage mcap|sqlite3 storage of the bag (default mcap)
#   --log-dir DIR          log files (default: log/run_graph/<date-time>)
#   --no-plant --no-tracker --no-controller --no-reference
#                          do not start that node (a real rig or `pprobot play` provides its topics)
#   --domain-id N|auto     ROS_DOMAIN_ID of the run (default 42; auto: derived from the process id)
#   --network              discover over the network (default: this host only)
#   --udp                  this host only, over UDP on the loopback without shared memory
#                          (config/fastdds-udp.xml: a SIGKILLed process stalled its peers at 0 of
#                          120 kills, against 2 of 120 over shared memory; README.md); not with
#                          --network (there, export FASTDDS_BUILTIN_TRANSPORTS=UDPv4)
#   --health-timeout S     seconds for every node to publish (default 10)
#   --venv DIR             virtual environment whose executables to use (default .venv)
#   --ros-arg ARG          extra argument for every node after --ros-args (repeatable)
#   --view [PORT]          also start robot_markers_node and `pprobot view` (Foxglove WebSocket
#                          server on ws://127.0.0.1:PORT, default 8765) once the nodes are healthy
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

config_dir=$root/config
experiment=
duration=
record=
storage=mcap
log_dir=
domain_id=42
network=0
udp=0
health_timeout=10
venv=$root/.venv
extra_ros_args=()
lockstep=0
view_port=
declare -A enabled=([plant]=1 [tracker]=1 [controller]=1 [reference]=1)

die_usage() { echo "run_graph: $*" >&2; exit 2; }
need_value() { [[ $# -ge 2 && -n $2 ]] || die_usage "$1 needs a value"; }

while [[ $# -gt 0 ]]; do
    case $1 in
        --config-dir) need_value "$@"; config_dir=$2; shift 2 ;;
        --experiment) need_value "$@"; experiment=$2; shift 2 ;;
        --duration) need_value "$@"; duration=$2; shift 2 ;;
        --lockstep) lockstep=1; shift ;;
        --record) need_value "$@"; record=$2; shift 2 ;;
        --storage) need_value "$@"; storage=$2; shift 2 ;;
        --log-dir) need_value "$@"; log_dir=$2; shift 2 ;;
        --no-plant|--no-tracker|--no-controller|--no-reference) enabled[${1#--no-}]=0; shift ;;
        --domain-id) need_value "$@"; domain_id=$2; shift 2 ;;
        --network) network=1; shift ;;
        --udp) udp=1; shift ;;
        --health-timeout) need_value "$@"; health_timeout=$2; shift 2 ;;
        --venv) need_value "$@"; venv=$2; shift 2 ;;
        --ros-arg) need_value "$@"; extra_ros_args+=("$2"); shift 2 ;;
        --view) if [[ ${2:-} =~ ^[0-9]+$ ]]; then view_port=$2; shift 2; else view_port=8765; shift; fi ;;
        -h|--help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) die_usage "unknown option $1 (see --help)" ;;
    esac
done

is_number() { [[ $1 =~ ^[0-9]+([.][0-9]+)?$ ]]; }
[[ -z $duration ]] || is_number "$duration" || die_usage "--duration must be a number of seconds"
is_number "$health_timeout" || die_usage "--health-timeout must be a number of seconds"
[[ $storage == mcap || $storage == sqlite3 ]] || die_usage "--storage must be mcap or sqlite3"
[[ $udp == 0 || $network == 0 ]] || \
    die_usage "--udp is this host only: with --network, export FASTDDS_BUILTIN_TRANSPORTS=UDPv4"
[[ -d $config_dir ]] || die_usage "no configuration directory $config_dir"
config_dir=$(cd "$config_dir" && pwd)
if [[ $domain_id == auto ]]; then domain_id=$(( 1 + $$ % 100 )); fi
[[ $domain_id =~ ^[0-9]+$ && $domain_id -le 232 ]] || die_usage "--domain-id must be 0..232 or auto"
params=()
for f in rig.yaml plant.yaml controller.yaml reference.yaml vision.yaml; do
    [[ -f $config_dir/$f ]] && params+=(--params-file "$config_dir/$f")
done
[[ ${#params[@]} -gt 0 ]] || die_usage "no parameter files in $config_dir"
if [[ -n $experiment ]]; then
    [[ -f $experiment ]] || experiment=$config_dir/experiments/${experiment%.yaml}.yaml
    [[ -f $experiment ]] || die_usage "no experiment file $experiment"
    params+=(--params-file "$(cd "$(dirname "$experiment")" && pwd)/$(basename "$experiment")")
fi
if [[ -n $record && -e $record ]]; then die_usage "$record exists: not overwriting it"; fi
log_dir=${log_dir:-$root/log/run_graph/$(date +%Y%m%d-%H%M%S)}
mkdir -p "$log_dir"
log_dir=$(cd "$log_dir" && pwd)
record_args=()
if [[ $lockstep == 1 ]]; then
    [[ -f $config_dir/lockstep.yaml ]] || die_usage "no $config_dir/lockstep.yaml"
    # the run's own overlay: the plant stops after --duration simulated seconds and waits for
    # the recorder too before tick 0
    {
        echo "/**/plant:"
        echo "  ros__parameters:"
        echo "    stop_after_s: ${duration:-0.0}"
        echo "    lockstep_start_subscribers: $(( ${#record} > 0 ? 2 : 1 ))"
    } > "$log_dir/lockstep-run.yaml"
    params+=(--params-file "$config_dir/lockstep.yaml" --params-file "$log_dir/lockstep-run.yaml")
    record_args=(--lockstep)
fi

# --- environment of every process: own domain, local-host discovery unless --network --------
export ROS_DOMAIN_ID=$domain_id
unset ROS_LOCALHOST_ONLY
if [[ $network == 1 ]]; then export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
else export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; fi
export PYTHONUNBUFFERED=1
if [[ $udp == 1 ]]; then
    # the profile keeps every participant on 127.0.0.1; LOCALHOST would add shared memory
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
    export FASTRTPS_DEFAULT_PROFILES_FILE=$root/config/fastdds-udp.xml
else
    # the rig's Fast DDS profile (fast re-discovery: see config/fastdds.xml) unless one is set
    export FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-$root/config/fastdds.xml}
fi
printf 'export ROS_DOMAIN_ID=%s\nexport ROS_AUTOMATIC_DISCOVERY_RANGE=%s\nexport FASTRTPS_DEFAULT_PROFILES_FILE=%s\n' \
    "$ROS_DOMAIN_ID" "$ROS_AUTOMATIC_DISCOVERY_RANGE" "$FASTRTPS_DEFAULT_PROFILES_FILE" > "$log_dir/env.sh"

declare -A package=([plant]=pprobot_sim [tracker]=pprobot_vision [controller]=pprobot_control
                    [reference]=pprobot_control)
command_of() {  # command_of NAME EXE -> the array `cmd`
    if command -v ros2 > /dev/null 2>&1; then
        cmd=(ros2 run "${package[$1]}" "$2")
    elif [[ -x $venv/bin/$2 ]]; then
        cmd=("$venv/bin/$2")
    else
        echo "run_graph: $2 not found (no ros2 on PATH, not in $venv/bin)" >&2; return 1
    fi
}
pprobot_cmd() {
    if [[ -x $venv/bin/pprobot ]]; then cmd=("$venv/bin/pprobot")
    elif command -v ros2 > /dev/null 2>&1; then cmd=(ros2 run pprobot_tools pprobot)
    else echo "run_graph: pprobot not found" >&2; return 1; fi
}

# --- process bookkeeping ----------------------------------------------------------------------
names=()          # in start order
declare -A pid_of=() status_of=()
stopping=0

# Ctrl-C reaches every process of the script's group, so the bookkeeping below runs no child
# process (bash builtins only) and every `sleep` tolerates being interrupted.
alive() {  # alive PID: running (not exited, not a zombie)
    local stat state
    { read -r stat < "/proc/$1/stat"; } 2> /dev/null || return 1
    state=${stat##*) }
    state=${state%% *}
    [[ -n $state && $state != Z ]]
}

now_us() { echo "${EPOCHREALTIME/[.,]/}"; }
nap() { sleep "$1" 2> /dev/null || true; }

# A background command of a non-interactive shell starts with SIGINT ignored (POSIX); Python then
# installs no KeyboardInterrupt handler. `env --default-signal=INT` (coreutils >= 8.31) restores it.
start() {  # start NAME COMMAND...: own process group (setsid), log file, recorded id
    local name=$1; shift
    setsid env --default-signal=INT "$@" > "$log_dir/$name.log" 2>&1 < /dev/null &
    pid_of[$name]=$!
    names+=("$name")
    echo "$name ${pid_of[$name]}" >> "$log_dir/pids"
    echo "run_graph: started $name (pid ${pid_of[$name]}): $*"
}

reap() {  # reap NAME: collect the exit status of an exited process (once)
    local name=$1 rc=0
    [[ -n ${status_of[$name]:-} ]] && return 0
    wait "${pid_of[$name]}" 2> /dev/null || rc=$?
    status_of[$name]=$rc
}

signal_group() {  # signal_group SIG NAME: only while the group's leader is ours and unreaped
    local pid=${pid_of[$2]}
    [[ -z ${status_of[$2]:-} ]] || return 0
    kill -s "$1" -- "-$pid" 2> /dev/null || kill -s "$1" "$pid" 2> /dev/null || true
}

wait_gone() {  # wait_gone SECONDS NAME...: true once none is alive
    local deadline=$(( $(now_us) + ${1%.*} * 1000000 )) n any
    shift
    while :; do
        any=0
        for n in "$@"; do if alive "${pid_of[$n]}"; then any=1; fi; done
        [[ $any == 0 ]] && return 0
        [[ $(now_us) -lt $deadline ]] || return 1
        nap 0.1
    done
}

escalated=()
stop_all() {  # newest first: SIGINT, 5 s, SIGTERM, 3 s, SIGKILL (the recorder last: started first)
    [[ $stopping == 1 ]] && return 0
    stopping=1
    local i n sig grace running
    for (( i=${#names[@]}-1; i>=0; i-- )); do
        n=${names[$i]}
        alive "${pid_of[$n]}" || { reap "$n"; continue; }
        for sig in INT TERM KILL; do
            signal_group "$sig" "$n"
            case $sig in INT) grace=5 ;; TERM) grace=3 ;; KILL) grace=2 ;; esac
            if wait_gone "$grace" "$n"; then break; fi
            [[ $sig == KILL ]] || { echo "run_graph: $n ignored SIG$sig" >&2; escalated+=("$n"); }
        done
        reap "$n"
        echo "run_graph: stopped $n (exit ${status_of[$n]})"
    done
    # anything left in the groups (children of ros2 run) goes too
    for n in "${names[@]}"; do kill -s KILL -- "-${pid_of[$n]}" 2> /dev/null || true; done
}

interrupted=0
trap 'interrupted=1' INT TERM
trap 'stop_all' EXIT

gone=
died() {  # died: set `gone` to the names of started processes that are no longer alive
    local n out=()
    for n in "${names[@]}"; do alive "${pid_of[$n]}" || out+=("$n"); done
    gone="${out[*]:-}"
}

report_dead() {  # report_dead NAME...: reap them and print their exit codes and logs
    local n
    for n in "$@"; do
        reap "$n"
        echo "run_graph: $n exited with code ${status_of[$n]}; log: $log_dir/$n.log" >&2
        tail -n 5 "$log_dir/$n.log" | sed "s/^/run_graph:   $n: /" >&2
    done
}

fail() {  # fail MESSAGE...: stop everything, print, exit 1
    stop_all
    echo "run_graph: FAILED: $*" >&2
    exit 1
}

# --- start ------------------------------------------------------------------------------------
echo "run_graph: ROS_DOMAIN_ID=$ROS_DOMAIN_ID discovery=$ROS_AUTOMATIC_DISCOVERY_RANGE" \
    "profile=$FASTRTPS_DEFAULT_PROFILES_FILE logs=$log_dir"
if [[ -n $record ]]; then
    pprobot_cmd
    start recorder "${cmd[@]}" record "$record" --storage "$storage" "${record_args[@]}"
    # the recorder subscribes before the first node publishes
    for _ in $(seq 100); do
        if grep -q 'topics subscribed' "$log_dir/recorder.log" 2> /dev/null; then break; fi
        alive "${pid_of[recorder]}" || break
        nap 0.1
    done
    alive "${pid_of[recorder]}" || { report_dead recorder; fail "recorder exited at start"; }
fi
ros_args=(--ros-args "${params[@]}" "${extra_ros_args[@]}")
nodes=()
for n in plant tracker controller reference; do
    [[ ${enabled[$n]} == 1 ]] || continue
    command_of "$n" "${n}_node" || fail "cannot start $n"
    start "$n" "${cmd[@]}" "${ros_args[@]}"
    nodes+=("$n")
done

# --- health check -----------------------------------------------------------------------------
if [[ ${#nodes[@]} -gt 0 ]]; then
    pprobot_cmd
    health_out=$log_dir/health.log
    setsid env --default-signal=INT "${cmd[@]}" health --nodes "${nodes[@]}" --timeout "$health_timeout" \
        > "$health_out" 2>&1 < /dev/null &
    health_pid=$!
    plant_done() {  # lockstep: the plant ended its run (stop_after_s) with code 0
        [[ $lockstep == 1 && $gone == plant ]] || return 1
        reap plant
        [[ ${status_of[plant]} == 0 ]]
    }
    while alive "$health_pid"; do
        died
        if plant_done; then
            kill -s TERM -- "-$health_pid" 2> /dev/null || true
            break
        fi
        if [[ -n $gone || $interrupted == 1 ]]; then
            kill -s TERM -- "-$health_pid" 2> /dev/null || true
            wait "$health_pid" 2> /dev/null || true
            cat "$health_out" || true
            if [[ -n $gone ]]; then
                # shellcheck disable=SC2086
                report_dead $gone
                fail "$gone exited during start-up"
            fi
            echo "run_graph: interrupted during the health check"
            exit 0   # EXIT trap stops everything
        fi
        nap 0.1
    done
    health_rc=0
    wait "$health_pid" || health_rc=$?
    cat "$health_out" || true
    if plant_done; then
        health_rc=0      # a short lockstep run may end before the check does
    fi
    if [[ $health_rc != 0 ]]; then
        bad=$(sed -n 's/^unhealthy: \([a-z]*\):.*/\1/p' "$health_out" | tr '\n' ' ') || true
        died
        # shellcheck disable=SC2086
        [[ -z $gone ]] || report_dead $gone
        fail "health check failed: ${gone:+exited: $gone; }not publishing: ${bad:-unknown}"
    fi
    if [[ -n $record ]] && ! plant_done; then
        # the recorder must receive what the nodes publish (DDS discovery can lag under load)
        read -r -a streams <<< "$(sed -n 's/^healthy: [a-z]*: \(.*\) (after .*/\1/p' "$health_out" \
            | tr '\n' ' ')" || true
        deadline_us=$(( $(now_us) + ${health_timeout%.*} * 1000000 ))
        while :; do
            missing=()
            for t in "${streams[@]}"; do
                grep -qF "first message on $t" "$log_dir/recorder.log" || missing+=("$t")
            done
            [[ ${#missing[@]} == 0 ]] && break
            alive "${pid_of[recorder]}" || { report_dead recorder; fail "recorder died"; }
            [[ $interrupted == 0 ]] || exit 0
            [[ $(now_us) -lt $deadline_us ]] || fail "recorder receives nothing on ${missing[*]}"
            nap 0.1
        done
        echo "run_graph: recorder receives ${streams[*]}"
    fi
fi
if [[ -n $view_port ]]; then
    command_of_tool() { if command -v ros2 > /dev/null 2>&1; then cmd=(ros2 run pprobot_tools "$1")
        elif [[ -x $venv/bin/$1 ]]; then cmd=("$venv/bin/$1")
        else echo "run_graph: $1 not found" >&2; return 1; fi; }
    command_of_tool robot_markers_node || fail "cannot start robot_markers"
    start robot_markers "${cmd[@]}" "${ros_args[@]}"
    pprobot_cmd
    start viewer "${cmd[@]}" view --port "$view_port"
    for _ in $(seq 100); do
        if grep -q '^view: serving' "$log_dir/viewer.log" 2> /dev/null; then break; fi
        alive "${pid_of[viewer]}" || { report_dead viewer; fail "pprobot view exited at start"; }
        nap 0.1
    done
    echo "run_graph: Foxglove: ws://127.0.0.1:$view_port (layout: $root/config/foxglove_layout.json)"
fi
echo "run_graph: all up: ${names[*]}${duration:+ (running ${duration} s)}"

# --- run (the duration counts from here) ------------------------------------------------------
if [[ $lockstep == 1 && -n $duration && ${enabled[plant]} == 1 ]]; then
    # the plant ends the run after --duration simulated seconds; the others are stopped after it
    while [[ $interrupted == 0 ]]; do
        died
        if [[ " $gone " == *" plant "* ]]; then
            reap plant
            [[ ${status_of[plant]} == 0 ]] || { report_dead plant; fail "plant ended with code ${status_of[plant]}"; }
            break
        fi
        if [[ -n $gone ]]; then
            # shellcheck disable=SC2086
            report_dead $gone
            fail "$gone died during the run"
        fi
        nap 0.2
    done
    grep -o 'lockstep: .*real-time factor [0-9.]*' "$log_dir/plant.log" | sed 's/^/run_graph: /' || true
    interrupted=1    # the run is over: straight to the stop
fi
if [[ -n $duration ]]; then
    whole=${duration%.*}
    frac=${duration#"$whole"}; frac=${frac#.}000000; frac=${frac:0:6}
    end_us=$(( $(now_us) + 10#${whole:-0} * 1000000 + 10#$frac ))
fi
while [[ $interrupted == 0 ]]; do
    died
    if [[ -n $gone ]]; then
        # shellcheck disable=SC2086
        report_dead $gone
        fail "$gone died during the run"
    fi
    if [[ -n $duration && $(now_us) -ge $end_us ]]; then break; fi
    nap 0.2
done
stop_all
for n in "${names[@]}"; do
    if [[ ${status_of[$n]} != 0 && ${status_of[$n]} != 130 ]]; then
        echo "run_graph: $n exited with code ${status_of[$n]} at the stop; log: $log_dir/$n.log" >&2
    fi
done
[[ -n $record ]] && echo "run_graph: bag: $record"
if [[ ${#escalated[@]} -gt 0 ]]; then
    echo "run_graph: did not stop on SIGINT: ${escalated[*]}" >&2
    exit 3
fi
echo "run_graph: done"
