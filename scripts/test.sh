#!/usr/bin/env bash
# Run the test suite: sets up .venv on first use, keeps DDS on loopback on a free domain.
#   scripts/test.sh [pytest args...]
#
# Two parts, each with the given pytest args:
#   1. every test not marked `timing`, EHRA_TEST_JOBS at a time (pytest-xdist; default: the CPU
#      count, at most 4): the graph tests are CPU-bound but a graph keeps only ~1.2 cores busy,
#      so an in-process test fits beside it.  A module goes to one worker whole, with the
#      modules that share its session runs (conftest.SHARED_RUN_FIXTURES), so each run is made once;
#   2. the `timing` tests (a wall-clock bound: a rate, a latency, a node named within 0.1 s, a
#      realtime graph keeping pace), one at a time, so nothing else of the suite loads the
#      machine while they measure.
# A `-m EXPR` given here selects within both parts.  EHRA_TEST_JOBS=1: part 1 runs in-process too.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_venv.sh"
export EHRA_NO_VENV=1
# The venv is checked once here, not again by each of the ~60 scripts/run_rig.sh runs of the suite.
export EHRA_VENV_READY=1
# shellcheck source=ros_env.sh
. "$ROOT/scripts/ros_env.sh"
ROS_DOMAIN_ID="$(ehra_pick_domain_id)"
export ROS_DOMAIN_ID
cd "$ROOT"

MARK="" ARGS=()
while [ $# -gt 0 ]; do
    case "$1" in
        -m) [ $# -ge 2 ] || { echo "scripts/test.sh: -m needs an expression" >&2; exit 4; }
            MARK="$2"; shift 2 ;;
        -m?*) MARK="${1#-m}"; shift ;;
        *) ARGS+=("$1"); shift ;;
    esac
done
within() { if [ -n "$MARK" ]; then echo "($MARK) and ($1)"; else echo "$1"; fi; }

CPUS="$(nproc 2>/dev/null || echo 1)"
JOBS="${EHRA_TEST_JOBS:-$(( CPUS < 4 ? CPUS : 4 ))}"
case "$JOBS" in ''|*[!0-9]*|0) echo "scripts/test.sh: EHRA_TEST_JOBS must be a whole number >= 1, got '$JOBS'" >&2; exit 4 ;; esac
PARALLEL=()
[ "$JOBS" -gt 1 ] && PARALLEL=(-n "$JOBS" --dist loadgroup)

PYTEST=("$ROOT/.venv/bin/python" -m pytest -q)
# Shared-memory segments of Fast DDS processes that died (the reliability tests SIGKILL nodes on
# purpose) stay in RAM for good: remove the dead ones (ehra_ros.ros.dds_env), before and after.
clean_shm() {
    "$ROOT/.venv/bin/python" -c 'from ehra_ros.ros.dds_env import remove_zombie_shm_segments as r
n, size = r()
if n: print(f"removed {n} shared-memory segment(s) of dead Fast DDS processes ({size / 2**20:.1f} MiB)")' || true
}
clean_shm
START=$SECONDS
echo "== tests, part 1 of 2: all but the timing tests, $JOBS at a time"
set +e
"${PYTEST[@]}" "${PARALLEL[@]}" -m "$(within 'not timing')" "${ARGS[@]}"
FIRST=$?
PART1=$((SECONDS - START))
echo "== tests, part 2 of 2: the timing tests, one at a time"
"${PYTEST[@]}" -m "$(within 'timing')" "${ARGS[@]}"
SECOND=$?
set -e
clean_shm
# 5: pytest collected nothing in that part (a selection without timing tests, or only those).
summary() { case "$1" in 0) echo passed ;; 5) echo "no tests selected" ;; *) echo "FAILED (pytest status $1)" ;; esac; }
echo "== tests: part 1 $(summary "$FIRST") in ${PART1} s, part 2 $(summary "$SECOND") in $((SECONDS - START - PART1)) s"
if [ "$FIRST" = 5 ] && [ "$SECOND" = 5 ]; then exit 5; fi
for code in "$FIRST" "$SECOND"; do
    [ "$code" = 0 ] || [ "$code" = 5 ] || exit "$code"
done
exit 0
