#!/usr/bin/env bash
# Run the EHRA rig as a ROS 2 node graph, record it to an MCAP bag, print its summary.
#
#   scripts/run_rig.sh [--case 1|2|3] [--controller abtsmc|tsmc|pidc|pid] [--duration S]
#                      [--mode lockstep|realtime] [--control-period S] [--bag DIR] [--no-record]
#
# Each node is started with `ros2 run ehra_ros <node> --ros-args --params-file ...` where
# ros2 and a built ehra_ros exist (apt ROS 2 Jazzy + colcon build), else with the same
# entry points from the project's .venv (created on first use).  DDS stays on loopback
# (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set) on the caller's ROS_DOMAIN_ID or a
# free one.  --no-record runs without the recorder (benchmarks); node logs still go to
# <bag>.logs/.  Exit status: 0 if every node finished cleanly, non-zero otherwise.
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CASE=3 CONTROLLER=abtsmc DURATION="" MODE=lockstep PERIOD="" BAG="" RECORD=1

usage() { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; }
die() { echo "run_rig.sh: error: $*" >&2; exit 2; }

while [ $# -gt 0 ]; do
    case "$1" in
        --case) CASE="${2:-}"; shift 2 ;;
        --controller) CONTROLLER="${2:-}"; shift 2 ;;
        --duration) DURATION="${2:-}"; shift 2 ;;
        --mode) MODE="${2:-}"; shift 2 ;;
        --control-period) PERIOD="${2:-}"; shift 2 ;;
        --bag) BAG="${2:-}"; shift 2 ;;
        --no-record) RECORD=0; shift ;;
        -h|--help) usage; exit 0 ;;
        *) usage >&2; die "unknown argument '$1'" ;;
    esac
done
case "$CASE" in 1|2|3) ;; *) die "--case must be 1, 2 or 3, got '$CASE'" ;; esac
case "$CONTROLLER" in abtsmc|tsmc|pidc|pid) ;; *) die "--controller must be abtsmc, tsmc, pidc or pid, got '$CONTROLLER'" ;; esac
case "$MODE" in lockstep|realtime) ;; *) die "--mode must be lockstep or realtime, got '$MODE'" ;; esac
is_positive() { [[ "$1" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] && awk "BEGIN{exit !($1 > 0)}"; }
[ -z "$DURATION" ] || is_positive "$DURATION" || die "--duration must be a positive number of seconds, got '$DURATION'"
[ -z "$PERIOD" ] || is_positive "$PERIOD" || die "--control-period must be a positive number of seconds, got '$PERIOD'"

# --- how to start a node -----------------------------------------------------------------
if command -v ros2 >/dev/null 2>&1 && PREFIX="$(ros2 pkg prefix ehra_ros 2>/dev/null)"; then
    CONFIG="$PREFIX/share/ehra_ros/config"
    node_cmd() { echo ros2 run ehra_ros "$1"; }
else
    bash "$ROOT/scripts/setup_venv.sh" >&2 || die "could not set up the venv (.venv)"
    CONFIG="$ROOT/config"
    node_cmd() { echo "$ROOT/.venv/bin/$1"; }
fi
EHRA="$(node_cmd ehra)"

export EHRA_NO_VENV=1
# shellcheck source=ros_env.sh
. "$ROOT/scripts/ros_env.sh"
ROS_DOMAIN_ID="$(ehra_pick_domain_id)"
export ROS_DOMAIN_ID

LABEL="case${CASE}_${CONTROLLER}"
[ -n "$BAG" ] || BAG="$ROOT/bags/$(date +%Y%m%d-%H%M%S)_${LABEL}"
[ -e "$BAG" ] && die "bag directory $BAG already exists; choose another --bag (recordings are never overwritten)"
mkdir -p "$(dirname "$BAG")" || die "cannot create $(dirname "$BAG")"
LOGS="${BAG}.logs"
mkdir -p "$LOGS" || die "cannot create $LOGS"

COMMON=(--ros-args --params-file "$CONFIG/rig.yaml" -p "scenario:=case$CASE")
[ "$RECORD" = 1 ] || COMMON+=(-p "recording:=false")
[ -z "$PERIOD" ] || COMMON+=(-p "control_period_s:=$PERIOD")
[ -z "$DURATION" ] || COMMON+=(-p "duration_s:=$DURATION")
RUN_SECONDS="${DURATION:-$(awk '/^duration_s:/ {print $2}' "$CONFIG/scenarios/case$CASE.yaml")}"

declare -A PIDS=()
ORDER=(controller fdi fault_injector plant)
[ "$RECORD" = 1 ] && ORDER=(recorder "${ORDER[@]}")

start_node() {  # name, extra args...; own session so a signal reaches its whole process tree
    local name="$1"; shift
    # shellcheck disable=SC2046
    setsid $(node_cmd "$name") "${COMMON[@]}" "$@" >"$LOGS/$name.log" 2>&1 < /dev/null &
    PIDS[$name]=$!
}

alive() { [ -n "${PIDS[$1]:-}" ] && kill -0 "${PIDS[$1]}" 2>/dev/null; }

stop_nodes() {  # SIGINT every running node, wait up to 10 s, then SIGKILL what is left
    local name deadline
    for name in "${ORDER[@]}"; do
        [ -n "${PIDS[$name]:-}" ] && alive "$name" && kill -INT -- "-${PIDS[$name]}" 2>/dev/null
    done
    deadline=$((SECONDS + 10))
    for name in "${ORDER[@]}"; do
        [ -n "${PIDS[$name]:-}" ] || continue
        while alive "$name" && [ "$SECONDS" -lt "$deadline" ]; do sleep 0.05; done
        if alive "$name"; then
            echo "run_rig.sh: $name did not stop on SIGINT; killing it" >&2
            kill -KILL -- "-${PIDS[$name]}" 2>/dev/null
        fi
    done
}

declare -A CODES=()
collect() {  # exit codes of all nodes (after they ended)
    local name
    for name in "${ORDER[@]}"; do
        [ -n "${PIDS[$name]:-}" ] || continue
        wait "${PIDS[$name]}" 2>/dev/null
        CODES[$name]=$?
    done
}

on_signal() {
    echo "run_rig.sh: interrupted; stopping the nodes" >&2
    stop_nodes
    collect
    echo "bag (partial): $BAG" >&2
    exit 130
}
trap on_signal INT TERM
trap 'for n in "${!PIDS[@]}"; do kill -KILL -- "-${PIDS[$n]}" 2>/dev/null; done' EXIT

echo "ehra rig: case $CASE, $CONTROLLER, $MODE, ROS_DOMAIN_ID=$ROS_DOMAIN_ID, bag $BAG" >&2
[ "$RECORD" = 1 ] && start_node recorder -p "bag_path:=$BAG" -p "run_label:=$LABEL" \
    -p "stop_after_clock_s:=$RUN_SECONDS"
start_node controller --params-file "$CONFIG/controller.yaml" -p "controller_type:=$CONTROLLER"
start_node fdi --params-file "$CONFIG/fdi.yaml"
start_node fault_injector
start_node plant --params-file "$CONFIG/plant.yaml" -p "mode:=$MODE"

FAILED=""
while alive plant; do
    for name in "${ORDER[@]}"; do
        [ "$name" = plant ] && continue
        [ -n "${PIDS[$name]:-}" ] || continue
        if ! alive "$name"; then
            wait "${PIDS[$name]}"; code=$?
            # The recorder ends by itself (status 0) once the final /clock is recorded,
            # possibly just before the plant process has exited.
            if [ "$name" = recorder ] && [ "$code" = 0 ]; then CODES[recorder]=0; unset 'PIDS[recorder]'; continue; fi
            FAILED="$name"
            echo "run_rig.sh: node '$name' died (exit code $code) during the run; see $LOGS/$name.log" >&2
            tail -n 5 "$LOGS/$name.log" >&2
            break 2
        fi
    done
    sleep 0.1
done

if [ -z "$FAILED" ] && [ "$RECORD" = 1 ]; then
    # The recorder stops by itself shortly after the final /clock; give it time to close the bag.
    deadline=$((SECONDS + 30))
    while alive recorder && [ "$SECONDS" -lt "$deadline" ]; do sleep 0.05; done
fi
stop_nodes
collect
trap - EXIT

STATUS=0
for name in "${ORDER[@]}"; do
    code="${CODES[$name]:-}"
    if [ "$code" != 0 ]; then
        echo "run_rig.sh: node '$name' exited with status $code; see $LOGS/$name.log" >&2
        STATUS=1
    fi
done
[ -n "$FAILED" ] && STATUS=1

if [ "$RECORD" = 0 ]; then
    echo "logs: $LOGS (no bag: --no-record)"
    exit "$STATUS"
fi
echo "bag: $BAG"
if [ -f "$BAG/metadata.yaml" ]; then
    $EHRA analyze "$BAG" || STATUS=1
else
    echo "run_rig.sh: the bag was not finalised (no metadata.yaml)" >&2
    STATUS=1
fi
exit "$STATUS"
