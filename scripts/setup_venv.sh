#!/usr/bin/env bash
# Create or update the project venv at <repo>/.venv (idempotent).
#
#   scripts/setup_venv.sh            # python3 from PATH
#   EHRA_PYTHON=python3.12 scripts/setup_venv.sh
#
# Installs requirements-ros-pip.txt (ROS 2 Jazzy wheels from PyPI) and the
# package itself in editable mode with its dask extra (test_sweep_dask runs the
# sweep on a LocalCluster, and in CI no test may skip), then makes sure every
# console script of the package (ehra, plant, fault_injector, fdi, controller,
# recorder, player) is runnable from .venv/bin. A stamp file keyed on a hash of the requirements, setup.py,
# setup.cfg and the interpreter version makes a second run a no-op (one line).
set -euo pipefail

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$REPO_ROOT/.venv"
PYTHON="${EHRA_PYTHON:-python3}"
REQUIREMENTS="$REPO_ROOT/requirements-ros-pip.txt"
STAMP="$VENV/.ehra_setup_stamp"
ENTRY_POINTS=(ehra plant fault_injector fdi controller recorder player)

input_hash() {
    {
        cat "$REQUIREMENTS" "$REPO_ROOT/setup.py" "$REPO_ROOT/setup.cfg"
        "$PYTHON" -c 'import sys; print(sys.version)'
    } | sha256sum | cut -d' ' -f1
}

venv_complete() {
    [ -x "$VENV/bin/python" ] || return 1
    [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$1" ] || return 1
    local name
    for name in "${ENTRY_POINTS[@]}"; do
        [ -x "$VENV/bin/$name" ] || return 1
    done
    "$VENV/bin/python" -c "$IMPORT_CHECK" 2>/dev/null
}

# What the nodes and the tests need from the venv; the stamp is written only once this works.
IMPORT_CHECK='import rclpy, rclpy.executors, std_msgs.msg, sensor_msgs.msg, rosgraph_msgs.msg, diagnostic_msgs.msg, rosbags, mcap, numpy, matplotlib, yaml, distributed, xdist, pytest_timeout, ehra_ros'

HASH="$(input_hash)"
if venv_complete "$HASH"; then
    echo "ehra_ros venv up to date: $VENV"
    exit 0
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "creating venv $VENV with $("$PYTHON" --version)"
    "$PYTHON" -m venv "$VENV"
fi
rm -f "$STAMP"
"$VENV/bin/python" -m pip install --upgrade pip setuptools wheel
"$VENV/bin/python" -m pip install -r "$REQUIREMENTS"
"$VENV/bin/python" -m pip install -e "$REPO_ROOT[dask]"

# pip's PEP 660 editable install puts console scripts in .venv/bin (setup.cfg's
# install_scripts=$base/lib/ehra_ros only applies to `setup.py install` /
# colcon builds, for `ros2 run`). Cover the other layouts too: link scripts that
# landed in .venv/lib/ehra_ros, and write a wrapper for any still missing.
"$VENV/bin/python" - "$VENV" "${ENTRY_POINTS[@]}" <<'PY'
import importlib.metadata
import os
import sys
from pathlib import Path

venv, names = Path(sys.argv[1]), sys.argv[2:]
bin_dir, ros_lib_dir = venv / 'bin', venv / 'lib' / 'ehra_ros'
entry_points = {ep.name: ep for ep in importlib.metadata.distribution('ehra_ros').entry_points
                if ep.group == 'console_scripts'}
for name in names:
    target = bin_dir / name
    if target.exists():
        continue
    if (ros_lib_dir / name).exists():
        target.symlink_to(ros_lib_dir / name)
        print(f'linked {target} -> {ros_lib_dir / name}')
        continue
    entry_point = entry_points[name]
    target.write_text(
        f'#!{bin_dir / "python"}\n'
        'import sys\n'
        f'from {entry_point.module} import {entry_point.attr}\n'
        f'sys.exit({entry_point.attr}())\n')
    target.chmod(0o755)
    print(f'wrote wrapper {target} for {entry_point.value}')
PY

if ! import_error="$("$VENV/bin/python" -c "$IMPORT_CHECK" 2>&1)"; then
    echo "setup_venv.sh: error: the venv at $VENV does not import what ehra_ros needs: $(printf '%s' "$import_error" | tail -n 1)" >&2
    exit 1
fi
echo "$HASH" > "$STAMP"
echo "ehra_ros venv ready: $VENV (activate: source $VENV/bin/activate)"
