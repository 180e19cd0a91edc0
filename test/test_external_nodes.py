"""Bring your own node: a user's controller or FDI joins the rig by the contract alone.

scripts/run_rig.sh starts with ``--external controller`` (or ``fdi``) and the example package
examples/my_pid_controller is started beside it as the user would, with only the package on
PYTHONPATH (rclpy and the standard messages from the venv's site-packages) and ``-X importtime``
to prove it never imports ehra_ros.  The bag is then checked against the same law computed
in-process, and the start-up failures (no announcement, an invalid one) must name the problem
in one line.  Each lockstep graph run is 5 s simulated (the case-1 fault is detected at
~4.62 s); the realtime one 2 s at 200 Hz.
"""
from __future__ import annotations

import ast
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.graph]

from ehra_ros.ros import contract  # noqa: E402
from ehra_ros.offline.bag_analysis import COMMAND, complete_steps, read_bag, run_metrics  # noqa: E402
from ehra_ros.model.config import load_rig_config  # noqa: E402
from ehra_ros.sim.runner import run  # noqa: E402
from helpers import assert_no_orphans  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUN_RIG = ROOT / 'scripts' / 'run_rig.sh'
EXAMPLE = ROOT / 'examples' / 'my_pid_controller'
DURATION_S = 5.0
STEPS = 5000
#: The FDI test's case 1, cut to 2.5 s with its sensor fault at 1 s: the same fault, half the steps.
#: (The controller test keeps case 1 at 5 s: its detection instant matches the in-process PIDC's
#: within 2 ms there, but is 7-10 ms off with the fault at 1 or 2 s, the external PID's
#: trajectory differing slightly.)
SHORT_DURATION_S = 2.5
SHORT_SENSOR_FAULT_ONSET_S = 1.0
#: The example's own imports: rclpy, the standard message packages and the standard library.
ALLOWED_IMPORTS = {'rclpy', 'std_msgs', 'sensor_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'setuptools',
                   'my_pid_controller'}
#: The plugins (docs/your_algorithm.md) run inside the rig's own processes: its ROS-free model and numpy.
PLUGIN_SOURCE, PLUGIN_IMPORTS = 'plugins.py', {'numpy', 'ehra_ros.model.observer', 'ehra_ros.model.protocols'}


def _wait_for_text(path: Path, text: str, timeout_s: float, process) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors='replace'):
            return True
        if process.poll() is not None:
            return False
        time.sleep(0.2)
    return False


@dataclasses.dataclass
class ExternalRun:
    script_code: int
    script_stderr: str
    node_code: int | None
    node_stderr: str
    bag: Path


def run_with_external(tmp_path: Path, role: str, node_module: str | None, *rig_args: str,
                      announce: dict | None = None, scenario: Path | None = None) -> ExternalRun:
    """run_rig.sh --external ROLE; once it says it waits, start the example module (or, with
    ``announce``, a stub publishing that announcement); both end by themselves."""
    bag = tmp_path / 'bag'
    err = tmp_path / 'run_rig.err'
    with err.open('w') as err_file:
        case = ['--case', '1', '--duration', str(DURATION_S)] if scenario is None else ['--scenario', str(scenario)]
        script = subprocess.Popen(['bash', str(RUN_RIG), *case, '--bag', str(bag),
                                   '--external', role, *rig_args], stdout=subprocess.DEVNULL, stderr=err_file)
    node = None
    try:
        assert _wait_for_text(err, f'waiting for the external {role} to announce itself on /ehra/run_info', 120,
                              script), err.read_text()
        env = dict(os.environ, PYTHONPATH=str(EXAMPLE))   # the package only: no ehra_ros on the path
        if node_module is not None:
            command = [sys.executable, '-X', 'importtime', '-m', node_module]
        elif announce is not None:
            command = [sys.executable, '-c', STUB_ANNOUNCER, json.dumps(announce)]
        if node_module is not None or announce is not None:
            node = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        script.wait(timeout=400)
        node_stderr = ''
        if node is not None:
            if announce is not None:
                # The stub is scaffolding: its rclpy teardown can hang (issue 14), so it is not
                # asked to stop but killed; what is tested here is the script's reaction.
                node.kill()
            node_stderr = node.communicate(timeout=60)[1]
    finally:
        for process in (script, node):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()
    return ExternalRun(script.returncode, err.read_text(), None if node is None else node.returncode, node_stderr,
                       bag)


#: A node that publishes one announcement (argv[1]) latched on /ehra/run_info and waits.
STUB_ANNOUNCER = """
import sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('stub_controller')
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
node.create_publisher(String, '/ehra/run_info', qos).publish(String(data=sys.argv[1]))
try:
    rclpy.spin(node)
except BaseException:
    pass
"""


def short_case1(directory: Path) -> Path:
    """The scenario file of the short case 1 (SHORT_DURATION_S, the sensor fault at SHORT_SENSOR_FAULT_ONSET_S)."""
    import yaml

    scenario = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'case1.yaml').read_text())
    scenario.update(name='case1_short', duration_s=SHORT_DURATION_S)
    scenario['sensor_fault']['onset_s'] = SHORT_SENSOR_FAULT_ONSET_S
    path = directory / 'case1_short.yaml'
    path.write_text(yaml.safe_dump(scenario))
    return path


def in_process_metrics(controller: str, scenario_file: Path | None = None, fdi=None):
    """Case 1 for DURATION_S (or ``scenario_file``) in-process; ``fdi``: a replacement of the NUIO
    (update(sample) -> FdiOutput)."""
    if scenario_file is None:
        config = load_rig_config('case1', controller)
        config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=DURATION_S))
    else:
        config = load_rig_config(str(scenario_file), controller)
    if fdi is None:
        return run(config).metrics
    from ehra_ros.sim import runner

    class Rig(runner.Rig):
        def __init__(self, config):
            super().__init__(config)
            self.fdi = fdi

    original = runner.Rig
    runner.Rig = Rig
    try:
        return runner.run(config).metrics
    finally:
        runner.Rig = original


class ResidualFdi:
    """The example's residual-threshold law, in-process (pure python)."""

    def __init__(self, period_s: float, threshold_deg: float = 5.0):
        self.period_s, self.threshold = period_s, math.radians(threshold_deg)
        self.estimate, self.velocity = None, math.nan

    def update(self, sample):
        from ehra_ros.model.observer import FdiOutput

        if self.estimate is None:
            self.estimate = sample.angle_rad
        elif math.isfinite(self.velocity):
            self.estimate += self.period_s * self.velocity
        self.velocity = sample.velocity_rad_s
        residual = sample.angle_rad - self.estimate
        detected = abs(residual) >= self.threshold
        return FdiOutput(sample.time_s, self.estimate, residual, detected,
                         self.estimate if detected else sample.angle_rad, True)


def imported_modules(importtime_stderr: str) -> set[str]:
    """The modules a ``python -X importtime`` run imported (the venv's editable-install finder
    of ehra_ros, ``__editable___ehra_ros_..._finder``, is site's, not an import of ehra_ros)."""
    return {line.rsplit('|', 1)[1].strip() for line in importtime_stderr.splitlines()
            if line.startswith('import time:') and '|' in line}


def assert_complete_bag(bag: Path, steps: int = STEPS):
    recorded = read_bag(bag)
    metrics = run_metrics(recorded)
    assert recorded.closed and not recorded.notes, recorded.notes
    assert metrics.samples == steps and complete_steps(recorded, (COMMAND,)) == steps
    assert recorded.counts[contract.VALVE_COMMAND] == steps
    return recorded, metrics


def test_example_sources_import_only_rclpy_the_standard_messages_and_the_stdlib():
    """The example's nodes never import ehra_ros; its plugins only ehra_ros's ROS-free protocols."""
    sources = sorted(EXAMPLE.rglob('*.py'))
    assert {p.name for p in sources} >= {'setup.py', 'controller.py', 'residual_fdi.py', PLUGIN_SOURCE}
    for path in sources:
        if path.name == PLUGIN_SOURCE:
            imported = {name for node in ast.walk(ast.parse(path.read_text(), str(path)))
                        for name in ([a.name for a in node.names] if isinstance(node, ast.Import) else
                                     [node.module] if isinstance(node, ast.ImportFrom) else [])}
            assert {name for name in imported if name.split('.')[0] not in sys.stdlib_module_names} \
                <= PLUGIN_IMPORTS | {'__future__'}, imported
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                assert top in ALLOWED_IMPORTS or top in sys.stdlib_module_names, f'{path}: imports {name}'
    assert (EXAMPLE / 'package.xml').exists() and (EXAMPLE / 'resource' / 'my_pid_controller').exists()


def test_external_controller_tracks_case_1_as_the_in_process_pidc(tmp_path, ros_domain_id):
    result = run_with_external(tmp_path, 'controller', 'my_pid_controller.controller', '--controller', 'pidc')
    assert result.script_code == 0, result.script_stderr[-3000:]
    assert "external controller joined: 'my_pid'" in result.script_stderr
    assert result.node_code == 0, result.node_stderr[-3000:]
    imported = imported_modules(result.node_stderr)
    assert 'rclpy' in imported and 'sensor_msgs.msg' in imported
    assert not [name for name in imported if name.split('.')[0] == 'ehra_ros']
    recorded, metrics = assert_complete_bag(result.bag)
    assert recorded.controller_name == 'my_pid' and recorded.controller_type == 'my_pid'
    assert recorded.is_external('controller') and not recorded.is_external('fdi')
    assert contract.validate_announcement(recorded.run_info['controller']) == []
    expected = in_process_metrics('pidc')
    assert metrics.l2_error_deg == pytest.approx(expected.l2_error_deg, rel=0.10)
    assert metrics.detection_time_s == pytest.approx(expected.detection_time_s, abs=2e-3)
    assert metrics.paper_l2_error_deg is None   # not the paper's method: no paper figure beside it
    assert_no_orphans(ros_domain_id)


def test_external_fdi_with_the_built_in_pidc_matches_the_same_law_in_process(tmp_path, ros_domain_id):
    scenario = short_case1(tmp_path)
    result = run_with_external(tmp_path, 'fdi', 'my_pid_controller.residual_fdi', '--controller', 'pidc',
                               scenario=scenario)
    assert result.script_code == 0, result.script_stderr[-3000:]
    assert result.node_code == 0, result.node_stderr[-3000:]
    assert 'rclpy' in imported_modules(result.node_stderr)
    assert not [name for name in imported_modules(result.node_stderr) if name.split('.')[0] == 'ehra_ros']
    steps = round(SHORT_DURATION_S / 0.001)
    recorded, metrics = assert_complete_bag(result.bag, steps)
    assert recorded.controller_type == 'pidc+residual_fdi' and recorded.is_external('fdi')
    assert recorded.counts[contract.FAULT_FLAG] == recorded.counts[contract.ESTIMATED_ANGLE] == steps
    expected = in_process_metrics('pidc', scenario, ResidualFdi(0.001))
    assert metrics.l2_error_deg == pytest.approx(expected.l2_error_deg, rel=0.10)
    assert metrics.detection_time_s == pytest.approx(expected.detection_time_s, abs=2e-3)
    assert SHORT_SENSOR_FAULT_ONSET_S < metrics.detection_time_s < SHORT_SENSOR_FAULT_ONSET_S + 1.0
    assert metrics.false_alarms_before_onset == 0
    assert_no_orphans(ros_domain_id)


def test_an_invalid_announcement_stops_the_start_up_with_one_line_naming_it(tmp_path, ros_domain_id):
    result = run_with_external(tmp_path, 'controller', None, '--startup-timeout', '60',
                               announce={'node': 'controller', 'contract_version': 1})
    assert result.script_code == 1
    lines = [line for line in result.script_stderr.splitlines() if 'invalid announcement' in line]
    assert len(lines) == 1, result.script_stderr
    assert "missing field 'name'" in lines[0] and "'contract_version' is 1" in lines[0], lines[0]
    assert 'external controller' in lines[0] and 'timed out' not in result.script_stderr
    assert not result.bag.exists()   # never stepped: no bag left behind
    assert_no_orphans(ros_domain_id)


def test_a_missing_external_node_times_out_naming_it(tmp_path, ros_domain_id):
    result = run_with_external(tmp_path, 'controller', None, '--startup-timeout', '3')
    assert result.script_code == 1
    lines = [line for line in result.script_stderr.splitlines() if 'start-up timed out' in line]
    assert len(lines) == 1, result.script_stderr
    assert 'no announcement on /ehra/run_info from the external controller' in lines[0], lines[0]
    assert_no_orphans(ros_domain_id)


@pytest.mark.timing   # a realtime graph keeping pace: beside another test it answered 349 of 400 (CI)
def test_external_controller_in_realtime_runs_to_the_end_and_exits_by_itself(tmp_path, ros_domain_id):
    """Realtime (200 Hz, 2 s): the plant steps on its wall-clock timer with the newest command;
    the external node keeps up, the run completes and the node ends by itself at the end."""
    result = run_with_external(tmp_path, 'controller', 'my_pid_controller.controller', '--mode', 'realtime',
                               '--control-period', '0.005', '--duration', '2')
    assert result.script_code == 0, result.script_stderr[-3000:]
    assert result.node_code == 0 and 'run complete at t = 2 s' in result.node_stderr, result.node_stderr[-2000:]
    recorded = read_bag(result.bag)
    assert recorded.controller_type == 'my_pid' and recorded.run_info['plant']['mode'] == 'realtime'
    assert recorded.counts[contract.VALVE_COMMAND] > 0
    # The plant used its commands (not only the bag saw them): nearly every sample answered, and
    # the vane tracked the reference (a plant that dropped them centres the valve and stays at 0).
    assert recorded.command_latency_us['count'] >= 0.9 * 400, recorded.command_latency_us
    reference_rms_deg = float(np.degrees(np.sqrt(np.mean(recorded.series['truth'][:, 5] ** 2))))
    assert run_metrics(recorded).l2_error_deg < min(1.0, reference_rms_deg / 3), reference_rms_deg
    assert_no_orphans(ros_domain_id)
