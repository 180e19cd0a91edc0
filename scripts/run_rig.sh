#!/usr/bin/env bash
# Run the EHRA rig as a ROS 2 node graph, record it to an MCAP bag, print its summary.
#
#   scripts/run_rig.sh [--case 1|2|3 | --scenario NAME|FILE] [--controller abtsmc|tsmc|pidc|pid|flow_ftc|isolating_ftc|PLUGIN]
#                      [--fdi nuio|PLUGIN] [--duration S] [--mode lockstep|realtime] [--control-period S]
#                      [--config DIR] [--bag DIR] [--no-record]
#                      [--external controller|fdi]... [--startup-timeout S]
#
# Each node is started with `ros2 run ehra_ros <node> --ros-args --params-file ...` where
# ros2 and a built ehra_ros exist (apt ROS 2 Jazzy + colcon build), else with the same
# entry points from the project's .venv (created on first use).  DDS stays on loopback
# (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set) on the caller's ROS_DOMAIN_ID or a
# free one.  --scenario takes a scenario name or YAML file (default case<N>); --config DIR
# replaces the parameter files of config/ (rig, plant, fdi, controller .yaml).  The bag
# directory must not exist (its parent is created); node logs go to <bag>.logs/.
# --no-record runs without the recorder (benchmarks).
# --controller / --fdi PLUGIN: a plugin class (package.module:Class, or an entry-point name of an
# installed package) run inside our controller / fdi node (docs/your_algorithm.md); default
# --fdi: fdi.yaml's fdi_type (nuio).  It is imported and built before any node starts.
# --external ROLE (controller or fdi; repeat it, or 'controller,fdi', for both): do not start
# our node of that role; the rig waits (--startup-timeout, default 30 s) for a user's node
# to join by the contract's join protocol (README, "Bring your own node") on the printed
# ROS_DOMAIN_ID.  The script never starts, signals or stops an external node: it should
# end by itself when the run ends (/clock reaches the run's duration, or the plant's /clock
# publisher is gone), else the user stops it; the recorder waits up to 20 s for it.
# With ROS_SECURITY_ENABLE=true (an apt install with an SROS2 keystore, README "SROS2") each
# node runs in the enclave /ehra/<node> (`ehra contract --sros2-policy` is its policy).
# Exit status: 0 run complete and bag closed; 2 invalid input (one error line, nothing
# written; also an option without its value, or an empty --bag); 1 a node failed, died or
# was stopped during the run (named on stderr; the others are stopped cleanly and the bag
# is closed; a bag the recorder cannot write, the disk full say, is named with the reason;
# in lockstep a foreign publisher on a loop topic stops the run, named on one line; a run
# that completed with watchdog trips, with the vane on an end stop, or without any valve
# command reaching the plant, says so on one line, its bag kept);
# 130 the script got SIGINT/SIGTERM.
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CASE=3 CONTROLLER=abtsmc FDI="" DURATION="" MODE=lockstep PERIOD="" BAG="" RECORD=1 SCENARIO="" PARAM_DIR="" STARTUP_TIMEOUT=""
EXTERNAL=()

usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; }
die() { echo "run_rig.sh: error: $*" >&2; exit 2; }

needs_value() {  # option, number of arguments left: an option at the end has no value (refused)
    [ "$2" -ge 2 ] || die "$1 needs a value"
}
while [ $# -gt 0 ]; do
    case "$1" in
        --case|--scenario|--controller|--fdi|--duration|--mode|--control-period|--config|--bag|--external|--startup-timeout)
            needs_value "$1" $# ;;
    esac
    case "$1" in
        --case) CASE="$2"; shift 2 ;;
        --scenario) SCENARIO="$2"; shift 2 ;;
        --controller) CONTROLLER="$2"; shift 2 ;;
        --fdi) FDI="$2"; shift 2 ;;
        --duration) DURATION="$2"; shift 2 ;;
        --mode) MODE="$2"; shift 2 ;;
        --control-period) PERIOD="$2"; shift 2 ;;
        --config) PARAM_DIR="$2"; [ -n "$PARAM_DIR" ] || die "--config needs a directory, got ''"; shift 2 ;;
        --bag) BAG="$2"; [ -n "$BAG" ] || die "--bag needs a directory, got '' (omit --bag for bags/<time>_<label>)"; shift 2 ;;
        --no-record) RECORD=0; shift ;;
        --external) IFS=, read -r -a roles <<< "$2"; EXTERNAL+=("${roles[@]}"); shift 2 ;;
        --startup-timeout) STARTUP_TIMEOUT="$2"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) usage >&2; die "unknown argument '$1'" ;;
    esac
done
case "$CASE" in 1|2|3) ;; *) die "--case must be 1, 2 or 3, got '$CASE'" ;; esac
# --controller and --fdi are checked by rig_check below (ours by model.controllers.CONTROLLER_TYPES, plugins
# by importing and building them).
case "$MODE" in lockstep|realtime) ;; *) die "--mode must be lockstep or realtime, got '$MODE'" ;; esac
is_positive() { [[ "$1" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] && awk "BEGIN{exit !($1 > 0)}"; }
[ -z "$DURATION" ] || is_positive "$DURATION" || die "--duration must be a positive number of seconds, got '$DURATION'"
[ -z "$PERIOD" ] || is_positive "$PERIOD" || die "--control-period must be a positive number of seconds, got '$PERIOD'"
[ -z "$STARTUP_TIMEOUT" ] || is_positive "$STARTUP_TIMEOUT" || die "--startup-timeout must be a positive number of seconds, got '$STARTUP_TIMEOUT'"
[ "${#EXTERNAL[@]}" -gt 0 ] || [ -z "${roles+x}" ] || die "--external needs a role: controller or fdi"
for role in "${EXTERNAL[@]}"; do
    case "$role" in controller|fdi) ;; *) die "--external must be controller or fdi, got '$role'" ;; esac
done
is_external() { local role; for role in "${EXTERNAL[@]}"; do [ "$role" = "$1" ] && return 0; done; return 1; }
[ -n "$SCENARIO" ] || SCENARIO="case$CASE"
case "$SCENARIO" in */*|*.yaml|*.yml) [ -e "$SCENARIO" ] && SCENARIO="$(cd "$(dirname "$SCENARIO")" && pwd)/$(basename "$SCENARIO")" ;; esac

# --- how to start a node -----------------------------------------------------------------
if command -v ros2 >/dev/null 2>&1 && PREFIX="$(ros2 pkg prefix ehra_ros 2>/dev/null)"; then
    CONFIG="$PREFIX/share/ehra_ros/config"
    node_cmd() { echo ros2 run ehra_ros "$1"; }
    PY=python3
else
    # scripts/test.sh has just checked the venv (EHRA_VENV_READY=1): the check costs ~1 s per run.
    if [ "${EHRA_VENV_READY:-}" != 1 ] || [ ! -x "$ROOT/.venv/bin/python" ]; then
        bash "$ROOT/scripts/setup_venv.sh" >&2 || die "could not set up the venv (.venv)"
    fi
    CONFIG="$ROOT/config"
    node_cmd() { echo "$ROOT/.venv/bin/$1"; }
    PY="$ROOT/.venv/bin/python"
fi
EHRA="$(node_cmd ehra)"
[ -n "$PARAM_DIR" ] || PARAM_DIR="$CONFIG"
[ -d "$PARAM_DIR" ] || die "config directory $PARAM_DIR does not exist"
PARAM_DIR="$(cd "$PARAM_DIR" && pwd)"

if is_external controller; then LABEL="$(basename "${SCENARIO%.*}")_external"; else LABEL="$(basename "${SCENARIO%.*}")_${CONTROLLER//[:\/]/-}"; fi
is_external fdi && LABEL="${LABEL}_external-fdi"
[ -z "$FDI" ] || is_external fdi || LABEL="${LABEL}+${FDI//[:\/]/-}"
[ -n "$BAG" ] || BAG="$ROOT/bags/$(date +%Y%m%d-%H%M%S)_${LABEL}"
case "$BAG" in /*) ;; *) BAG="$PWD/$BAG" ;; esac

# --- validate everything before anything is created (one error line, exit 2) -------------
CHECK=(--scenario "$SCENARIO" --controller "$CONTROLLER" --mode "$MODE" --config-dir "$PARAM_DIR" --bag "$BAG"
       --prefix run_rig.sh --print-duration)
[ -z "$PERIOD" ] || CHECK+=(--control-period "$PERIOD")
[ -z "$DURATION" ] || CHECK+=(--duration "$DURATION")
[ -z "$FDI" ] || CHECK+=(--fdi "$FDI")
RUN_SECONDS="$("$PY" -m ehra_ros.ros.rig_check "${CHECK[@]}")" || exit 2

export EHRA_NO_VENV=1
# shellcheck source=ros_env.sh
. "$ROOT/scripts/ros_env.sh"
ROS_DOMAIN_ID="$(ehra_pick_domain_id)"
export ROS_DOMAIN_ID

mkdir -p "$(dirname "$BAG")" || die "cannot create $(dirname "$BAG")"
LOGS="${BAG}.logs"
[ -e "$LOGS" ] && die "log directory $LOGS already exists; choose another --bag"
mkdir -p "$LOGS" || die "cannot create $LOGS"

COMMON=(--ros-args --params-file "$PARAM_DIR/rig.yaml" -p "scenario:=$SCENARIO")
[ "$RECORD" = 1 ] || COMMON+=(-p "recording:=false")
[ -z "$PERIOD" ] || COMMON+=(-p "control_period_s:=$PERIOD")
[ -z "$DURATION" ] || COMMON+=(-p "duration_s:=$DURATION")

# The run's token: each node of ours proves its announcement with it (ehra_ros.ros.startup), so
# the plant counts only this run's nodes, not a foreign process's or a second graph's.  Handed
# through the environment (not the command line, which every user can read).
RUN_TOKEN="$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')"
[ -n "$RUN_TOKEN" ] || die "cannot read /dev/urandom for the run's token"

declare -A PIDS=() CODES=()
SIM_NODES=()
for name in controller fdi fault_injector plant; do is_external "$name" || SIM_NODES+=("$name"); done
ALL_NODES=("${SIM_NODES[@]}")
[ "$RECORD" = 1 ] && ALL_NODES=(recorder "${SIM_NODES[@]}")

start_node() {  # name, extra args...; own session so a signal reaches its whole process tree
    local name="$1"; shift
    # shellcheck disable=SC2046
    local enclave=()
    # SROS2 (apt install with a keystore, README "SROS2"): each node in its enclave /ehra/<node>.
    [ "${ROS_SECURITY_ENABLE:-}" = true ] && enclave=(--enclave "/ehra/$name")
    EHRA_RUN_TOKEN="$RUN_TOKEN" setsid $(node_cmd "$name") "${COMMON[@]}" "${enclave[@]}" "$@" >"$LOGS/$name.log" 2>&1 < /dev/null &
    PIDS[$name]=$!
}

alive() { [ -n "${PIDS[$1]:-}" ] && [ -z "${REAPED[$1]:-}" ] && kill -0 "${PIDS[$1]}" 2>/dev/null; }

declare -A REAPED=()    # nodes whose exit status wait_for_exit already collected
reap() {  # name: record the exit code of a node that ended
    local name="$1"
    [ -n "${PIDS[$1]:-}" ] || return 0
    if [ -z "${REAPED[$name]:-}" ]; then
        wait "${PIDS[$name]}" 2>/dev/null
        CODES[$name]=$?
    fi
    unset "PIDS[$name]"
}

# Up to 0.1 s, returning as soon as a node exits (so a dead node is named at once, not at the
# next poll): `wait -n -p` (bash >= 5.1) collects its status, kept for reap.  Older bash polls.
wait_for_exit() {
    if [ "${BASH_VERSINFO[0]}${BASH_VERSINFO[1]}" -lt 51 ]; then sleep 0.1; return 0; fi
    local timer finished="" status name
    sleep 0.1 & timer=$!
    wait -n -p finished "$timer" "${PIDS[@]}" 2>/dev/null
    status=$?
    if [ "$finished" != "$timer" ]; then
        kill "$timer" 2>/dev/null; wait "$timer" 2>/dev/null
        for name in "${!PIDS[@]}"; do
            [ "${PIDS[$name]}" = "$finished" ] && { CODES[$name]=$status; REAPED[$name]=1; }
        done
    fi
    return 0
}

describe_code() {  # exit code -> text (130/143: a node that stopped on SIGINT/SIGTERM by itself)
    local code="$1"
    case "$code" in
        130|143) echo "status $code: stopped by SIG$(kill -l $((code - 128)))" ;;
        129|13[1-9]|14[0-2]|14[4-9]|15[0-9]) echo "killed by signal $((code - 128)) (SIG$(kill -l $((code - 128)) 2>/dev/null || echo '?'))" ;;
        *) echo "exit code $code" ;;
    esac
}

declare -A STOPPED=()   # nodes this script sent SIGINT: their status 130 is the clean stop we asked for
interrupt() {  # names...: SIGINT (and SIGCONT, for a stopped node) to each running node
    local name
    for name in "$@"; do
        alive "$name" || continue
        STOPPED[$name]=1
        kill -INT -- "-${PIDS[$name]}" 2>/dev/null
        kill -CONT -- "-${PIDS[$name]}" 2>/dev/null
    done
}

# How long a node may take to stop on SIGINT before it is killed.  Each node bounds its own stop
# (ehra_ros.ros.life_cycle: <= 2 s waiting for its samples to be acknowledged, <= 5 s of DDS
# teardown, then it exits with its status), so these must leave room for that plus its finalize
# on a loaded machine: with 10 s, a fault injector whose teardown was slow at RTF 0.17 was killed
# after it had printed its last line, and a complete run ended with status 1.
NODE_STOP_S=20 RECORDER_STOP_S=30

stop_group() {  # timeout_s names...: SIGINT, wait, then SIGKILL
    local timeout="$1" name deadline resend; shift
    interrupt "$@"
    deadline=$((SECONDS + timeout))
    resend=$((SECONDS + 2))
    for name in "$@"; do
        while alive "$name" && [ "$SECONDS" -lt "$deadline" ]; do
            # A node still starting up may have got the first SIGINT before its handler was
            # installed (and lost it): repeat it; a stopping node ignores repeats.
            if [ "$SECONDS" -ge "$resend" ]; then interrupt "$name"; resend=$((SECONDS + 2)); fi
            sleep 0.05
        done
        if alive "$name"; then
            echo "run_rig.sh: $name did not stop on SIGINT within ${timeout} s; killing it" >&2
            kill -KILL -- "-${PIDS[$name]}" 2>/dev/null
        fi
        reap "$name"
    done
}

stop_all() {  # the graph first (each node waits until the recorder acknowledged its samples), recorder last
    stop_group "$NODE_STOP_S" "${SIM_NODES[@]}"
    [ "$RECORD" = 1 ] && stop_group "$RECORDER_STOP_S" recorder
}

stepped() { grep -q 'all nodes ready: stepping' "$LOGS/plant.log" 2>/dev/null; }

tidy_bag() {  # a run that never stepped leaves no bag behind (only an empty one could exist)
    [ "$RECORD" = 1 ] || return 0
    if ! stepped && [ -d "$BAG" ]; then
        "$PY" -m ehra_ros.offline.bag_tools remove-if-empty "$BAG" >/dev/null 2>&1
        [ -d "$BAG" ] || echo "run_rig.sh: the run never started stepping; removed the empty bag $BAG (logs kept in $LOGS)" >&2
    fi
}

on_signal() {
    trap '' INT TERM
    echo "run_rig.sh: interrupted; stopping the nodes" >&2
    stop_all
    tidy_bag
    [ -d "$BAG" ] && echo "bag (partial): $BAG" >&2
    exit 130
}
trap on_signal INT TERM
trap 'for n in "${!PIDS[@]}"; do kill -KILL -- "-${PIDS[$n]}" 2>/dev/null; done' EXIT

WHO="$CONTROLLER"
is_external controller && WHO="external controller"
is_external fdi && WHO="$WHO, external fdi"
echo "ehra rig: $SCENARIO, $WHO, $MODE, ROS_DOMAIN_ID=$ROS_DOMAIN_ID, bag $BAG" >&2
echo "ehra rig: nodes started as '$(node_cmd '<node>')', parameters from $PARAM_DIR" >&2
RECORDER_ARGS=()
[ "${#EXTERNAL[@]}" = 0 ] || RECORDER_ARGS+=(-p "external_nodes:=[$(IFS=,; echo "${EXTERNAL[*]}")]")
[ "$RECORD" = 1 ] && start_node recorder -p "bag_path:=$BAG" -p "run_label:=$LABEL" \
    -p "stop_after_clock_s:=$RUN_SECONDS" -p "stop_wait_for_publishers_s:=20.0" "${RECORDER_ARGS[@]}"
is_external controller || start_node controller --params-file "$PARAM_DIR/controller.yaml" -p "controller_type:=$CONTROLLER"
FDI_ARGS=()
[ -z "$FDI" ] || FDI_ARGS=(-p "fdi_type:=$FDI")
is_external fdi || start_node fdi --params-file "$PARAM_DIR/fdi.yaml" "${FDI_ARGS[@]}"
start_node fault_injector --params-file "$PARAM_DIR/plant.yaml"
PLANT_ARGS=(-p "mode:=$MODE")
[ -z "$STARTUP_TIMEOUT" ] || PLANT_ARGS+=(-p "startup_timeout_s:=$STARTUP_TIMEOUT")
[ "${#EXTERNAL[@]}" = 0 ] || PLANT_ARGS+=(-p "external_nodes:=[$(IFS=,; echo "${EXTERNAL[*]}")]")
start_node plant --params-file "$PARAM_DIR/plant.yaml" "${PLANT_ARGS[@]}"
for role in "${EXTERNAL[@]}"; do
    echo "ehra rig: waiting for the external $role to announce itself on /ehra/run_info (ROS_DOMAIN_ID=$ROS_DOMAIN_ID," \
         "up to ${STARTUP_TIMEOUT:-30} s) ..." >&2
done

# --- supervise: every node is checked when one exits, and at least every 0.1 s -------------
FAILED="" RECORDER_DONE=0 JOINED=0
while alive plant; do
    if [ "$JOINED" = 0 ] && [ "${#EXTERNAL[@]}" -gt 0 ] && stepped; then
        JOINED=1
        grep -o "external [a-z]* joined: .*" "$LOGS/plant.log" | sed 's/^/ehra rig: /' >&2
    fi
    for name in "${ALL_NODES[@]}"; do
        [ "$name" = plant ] && continue
        [ -n "${PIDS[$name]:-}" ] || continue
        alive "$name" && continue
        reap "$name"
        # The recorder ends by itself (status 0) once the run is recorded, possibly just
        # before the plant process has exited.
        if [ "$name" = recorder ] && [ "${CODES[recorder]}" = 0 ]; then RECORDER_DONE=1; continue; fi
        FAILED="$name"
        if [ "${CODES[$name]}" = 7 ]; then  # ros.graph_io.FOREIGN_PUBLISHER_EXIT_CODE
            echo "run_rig.sh: node '$name' stopped the run: $(grep -m1 -o 'foreign publisher on .*' "$LOGS/$name.log");" \
                 "stopping the others; see $LOGS/$name.log" >&2
        elif [ "$name" = recorder ] && [ "${CODES[recorder]}" = 6 ]; then  # the recorder's WRITE_FAILED_EXIT_CODE
            echo "run_rig.sh: the recorder $(grep -m1 -o 'cannot write the bag .*' "$LOGS/recorder.log" | sed 's/; recording stopped.*//');" \
                 "stopping the others; see $LOGS/recorder.log" >&2
        else
            echo "run_rig.sh: node '$name' died during the run ($(describe_code "${CODES[$name]}")); stopping the others; see $LOGS/$name.log" >&2
            tail -n 5 "$LOGS/$name.log" | sed 's/^/  | /' >&2
        fi
        break 2
    done
    wait_for_exit
done

if [ -z "$FAILED" ]; then
    reap plant
    PLANT_CODE="${CODES[plant]}"
    # A run that completed but is not sound (watchdog trips, an end stop, no valve command:
    # ehra_ros.ros.watchdog.run_end_status) ends like a complete one, bag closed, then status 1.
    UNSOUND=""
    [ "$PLANT_CODE" != 0 ] && UNSOUND="$(grep -m1 -o 'run ended non-zero: .*' "$LOGS/plant.log" 2>/dev/null)"
    if [ "$PLANT_CODE" = 0 ] || [ -n "$UNSOUND" ]; then
        # Run complete: stop the graph (samples acknowledged first), then let the recorder
        # finish by itself (it waits for the publishers to leave), SIGINT after 30 s.
        stop_group "$NODE_STOP_S" controller fdi fault_injector
        if [ "$RECORD" = 1 ] && [ "$RECORDER_DONE" = 0 ]; then
            deadline=$((SECONDS + 30))
            while alive recorder && [ "$SECONDS" -lt "$deadline" ]; do sleep 0.05; done
            stop_group "$RECORDER_STOP_S" recorder
        fi
        [ -z "$UNSOUND" ] || echo "run_rig.sh: node 'plant' failed (status $PLANT_CODE): ${UNSOUND#run ended non-zero: }; see $LOGS/plant.log" >&2
    else
        FAILED=plant
        case "$PLANT_CODE" in
            5) why="its watchdog stopped the run: $(grep -m1 'watchdog:' "$LOGS/plant.log" | sed 's/^.*\]: //')" ;;
            7) why="it stopped the run: $(grep -m1 -o 'foreign publisher on .*' "$LOGS/plant.log")" ;;
            3) why="$(grep -m1 'start-up timed out\|start-up failed\|start-up refused' "$LOGS/plant.log" | sed 's/^.*\]: //')" ;;
            11) why="$(grep -m1 -o 'second graph on this domain: .*' "$LOGS/plant.log")" ;;   # ros.startup.SECOND_GRAPH_EXIT_CODE
            2) why="invalid configuration: $(grep -m1 'error' "$LOGS/plant.log")" ;;
            130|143) why="it was stopped by signal $((PLANT_CODE - 128)) before the run completed" ;;
            *) why="$(describe_code "$PLANT_CODE") before the run completed" ;;
        esac
        echo "run_rig.sh: node 'plant' failed (status $PLANT_CODE): $why; stopping the others; see $LOGS/plant.log" >&2
    fi
fi
stop_all
trap - EXIT
tidy_bag

STATUS=0
[ -n "$FAILED" ] && STATUS=1
[ -n "${UNSOUND:-}" ] && STATUS=1
for name in "${ALL_NODES[@]}"; do
    code="${CODES[$name]:-}"
    # A node we stopped with SIGINT after another failed exits 130 (the plant: run incomplete): a clean stop.
    [ -n "$FAILED" ] && [ -n "${STOPPED[$name]:-}" ] && [ "$code" = 130 ] && continue
    [ -n "${UNSOUND:-}" ] && [ "$name" = plant ] && continue
    if [ "$code" != 0 ] && [ "$name" != "$FAILED" ]; then
        reason="$(grep -m1 -o 'dropped every one of its .*' "$LOGS/$name.log" 2>/dev/null)"
        echo "run_rig.sh: node '$name' exited with $(describe_code "$code")${reason:+: $reason}; see $LOGS/$name.log" >&2
        STATUS=1
    fi
done

if [ "$RECORD" = 0 ]; then
    echo "logs: $LOGS (no bag: --no-record)"
    exit "$STATUS"
fi
[ -d "$BAG" ] || exit "$STATUS"
echo "bag: $BAG"
if [ -f "$BAG/metadata.yaml" ]; then
    $EHRA analyze "$BAG" || STATUS=1
else
    echo "run_rig.sh: the bag was not closed (the recorder did not finish): recover what was written with" \
         "'ehra bag reindex $BAG' (or: $PY -m ehra_ros.offline.bag_tools reindex $BAG)" >&2
    STATUS=1
fi
exit "$STATUS"
