#!/usr/bin/env bash
# Run the flexarm stack and record every topic.
#
#   run_stack.sh [--controller snhc|sclc] [--gains paper|tuned|residual]
#                [--mode lockstep|realtime]
#                [--deployment separate|composed|chained] [--duration S] [--params FILE]
#                [--plant-params FILE]
#                [--out DIR] [--rate HZ | --control-period S] [--timeout S]
#                [--executor single|events] [--rt-priority N|auto] [--cpu K|auto]
#                [--no-record] [--foxglove PORT [--foxglove-host HOST]]
#                [--plant sim|external] [--source NODE] [--wait S]
#                [--stamps sim|clock] [--jitter J] [--drop-rate P] [--repeat-rate P]
#                [--theta0 T1,T2] [--sensors FILE [--allow-unobservable]]
#
# --rt-priority / --cpu (default auto): the control loop's SCHED_FIFO priority and CPU.
# auto: priority 50 and the last CPU for the chained deployment in realtime (one control
# loop, as ros2_control_node runs its thread); priority 50 on any CPU for every process of
# the separate deployment in realtime (all of its threads, the recorder's too); normal
# scheduling for every other run;
# a refused setting (no CAP_SYS_NICE) is a warning in the log and the run goes on.
#
# Deployments (the same node classes each time):
#   separate  one process per node over topics (recorder, trajectory, slow_controller,
#             fast_controller, torque_summer, then the plant);
#   composed  the five nodes in one process on one executor, still over topics;
#   chained   one real-time loop calling plant -> reference -> slow -> fast -> sum in memory,
#             every node still publishing its topics (ros2_control style).
# The recorder (bag DIR/bag, sim-time log times) is its own process, except in `chained`:
# there it runs inside the loop's process and writes every period from the loop's records.
# In `separate` the trajectory, slow_controller, fast_controller and torque_summer are
# lifecycle nodes started with autostart false; the lifecycle manager (flex_bringup
# lifecycle_manager) configures and activates them in order before the plant starts.
#
# --plant external --source NODE: the stack without the simulator, on the arm of NODE (a
# driver that publishes joint_states and reads torque_cmd; realtime, separate only). The
# lifecycle manager configures the nodes, waits up to --wait S (default 30) for NODE's
# first state (else exit 4 naming it), activates them (the motion starts from the measured
# posture) and, after --duration S of state time, deactivates them (the summer sends zero
# torque) and exits 0. Without ROS_DOMAIN_ID the run uses domain 0, where a driver started
# without one publishes. --stamps clock makes the simulator behave as a driver (its ROS
# clock's stamps, its own timer, the newest command; --jitter, --drop-rate, --repeat-rate
# misbehave as drivers do); --theta0 is its initial posture.
# --sensors FILE: the stack on estimates (docs/SENSORS.md). The plant publishes what a real
# arm measures on `sensors` (its sensors_file), the state estimator (flex_estimator
# state_estimator, a lifecycle node) reads them and publishes `state_estimate`, and the
# trajectory, slow_controller and fast_controller read it as their joint_states
# (-r joint_states:=state_estimate, source.joint_states state_estimator); joint_states
# stays the true state, recorded for evaluation. A sensor set that cannot see the modes
# the controllers need is refused before any node starts (exit 2), unless
# --allow-unobservable. With --plant external the estimator reads the driver's `sensors`
# (source.sensors = --source). Separate and composed deployments.
# --foxglove PORT adds the Foxglove bridge (flex_foxglove foxglove_bridge), also its own
# process, started before the nodes (a client can connect before state 0) and stopped with
# them: every topic live on ws://HOST:PORT (HOST default 127.0.0.1; PORT 0 = any free
# port, the log says which). A port in use or a host that cannot be bound is refused before
# any node starts (exit 2); the bridge ending during the run is a warning, not a failure.
#
# Domain: with ROS_DOMAIN_ID set it must hold no node with a stack name (else the run is
# refused); unset, a free domain is picked (python -m flex_bringup.domain). The run holds the
# domain's lock (flexarm-domains/<id>.lock in the temporary directory) until its last
# process exits, so two runs started at the same moment never share a domain. The domain is
# printed, and DIR/env.sh holds the line for a second terminal (`source DIR/env.sh`).
#
# The plant runs the experiment and exits by itself: 0 finished, 3 diverged (the envelope
# was left: a safe stop), 4 stalled (lockstep: no answer within its stall timeout; the log
# names the silent node). The script then stops the other nodes (SIGINT, the recorder last
# so the bag is finalised) and exits with the plant's code; 1 if a node died during the run,
# 2 on a bad argument, 124 after --timeout (default 120 s + 50 s per simulated second),
# 130/143 on SIGINT/SIGTERM (every node stopped, the bag finalised).
#
# Processes: the nodes are the script's children in its process group; DIR/pids.txt lists
# "<pid> <name>" and "<pgid> process-group". If the script itself is SIGKILLed, kill its
# process group (flex_bringup.runner starts it in a new session and does so).
#
# Launchers, in this order: `ros2 run <pkg> <exe>` when a real ROS 2 CLI knows the package;
# the console scripts in .venv/bin; colcon's install/<pkg>/lib/<pkg>/<exe>; python -m.
#
# Environment: FLEXARM_ROOT (the repository; default found from this script's place),
# ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST), FLEXARM_READY_TIMEOUT (s a node may
# take to come up, default 180), FLEXARM_STOP_TIMEOUT (s a node may take to stop after
# SIGINT before SIGKILL, default 10). Logs: DIR/logs/<node>.log. Messages go to stderr.
set -euo pipefail

log() { printf 'run_stack: %s\n' "$*" >&2; }
die() { log "error: $*"; exit 2; }
usage() { sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; }

find_root() {
    if [[ -n "${FLEXARM_ROOT:-}" ]]; then printf '%s' "$FLEXARM_ROOT"; return; fi
    local d
    d="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
    while [[ "$d" != / ]]; do
        if [[ -d "$d/src/flex_bringup" || -x "$d/.venv/bin/python" ]]; then
            printf '%s' "$d"; return
        fi
        d="$(dirname "$d")"
    done
    printf '%s' "$PWD"
}
ROOT="$(find_root)"

controller=snhc; gains=residual; mode=lockstep; deployment=separate; duration=6.0
params=""; plant_params=""; out=""; control_period=""; rate=""; run_timeout=""
executor=events; rt_priority=auto; cpu=auto; record=1; foxglove_port=""; foxglove_host=127.0.0.1
plant=sim; source=""; wait_s=30; stamps=sim; jitter=0; drop_rate=0; repeat_rate=0; theta0=""
sensors=""; allow_unobservable=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --controller) controller="${2:?--controller needs a value}"; shift 2 ;;
        --gains) gains="${2:?--gains needs a value}"; shift 2 ;;
        --mode) mode="${2:?--mode needs a value}"; shift 2 ;;
        --deployment) deployment="${2:?--deployment needs a value}"; shift 2 ;;
        --duration) duration="${2:?--duration needs a value}"; shift 2 ;;
        --params) params="${2:?--params needs a value}"; shift 2 ;;
        --plant-params) plant_params="${2:?--plant-params needs a value}"; shift 2 ;;
        --out) out="${2:?--out needs a value}"; shift 2 ;;
        --control-period) control_period="${2:?--control-period needs a value}"; shift 2 ;;
        --rate) rate="${2:?--rate needs a value}"; shift 2 ;;
        --timeout) run_timeout="${2:?--timeout needs a value}"; shift 2 ;;
        --executor) executor="${2:?--executor needs a value}"; shift 2 ;;
        --rt-priority) rt_priority="${2:?--rt-priority needs a value}"; shift 2 ;;
        --cpu) cpu="${2:?--cpu needs a value}"; shift 2 ;;
        --no-record) record=0; shift ;;
        --foxglove) foxglove_port="${2:?--foxglove needs a port}"; shift 2 ;;
        --foxglove-host) foxglove_host="${2:?--foxglove-host needs a value}"; shift 2 ;;
        --plant) plant="${2:?--plant needs a value}"; shift 2 ;;
        --source) source="${2:?--source needs a node name}"; shift 2 ;;
        --wait) wait_s="${2:?--wait needs seconds}"; shift 2 ;;
        --stamps) stamps="${2:?--stamps needs a value}"; shift 2 ;;
        --jitter) jitter="${2:?--jitter needs a value}"; shift 2 ;;
        --drop-rate) drop_rate="${2:?--drop-rate needs a value}"; shift 2 ;;
        --repeat-rate) repeat_rate="${2:?--repeat-rate needs a value}"; shift 2 ;;
        --theta0) theta0="${2:?--theta0 needs T1,T2}"; shift 2 ;;
        --sensors) sensors="${2:?--sensors needs a sensor YAML file}"; shift 2 ;;
        --allow-unobservable) allow_unobservable=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) usage; die "unknown argument '$1'" ;;
    esac
done

case "$controller" in snhc|sclc) ;; *) die "--controller: expected snhc or sclc, got '$controller'" ;; esac
case "$gains" in paper|tuned|residual) ;;
    *) die "--gains: expected paper, tuned or residual, got '$gains'" ;; esac
case "$mode" in lockstep|realtime) ;; *) die "--mode: expected lockstep or realtime, got '$mode'" ;; esac
case "$deployment" in separate|composed|chained) ;;
    *) die "--deployment: expected separate, composed or chained, got '$deployment'" ;; esac
case "$executor" in single|events) ;; *) die "--executor: expected single or events, got '$executor'" ;; esac
case "$plant" in sim|external) ;; *) die "--plant: expected sim or external, got '$plant'" ;; esac
case "$stamps" in sim|clock) ;; *) die "--stamps: expected sim or clock, got '$stamps'" ;; esac
is_number() { [[ "$1" =~ ^[0-9]+([.][0-9]*)?([eE][-+]?[0-9]+)?$ || "$1" =~ ^[.][0-9]+$ ]]; }
is_number "$duration" || die "--duration: expected a number of seconds > 0, got '$duration'"
awk -v d="$duration" 'BEGIN { exit !(d > 0 && d <= 1e5) }' \
    || die "--duration: expected seconds in (0, 1e5], got '$duration'"
if [[ -n "$rate" ]]; then  # the control rate [Hz]: control_period = 1/rate
    [[ -z "$control_period" ]] || die "--rate and --control-period: give one of them, not both"
    { is_number "$rate" && awk -v r="$rate" 'BEGIN { exit !(r >= 1 && r <= 100000) }'; } \
        || die "--rate: expected a control rate in [1, 100000] Hz, got '$rate'"
    control_period="$(awk -v r="$rate" 'BEGIN { printf "%.17g", 1 / r }')"
fi
control_period="${control_period:-0.001}"
is_number "$control_period" || die "--control-period: expected seconds, got '$control_period'"
[[ "$rt_priority" == auto || ( "$rt_priority" =~ ^[0-9]+$ && "$rt_priority" -le 99 ) ]] \
    || die "--rt-priority: expected 0..99 or auto, got '$rt_priority'"
[[ "$cpu" == auto || "$cpu" =~ ^-?[0-9]+$ ]] \
    || die "--cpu: expected a CPU number, -1 (any) or auto, got '$cpu'"
if [[ -z "$run_timeout" ]]; then
    run_timeout="$(awk -v d="$duration" 'BEGIN { printf "%d", 120 + 50 * d }')"
fi
is_number "$run_timeout" || die "--timeout: expected seconds, got '$run_timeout'"
if [[ -n "$foxglove_port" ]]; then
    [[ "$foxglove_port" =~ ^[0-9]+$ ]] \
        || die "--foxglove: expected a TCP port 0..65535, got '$foxglove_port'"
fi
if [[ -n "$params" ]]; then
    [[ -f "$params" ]] || die "--params: no such file '$params'"
    params="$(cd "$(dirname "$params")" && pwd)/$(basename "$params")"
fi
if [[ -n "$plant_params" ]]; then
    [[ -f "$plant_params" ]] || die "--plant-params: no such file '$plant_params'"
    plant_params="$(cd "$(dirname "$plant_params")" && pwd)/$(basename "$plant_params")"
fi
if [[ -n "$sensors" ]]; then
    [[ -f "$sensors" ]] || die "--sensors: no such file '$sensors'"
    sensors="$(cd "$(dirname "$sensors")" && pwd)/$(basename "$sensors")"
fi
if [[ -z "$out" ]]; then out="$PWD/runs/$(date +%Y%m%d-%H%M%S)"; fi
mkdir -p "$out"
out="$(cd "$out" && pwd)"
bag="$out/bag"
if [[ -e "$bag" ]] && [[ -n "$(ls -A "$bag" 2>/dev/null)" ]]; then
    die "$bag exists and is not empty (choose another --out)"
fi
logs="$out/logs"
mkdir -p "$logs/ros"

python="$ROOT/.venv/bin/python"
[[ -x "$python" ]] || python="$(command -v python3)"
if [[ -n "$foxglove_port" ]] && ! fx_err="$("$python" -m flex_foxglove.options \
        "$foxglove_host" "$foxglove_port" 2>&1)"; then
    die "$(printf '%s' "$fx_err" | tail -n 1 | sed 's/^error: //')"
fi

# ------------------------------------------------------------------ environment
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
if [[ "$plant" == external && -z "${ROS_DOMAIN_ID:-}" ]]; then
    export ROS_DOMAIN_ID=0  # the driver's: a node started without one is in domain 0
    log "--plant external without ROS_DOMAIN_ID: using domain 0 (where the driver is)"
fi
if [[ "${FLEXARM_DOMAIN_CHECKED:-}" == 1 && -n "${ROS_DOMAIN_ID:-}" ]]; then
    domain="$ROS_DOMAIN_ID"  # flexarm run checked it and passed its lock down (inherited)
else
    # The chooser holds the domain's lock while it probes and exits; this script takes the
    # lock back for the run (fd 9, inherited by every node; the kernel drops it when the
    # last one exits). Another run that took it in between wins: choose again.
    for try in 1 2 3 4 5; do
        allow=(); [[ -n "$source" ]] && allow=(--allow "$source")
        if ! chosen="$("$python" -m flex_bringup.domain --lock-path "${allow[@]}" \
                2>"$logs/domain.err")"; then
            die "$(tail -n 1 "$logs/domain.err" | sed 's/^error: //')"
        fi
        domain="$(sed -n 1p <<<"$chosen")"
        exec 9<"$(sed -n 2p <<<"$chosen")"
        if ! command -v flock >/dev/null; then
            log "warning: no flock(1) (util-linux): the domain is probed but not locked"
            break
        fi
        if flock -n 9; then
            break
        fi
        exec 9<&-
        if [[ -n "${ROS_DOMAIN_ID:-}" || $try -eq 5 ]]; then
            die "domain $domain is in use by another flexarm run on this machine; pick" \
                "another ROS_DOMAIN_ID or unset it"
        fi
    done
fi
export ROS_DOMAIN_ID="$domain"
export ROS_LOG_DIR="$logs/ros"
export RCUTILS_COLORIZED_OUTPUT=0
export RCUTILS_LOGGING_BUFFERED_STREAM=1
export PYTHONUNBUFFERED=1
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
ready_timeout="${FLEXARM_READY_TIMEOUT:-180}"
stop_timeout="${FLEXARM_STOP_TIMEOUT:-10}"
printf 'export ROS_DOMAIN_ID=%s ROS_AUTOMATIC_DISCOVERY_RANGE=%s\n' \
    "$ROS_DOMAIN_ID" "$ROS_AUTOMATIC_DISCOVERY_RANGE" >"$out/env.sh"
log "ROS_DOMAIN_ID=$ROS_DOMAIN_ID; in another terminal: source $out/env.sh"

# ------------------------------------------------------------------ parameters
stack_yaml="$ROOT/src/flex_bringup/config/stack.yaml"
[[ -f "$stack_yaml" ]] || stack_yaml="$ROOT/install/flex_bringup/share/flex_bringup/config/stack.yaml"
run_yaml="$out/params.yaml"
recorder_name=""; (( record )) && recorder_name=recorder
sensor_args=()
[[ -n "$sensors" ]] && sensor_args+=(--sensors "$sensors")
(( allow_unobservable )) && sensor_args+=(--allow-unobservable)
"$python" -m flex_bringup.config --controller "$controller" --gains "$gains" --mode "$mode" \
    --duration "$duration" --params "$params" --plant-params "$plant_params" \
    --control-period "$control_period" \
    --executor "$executor" --deployment "$deployment" --recorder "$recorder_name" \
    --bag "$bag" --summary-file "$out/plant_summary.json" --rt-priority "$rt_priority" \
    --cpu "$cpu" --foxglove-port "${foxglove_port:--1}" --foxglove-host "$foxglove_host" \
    --plant "$plant" --source "$source" --wait "$wait_s" --stamps "$stamps" \
    --jitter "$jitter" --drop-rate "$drop_rate" --repeat-rate "$repeat_rate" \
    --theta0 "$theta0" "${sensor_args[@]}" --out "$run_yaml" 2>"$logs/config.err" \
    || die "$(tail -n 1 "$logs/config.err" | sed 's/^error: //')"
param_args=()
[[ -f "$stack_yaml" ]] && param_args+=(--params-file "$stack_yaml")
param_args+=(--params-file "$run_yaml")

# ------------------------------------------------------------------ launchers
ros2_cli=""
if candidate="$(command -v ros2 2>/dev/null)" && [[ "$candidate" == /* && -x "$candidate" ]]; then
    ros2_cli="$candidate"
fi
launcher() {  # launcher PKG EXE MODULE -> fills the array `cmd`
    local pkg=$1 exe=$2 module=$3
    if [[ -n "$ros2_cli" ]] && "$ros2_cli" pkg prefix "$pkg" >/dev/null 2>&1; then
        cmd=("$ros2_cli" run "$pkg" "$exe")
    elif [[ -x "$ROOT/.venv/bin/$exe" ]]; then
        cmd=("$ROOT/.venv/bin/$exe")
    elif [[ -x "$ROOT/install/$pkg/lib/$pkg/$exe" ]]; then
        cmd=("$ROOT/install/$pkg/lib/$pkg/$exe")
    else
        cmd=("$python" -m "$module")
    fi
}

# ------------------------------------------------------------------ process bookkeeping
names=(); pids=(); logfile=()
read -r _ _ _ _ pgid _ <"/proc/$$/stat" 2>/dev/null || pgid="$(ps -o pgid= -p $$ | tr -d ' ')"
printf '%s process-group\n' "$pgid" >"$out/pids.txt"
stopping=0

start_node() {  # start_node NAME PKG EXE MODULE [ROS ARGUMENT...] (after the params files)
    local name=$1 cmd=()
    launcher "$2" "$3" "$4"
    shift 4
    "${cmd[@]}" --ros-args "${param_args[@]}" "$@" >"$logs/$name.log" 2>&1 &
    local pid=$!
    names+=("$name"); pids+=("$pid"); logfile+=("$logs/$name.log")
    printf '%s %s\n' "$pid" "$name" >>"$out/pids.txt"
    log "started $name (pid $pid): ${cmd[*]}"
}
pid_of() {
    local i
    for i in "${!names[@]}"; do
        [[ "${names[$i]}" == "$1" ]] && { printf '%s' "${pids[$i]}"; return 0; }
    done
    return 1
}
alive() { kill -0 "$1" 2>/dev/null; }
signal_tree() {  # signal_tree SIG PID: the process and its direct children (a `ros2 run`
    local sig=$1 pid=$2 child   # wrapper does not pass a signal on to the node it runs)
    if command -v pgrep >/dev/null 2>&1; then
        for child in $(pgrep -P "$pid" 2>/dev/null || true); do
            kill -s "$sig" "$child" 2>/dev/null || true
        done
    fi
    kill -s "$sig" "$pid" 2>/dev/null || true
}
stop_pids() {  # stop_pids PID... : SIGINT, wait up to stop_timeout, then SIGKILL
    local pid left deadline
    for pid in "$@"; do alive "$pid" && signal_tree INT "$pid"; done
    deadline=$((SECONDS + stop_timeout))
    while :; do
        left=()
        for pid in "$@"; do alive "$pid" && left+=("$pid"); done
        [[ ${#left[@]} -eq 0 ]] && break
        if (( SECONDS >= deadline )); then
            log "killing ${left[*]} (still running ${stop_timeout} s after SIGINT)"
            for pid in "${left[@]}"; do signal_tree KILL "$pid"; done
            break
        fi
        sleep 0.05
    done
    for pid in "$@"; do wait "$pid" 2>/dev/null || true; done
}
stop_all() {  # every node but the recorder first, then the recorder
    (( stopping )) && return 0
    stopping=1
    local others=() i rec=""
    for i in "${!names[@]}"; do
        if [[ "${names[$i]}" == recorder ]]; then rec="${pids[$i]}"; else others+=("${pids[$i]}"); fi
    done
    [[ ${#others[@]} -gt 0 ]] && stop_pids "${others[@]}"
    if [[ "$deployment" == chained ]] && (( record )); then
        if grep -q "\[recorder\]: bag .* closed:" "$logs/stack.log" 2>/dev/null; then
            log "bag finalised: $bag"
        else
            log "warning: the recorder did not report a finalised bag (see $logs/stack.log)"
        fi
    fi
    if [[ -f "$logs/foxglove_bridge.log" ]]; then
        grep -o "\[foxglove_bridge\]: stopped: .*" "$logs/foxglove_bridge.log" \
            | sed 's/^\[foxglove_bridge\]: /run_stack: foxglove_bridge /' >&2 || true
    fi
    if [[ -n "$rec" ]]; then
        sleep 0.3  # the last messages reach the recorder
        stop_pids "$rec"
        if grep -q "closed:" "$logs/recorder.log" 2>/dev/null; then
            log "bag finalised: $bag"
        else
            log "warning: the recorder did not report a finalised bag (see $logs/recorder.log)"
        fi
    fi
}
on_signal() {
    trap '' INT TERM
    log "received SIG$1: stopping the nodes"
    stop_all
    exit "$2"
}
trap 'on_signal INT 130' INT
trap 'on_signal TERM 143' TERM
trap 'stop_all' EXIT

wait_ready() {  # wait_ready PROCESS NODE PATTERN: the line "[NODE]: PATTERN" in PROCESS's log
    local proc=$1 node=$2 pattern=$3 pid rc
    pid="$(pid_of "$proc")"
    local deadline=$((SECONDS + ready_timeout))
    until grep -qF -- "[$node]: $pattern" "$logs/$proc.log" 2>/dev/null; do
        if ! alive "$pid"; then
            wait "$pid" 2>/dev/null && rc=0 || rc=$?
            log "error: $proc exited (code $rc) before $node was $pattern:"
            tail -n 5 "$logs/$proc.log" >&2 || true
            exit $(( rc == 2 ? 2 : 1 ))
        fi
        (( SECONDS < deadline )) || { log "error: $node not '$pattern' after ${ready_timeout} s"; exit 1; }
        sleep 0.1
    done
}

log "mode $mode, deployment $deployment, controller $controller, gains $gains, duration \
$duration s, executor $executor, out $out"

# ------------------------------------------------------------------ start
if (( record )) && [[ "$deployment" != chained ]]; then
    start_node recorder flex_msgs_util recorder flex_msgs_util.recorder_node
    wait_ready recorder recorder "recording to"
fi
if [[ -n "$foxglove_port" ]]; then
    start_node foxglove_bridge flex_foxglove foxglove_bridge flex_foxglove.bridge
    wait_ready foxglove_bridge foxglove_bridge "listening on"
    log "foxglove: $(grep -o 'listening on ws://[^ ]*' "$logs/foxglove_bridge.log" | head -n 1)"
fi
case "$deployment" in
    separate)
        managed=(trajectory slow_controller fast_controller torque_summer)
        remap=()
        if [[ -n "$sensors" ]]; then  # on estimates: the state readers read the estimate
            start_node state_estimator flex_estimator state_estimator flex_estimator.node
            managed=(state_estimator "${managed[@]}")
            remap=(-r joint_states:=state_estimate)
        fi
        start_node trajectory flex_trajectory trajectory flex_trajectory.node "${remap[@]}"
        start_node slow_controller flex_slow_nn slow_controller flex_slow_nn.node "${remap[@]}"
        start_node fast_controller flex_fast_hinf fast_controller flex_fast_hinf.node \
            "${remap[@]}"
        start_node torque_summer flex_msgs_util torque_summer flex_msgs_util.summer_node
        for n in "${managed[@]}"; do
            wait_ready "$n" "$n" "unconfigured: autostart is false"
        done
        start_node lifecycle_manager flex_bringup lifecycle_manager \
            flex_bringup.lifecycle_manager
        if [[ "$plant" == external ]]; then
            wait_ready lifecycle_manager lifecycle_manager "ready"
            log "the stack waits for $source's first state (up to $wait_s s)"
            main=lifecycle_manager
        else
            # configure (trajectory, slow, fast, summer), activate (summer first): wait for
            # the manager to finish its sequence
            manager_pid="$(pid_of lifecycle_manager)"
            manager_rc=0
            wait "$manager_pid" || manager_rc=$?
            if (( manager_rc != 0 )); then
                log "error: the lifecycle manager failed (code $manager_rc):"
                tail -n 3 "$logs/lifecycle_manager.log" >&2 || true
                exit $(( manager_rc == 2 ? 2 : 1 ))
            fi
            for n in "${managed[@]}"; do
                wait_ready "$n" "$n" "activated"
            done
            # Inputs that do not come from the plant, matched from the subscriber's side;
            # the plant checks its own links in its handshake.
            for n in slow_controller fast_controller torque_summer; do
                wait_ready "$n" "$n" "inputs connected"
            done
            start_node plant flex_plant_sim plant flex_plant_sim.node
            main=plant
        fi ;;
    composed)
        start_node stack flex_bringup composed_stack flex_bringup.stack
        main=stack ;;
    chained)  # the chained process records itself, from its loop's records
        start_node stack flex_bringup chained_stack flex_bringup.chained
        main=stack
        (( record )) && wait_ready stack recorder "recording to" ;;
esac
if [[ "$plant" == external ]]; then
    log "all nodes up; the experiment starts with $source's first state"
else
    wait_ready "$main" plant "ready"
    log "all nodes up; the plant starts after its handshake"
    wait_ready "$main" plant "started"
    log "experiment running"
fi

# ------------------------------------------------------------------ run
main_pid="$(pid_of "$main")"
t_start=$SECONDS
bridge_gone=0
timeout_s="$(awk -v t="$run_timeout" 'BEGIN { printf "%d", (t == int(t)) ? t : int(t) + 1 }')"
while alive "$main_pid"; do
    for i in "${!names[@]}"; do
        if [[ "${names[$i]}" == foxglove_bridge ]]; then
            if ! alive "${pids[$i]}" && (( ! bridge_gone )); then
                bridge_gone=1  # a viewer: the run goes on without it
                log "warning: foxglove_bridge ended during the run; see $logs/foxglove_bridge.log"
            fi
            continue
        fi
        if [[ "${names[$i]}" == lifecycle_manager && "$main" != lifecycle_manager ]]; then
            continue  # the start-up manager exits once the nodes are active
        fi
        if [[ "${names[$i]}" != "$main" ]] && ! alive "${pids[$i]}"; then
            wait "${pids[$i]}" 2>/dev/null && rc=0 || rc=$?
            log "error: ${names[$i]} exited during the run (code $rc); see $logs/${names[$i]}.log"
            stop_all
            exit 1
        fi
    done
    if (( timeout_s > 0 && SECONDS - t_start > timeout_s )); then
        log "error: run not finished after $run_timeout s: stopping"
        stop_all
        exit 124
    fi
    sleep 0.2
done
wait "$main_pid" && plant_rc=0 || plant_rc=$?
grep -E "\[(plant|lifecycle_manager)\]: experiment |\[lifecycle_manager\]: no joint_states" \
    "$logs/$main.log" | sed 's/^/run_stack: /' >&2 || true
stop_all
log "done (plant exit code $plant_rc); bag: $bag"
exit "$plant_rc"
