#!/usr/bin/env bash
# The paper's comparison table from graph runs: 3 cases x 4 controllers, one bag each.
#
#   scripts/run_paper_table.sh [DIR] [--duration S] [--control-period S]
#
# Runs scripts/run_rig.sh 12 times in sequence (lockstep) into DIR (default
# bags/paper_table_<YYYYmmdd-HHMMSS>/, bags named case<N>_<controller>), then prints the
# table of `ehra analyze` over all bags, which equals `ehra sim --table` (lockstep graph
# runs are bit-exact with the in-process runner).  Exit status: non-zero if any run or
# the analysis failed (the table of the bags that succeeded is still printed).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DIR="" RIG_ARGS=()
usage() { sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
    case "$1" in
        --duration|--control-period) [ $# -ge 2 ] || { usage >&2; exit 2; }; RIG_ARGS+=("$1" "$2"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        -*) usage >&2; echo "run_paper_table.sh: error: unknown option '$1'" >&2; exit 2 ;;
        *) [ -z "$DIR" ] || { echo "run_paper_table.sh: error: one DIR only" >&2; exit 2; }; DIR="$1"; shift ;;
    esac
done
[ -n "$DIR" ] || DIR="$ROOT/bags/paper_table_$(date +%Y%m%d-%H%M%S)"
mkdir -p "$DIR" || { echo "run_paper_table.sh: error: cannot create $DIR" >&2; exit 2; }

BAGS=() FAILED=() CHILD=""
on_signal() {  # stop the running graph (run_rig.sh finalises its bag), then give up
    echo "run_paper_table.sh: interrupted" >&2
    [ -z "$CHILD" ] || { kill -TERM "$CHILD" 2>/dev/null; wait "$CHILD"; }
    exit 130
}
trap on_signal INT TERM
for CASE in 1 2 3; do
    for CONTROLLER in pid pidc tsmc abtsmc; do
        BAG="$DIR/case${CASE}_${CONTROLLER}"
        echo "=== case $CASE, $CONTROLLER -> $BAG" >&2
        START=$SECONDS
        # In the background + wait, so that a signal to this script is handled at once.
        bash "$ROOT/scripts/run_rig.sh" --case "$CASE" --controller "$CONTROLLER" --bag "$BAG" \
            "${RIG_ARGS[@]}" >"$BAG.run.log" 2>&1 &
        CHILD=$!
        wait "$CHILD"; CODE=$?; CHILD=""
        if [ "$CODE" = 0 ]; then
            echo "    done in $((SECONDS - START)) s" >&2
        else
            echo "    FAILED (see $BAG.run.log and $BAG.logs/)" >&2
            tail -n 5 "$BAG.run.log" >&2
            FAILED+=("case${CASE}_${CONTROLLER}")
        fi
        [ -f "$BAG/metadata.yaml" ] && BAGS+=("$BAG")
    done
done

if [ -x "$ROOT/.venv/bin/ehra" ]; then EHRA="$ROOT/.venv/bin/ehra"; else EHRA="ehra"; fi
STATUS=0
if [ ${#BAGS[@]} -gt 0 ]; then
    "$EHRA" analyze "${BAGS[@]}" || STATUS=1
fi
if [ ${#FAILED[@]} -gt 0 ]; then
    echo "run_paper_table.sh: ${#FAILED[@]} run(s) failed: ${FAILED[*]}" >&2
    STATUS=1
fi
exit "$STATUS"
