"""The real node graph (separate processes, started by scripts/run_rig.sh) against the
in-process runner, the nodes' parameter validation, and clean shutdown on signals."""
from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.graph]

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import contract  # noqa: E402
from ehra_ros.offline.bag_analysis import read_bag, run_metrics  # noqa: E402
from ehra_ros.model.config import load_rig_config  # noqa: E402
from ehra_ros.sim.runner import run  # noqa: E402
from helpers import assert_no_orphans  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUN_RIG = ROOT / 'scripts' / 'run_rig.sh'
CONFIG = ROOT / 'config'


def in_process(case: str, controller: str, duration_s: float):
    config = load_rig_config(case, controller)
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration_s))
    return run(config)


@pytest.fixture(scope='module')
def case1_graph_run(case1_abtsmc_graph):
    """The session's 5 s case-1 ABTSMC lockstep graph run (conftest; covers the 4 s onset and detection)."""
    return case1_abtsmc_graph.bag, case1_abtsmc_graph.result


def test_graph_run_prints_its_bag_and_the_in_process_table(case1_graph_run):
    """run_rig.sh's summary (the fixture checked its status): the bag's path, then `ehra analyze`'s
    table, which is `ehra sim`'s table of the same 5 s run."""
    from ehra_ros.model.metrics import format_table

    bag, result = case1_graph_run
    assert result.stdout.splitlines()[0] == f'bag: {bag}', result.stdout[:500]
    sim_table = format_table([in_process('case1', 'abtsmc', 5.0).metrics])
    assert sim_table in result.stdout, (sim_table, result.stdout[:2000])


def test_every_node_log_reports_its_cpu_after_start_up_for_the_bench(case1_graph_run):
    from ehra_ros.ros import node_reports

    bag, _ = case1_graph_run
    logs = {p.stem: p.read_text() for p in Path(f'{bag}.logs').glob('*.log')}
    usage = {name: u for text in logs.values() for name, u in node_reports.parse_resource_lines(text).items()}
    cpu = {name: u.cpu_after_startup_s for name, u in usage.items()}
    assert set(cpu) == {'plant', 'fault_injector', 'fdi', 'controller', 'recorder'} and None not in cpu.values()
    # Plausible, not just positive: every node handled >= 5000 messages at tens of us each, and
    # together they cannot have used more than the two cores over the run's wall time (+ the
    # recorder's finalisation and each node's exit after the run, a few seconds).
    pace = node_reports.parse_run_complete(logs['plant'])
    steps, wall_s = pace.steps, pace.wall_s
    assert int(steps) == 5000
    assert all(seconds > 0.05 for seconds in cpu.values()), cpu
    assert sum(cpu.values()) < 2.0 * (float(wall_s) + 5.0), (cpu, wall_s)


def test_graph_bag_counts_equal_the_steps(case1_graph_run):
    bag, _ = case1_graph_run
    recorded = read_bag(bag)
    steps = 5000
    for topic in contract.STEP_TOPICS:
        assert recorded.counts[topic] == steps, topic
    clock_every = round(recorded.run_info['plant']['clock_period_s'] / recorded.control_period_s)
    assert clock_every == 10 and recorded.counts[contract.CLOCK] == steps // clock_every + 1  # + the run's end
    assert set(recorded.run_info) == {'plant', 'fault_injector', 'fdi', 'controller'}
    assert recorded.scenario['name'] == 'case1'
    # The plant's run summary is in the bag: its pace and the command latency of every sample.
    summary = recorded.run_summary
    assert summary is not None and summary['mode'] == 'lockstep' and int(summary['steps']) == steps
    latency = recorded.command_latency_us
    assert latency['count'] == steps and 0 < latency['median'] <= latency['p99'] <= latency['max']


def test_graph_run_equals_the_in_process_runner(case1_graph_run):
    bag, _ = case1_graph_run
    recorded = read_bag(bag)
    graph = run_metrics(recorded)
    reference = in_process('case1', 'abtsmc', 5.0)
    assert graph.l2_error_deg == pytest.approx(reference.metrics.l2_error_deg, abs=1e-6)
    assert graph.detection_time_s == reference.metrics.detection_time_s
    assert graph.detection_time_s is not None and 4.0 < graph.detection_time_s < 5.0
    # Lockstep is deterministic: the recorded trajectories are the runner's, to the bit.
    truth = recorded.series[bag_analysis.TRUTH]
    assert np.array_equal(truth[:, 1], reference.trace['true_angle_rad'])
    assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
    assert np.array_equal(truth[:, 0], reference.trace['time_s'])


def test_bag_metadata_has_no_unknown_qos(case1_graph_run):
    bag, _ = case1_graph_run
    metadata = (bag / 'metadata.yaml').read_text()
    assert 'unknown' not in metadata.lower()
    assert 'storage_identifier: mcap' in metadata


def _default_signal_dispositions() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_to_the_script_stops_every_node_and_finalises_the_bag(tmp_path, ros_domain_id, sig):
    bag = tmp_path / 'interrupted'
    # Started as from a user's shell, SIGINT and SIGTERM at their defaults: a test worker may have
    # SIGINT ignored, which a child inherits and a non-interactive bash then cannot trap.
    script = subprocess.Popen(['bash', str(RUN_RIG), '--case', '1', '--bag', str(bag)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=_default_signal_dispositions)
    deadline = time.monotonic() + 60
    mcap = bag / f'{bag.name}.mcap'
    plant_log = Path(f'{bag}.logs') / 'plant.log'
    # Mid-run: 2 s after the plant began stepping (the bag's size says little: the recorder
    # writes in chunks and can lag the graph on a loaded machine; the run lasts 20 s of sim time).
    while time.monotonic() < deadline and not (plant_log.exists() and 'all nodes ready: stepping'
                                               in plant_log.read_text(errors='replace')):
        time.sleep(0.1)
    time.sleep(2.0)
    assert mcap.exists(), 'the run did not start recording'
    if script.poll() is not None:  # nothing to interrupt: say why, with the node logs
        logs = '\n'.join(f'== {log.name}\n' + log.read_text()[-1500:]
                         for log in sorted(Path(f'{bag}.logs').glob('*.log')))
        raise AssertionError(f'the script ended (status {script.returncode}) before the signal, '
                             f'{time.monotonic() - deadline + 60:.1f} s after start; mcap '
                             f'{mcap.stat().st_size} bytes\n{script.stderr.read()}\n{logs}')
    script.send_signal(sig)
    _, stderr = script.communicate(timeout=150)   # the script's own stop bounds (20 s per node, 30 s the recorder) and a loaded machine
    assert script.returncode == 130, stderr[-2000:]
    assert 'did not stop on SIGINT' not in stderr, stderr[-2000:]   # each node stopped itself, none killed
    assert (bag / 'metadata.yaml').exists()
    from mcap.reader import make_reader

    with open(mcap, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    recorded = read_bag(bag)
    assert recorded.counts[contract.RAW_JOINT_STATE] > 100
    assert_no_orphans(ros_domain_id)


NODE_MODULES = {
    'plant': 'ehra_ros.nodes.plant_node',
    'fault_injector': 'ehra_ros.nodes.fault_injector_node',
    'fdi': 'ehra_ros.nodes.fdi_node',
    'controller': 'ehra_ros.nodes.controller_node',
}


@pytest.mark.parametrize('node, params_file, override, named', [
    ('plant', 'plant.yaml', 'inertia_kg_m2:=-0.37', 'inertia_kg_m2'),
    ('plant', 'plant.yaml', 'integration_step_s:=0.003', 'integration_step_s'),
    ('plant', 'plant.yaml', 'mode:=fast', 'mode'),
    ('plant', 'plant.yaml', 'control_period_s:=0.00015', 'control period'),
    ('fdi', 'fdi.yaml', 'threshold_deg:=0.0', 'threshold_deg'),
    ('controller', 'controller.yaml', 'backstepping.surface_exponent:=1.5', 'surface_exponent'),
    ('controller', 'controller.yaml', 'controller_type:=lqr', 'controller_type'),
    ('controller', 'controller.yaml', 'pid.proportional_gain_V_rad:=-5.0', 'proportional_gain_V_rad'),
    ('fault_injector', None, 'sensor_fault.onset_s:=-1.0', 'onset_s'),
    ('fault_injector', None, 'scenario:=no_such_case', 'no_such_case'),
])
def test_invalid_parameter_stops_the_node_with_a_message(ros_domain_id, node, params_file, override, named):
    command = [sys.executable, '-m', NODE_MODULES[node], '--ros-args', '--params-file', str(CONFIG / 'rig.yaml')]
    if params_file:
        command += ['--params-file', str(CONFIG / params_file)]
    command += ['-p', override]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, (result.stdout, result.stderr)
    error_lines = [line for line in result.stderr.splitlines() if 'error' in line]
    assert error_lines and named in error_lines[-1], result.stderr


@pytest.mark.timing   # a realtime 500 Hz graph: about both cores, so it runs alone
def test_live_graph_matches_the_contract_table(tmp_path, ros_domain_id):
    """A running graph (realtime, so it lasts) seen through the rclpy graph API: every topic of
    the contract with its type, its producer as the only publisher, and its consumers plus the
    recorder as subscribers."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from helpers import spin_until

    bag = tmp_path / 'live'
    script = subprocess.Popen(['bash', str(RUN_RIG), '--case', '1', '--controller', 'pid', '--mode', 'realtime',
                               '--control-period', '0.002', '--duration', '12', '--bag', str(bag)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node('contract_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    expected = {t.name: t for t in contract.TOPICS}
    try:
        def mismatches() -> dict:
            """topic -> what differs from the table (empty once the graph is as the table says)."""
            seen = {name: types for name, types in node.get_topic_names_and_types() if name in expected}
            found = {}
            for name, entry in expected.items():
                if name not in seen:
                    found[name] = 'missing'
                    continue
                producers = sorted(info.node_name for info in node.get_publishers_info_by_topic(name))
                subscribers = sorted(info.node_name for info in node.get_subscriptions_info_by_topic(name))
                wanted = {contract.RUN_INFO: ['controller', 'fault_injector', 'fdi', 'plant', 'recorder'],
                          contract.DIAGNOSTICS: ['controller', 'fault_injector', 'fdi', 'plant']}.get(name, [entry.producer])
                if (seen[name], producers, subscribers) != ([entry.msgtype], wanted, sorted(_subscriber_nodes(entry))):
                    found[name] = (seen[name], producers, subscribers)
            return found

        # Discovery delivers endpoints before their node names ('_NODE_NAME_UNKNOWN_'): wait
        # until the graph settles, then it must be exactly the table.
        assert spin_until(executor, lambda: not mismatches(), timeout_s=60.0), (mismatches(), script.poll())
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        script.send_signal(signal.SIGINT)
        script.communicate(timeout=60)
    assert_no_orphans(ros_domain_id)


def _subscriber_nodes(entry) -> list[str]:
    # What the start-up handshake counts (/clock: the recorder records it and its time source
    # reads it), checked here against the live graph.
    return contract.subscriber_nodes(entry.name, recording=True, use_sim_time=True)

