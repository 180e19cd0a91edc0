#!/usr/bin/env bash
# Run the test suite: sets up .venv on first use, keeps DDS on loopback on a free domain.
#   scripts/test.sh [pytest args...]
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
exec "$ROOT/.venv/bin/python" -m pytest test/ -q "$@"
