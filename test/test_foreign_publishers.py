"""Command and sample integrity without DDS security (issue 14): a foreign publisher on a loop
topic is named on /diagnostics (ERROR, topic and node); lockstep stops with status 7 and one
line; realtime drops its samples (per-sample publisher GID) and goes on; the watchdog sees only
the controller's own commands; the recorder marks the foreign publisher and the analysis says so."""
from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.ros import cdr, contract, messages
from ehra_ros.model.parameters import DEG

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.ros, pytest.mark.graph]


class RogueNode:
    """A node of another name on the rig's domain that answers every /ehra/reference sample on a
    loop topic (``answer(stamp)`` -> raw CDR), spun in a thread of the test process."""

    def __init__(self, domain_id: int, node_name: str, topic: str, answer):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from ehra_ros.ros.qos import QOS_BY_NAME

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(node_name, context=self.context)
        step_qos = QOS_BY_NAME[contract.QOS_STEP]
        self.publisher = self.node.create_publisher(JointState, topic, step_qos[0])
        self.sent = 0

        def on_reference(raw: bytes) -> None:
            self.publisher.publish(answer(cdr.read_stamp_ns(raw)))   # (independent of the decoders under test)
            self.sent += 1
        self.node.create_subscription(JointState, contract.REFERENCE, on_reference, step_qos[1], raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self.stop.set()
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def RogueController(domain_id: int, node_name: str = 'rogue', volts: float = 10.0) -> RogueNode:
    """A well-formed ``volts`` valve command stamped with each sample, racing the controller's."""
    return RogueNode(domain_id, node_name, contract.VALVE_COMMAND, lambda stamp: messages.encode_command(stamp * 1e-9,
                                                                                                        volts))


def RogueReadings(domain_id: int) -> RogueNode:
    """A NaN vane reading with each sample's stamp on the measured joint state (the issue's
    "200 NaN samples")."""
    nan = float('nan')
    return RogueNode(domain_id, 'rogue_sensor', contract.MEASURED_JOINT_STATE, lambda stamp: cdr.encode_joint_state(
        stamp, contract.FRAME_ID, (contract.VANE_JOINT,), (nan,), (nan,), (nan,)))


def _run(tmp_path: Path, domain_id: int, *args: str):
    from ehra_ros.ros.dds_env import localhost_ros_env

    bag = tmp_path / 'bag'
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--case', '1', '--controller', 'pidc',
                             '--bag', str(bag), *args], env=localhost_ros_env(domain_id), capture_output=True,
                            text=True, timeout=240)
    return bag, result


def _lockstep_run_beside(make_rogue, tmp_path: Path):
    """(bag, run_rig.sh result, its stderr lines naming a foreign publisher) of a 2 s lockstep run
    with the rogue ``make_rogue(domain_id)`` on its domain; the run must fail (status 1)."""
    from ehra_ros.ros.dds_env import pick_free_domain_id

    domain_id = pick_free_domain_id()
    rogue = make_rogue(domain_id)
    try:
        bag, result = _run(tmp_path, domain_id, '--duration', '2')
    finally:
        rogue.close()
    assert result.returncode == 1, result.stderr[-3000:]
    lines = [line for line in result.stderr.splitlines() if 'foreign publisher on' in line]
    assert len(lines) == 1, result.stderr
    return bag, result, lines


def _foreign_errors(bag: Path) -> list[tuple[str, dict]]:
    """(message, values) of every ERROR foreign_publisher status in the bag's /diagnostics."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    found = []
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == contract.DIAGNOSTICS]
        for connection, _, raw in reader.messages(connections=connections):
            for status in store.deserialize_cdr(raw, connection.msgtype).status:
                if status.name.endswith('/foreign_publisher') and status.level == 2:
                    found.append((status.message, {kv.key: kv.value for kv in status.values}))
    return found


def test_lockstep_stops_on_a_foreign_command_publisher_with_status_7_and_one_line(tmp_path):
    """Before: the rogue's 10 V answers were taken as the controller's, the vane ran off, exit 0."""
    bag, _, lines = _lockstep_run_beside(RogueController, tmp_path)
    assert "node 'plant' failed (status 7)" in lines[0] and f'foreign publisher on {contract.VALVE_COMMAND}' in lines[0]
    assert '/rogue' in lines[0] and 'the graph\'s own is /controller' in lines[0]
    if (bag / 'metadata.yaml').exists():   # a run that stepped: the ERROR is in the bag
        errors = _foreign_errors(bag)
        assert errors and errors[0][1]['topic'] == contract.VALVE_COMMAND and '/rogue' in errors[0][1]['foreign_nodes']
        from ehra_ros.offline.bag_analysis import read_bag

        angle = read_bag(bag).series['truth'][:, 1]
        assert np.nanmax(np.abs(angle)) < 15 * DEG   # never driven by the rogue


@pytest.mark.timing
def test_a_foreign_0V_publisher_cannot_keep_the_realtime_watchdog_quiet(tmp_path):
    # First of the realtime rogue tests (the first rogue of the process in the timing part): run
    # second, its rogue received too few references in 4 of 6 clean-clone CI runs (not explained).
    """Before: with the controller frozen, a rogue's 0 V answers counted as commands and the
    watchdog never tripped."""
    import os
    import signal

    from ehra_ros.ros.dds_env import pick_free_domain_id
    from test_reliability import Rig, _diagnostics, node_pid

    domain_id = pick_free_domain_id()
    rogue = RogueController(domain_id, volts=0.0)
    try:
        rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '2',
                  '--mode', 'realtime', '--control-period', '0.002')
        rig.wait_stepping(after_s=0.4)
        controller = node_pid(domain_id, 'controller')
        os.kill(controller, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(controller, signal.SIGCONT)
        code = rig.finish()
    finally:
        rogue.close()
    assert code == 0, rig.stderr
    assert rogue.sent > 100
    plant_log = (rig.logs / 'plant.log').read_text()
    assert 'of a foreign publisher' in plant_log   # the rogue's commands never counted as commands
    statuses = [s for array in _diagnostics(rig.bag) for s in array.status if s.name == 'ehra/plant/watchdog']
    assert statuses and statuses[0].level == 2, rig.stderr
    assert {kv.key: kv.value for kv in statuses[0].values}['silent_node'] == 'controller'


@pytest.mark.timing
def test_realtime_drops_foreign_commands_and_goes_on(tmp_path):
    """Before: the rogue's commands were applied (the newest stamp) and kept the watchdog quiet."""
    from ehra_ros.offline.bag_analysis import read_bag
    from ehra_ros.ros.dds_env import pick_free_domain_id

    domain_id = pick_free_domain_id()
    rogue = RogueController(domain_id)
    try:
        bag, result = _run(tmp_path, domain_id, '--mode', 'realtime', '--control-period', '0.002', '--duration', '3')
    finally:
        rogue.close()
    assert rogue.sent > 100
    plant_log = (tmp_path / 'bag.logs' / 'plant.log').read_text()
    assert result.returncode == 0, result.stderr[-3000:] + plant_log[-2000:]
    assert f'foreign publisher on {contract.VALVE_COMMAND}' in plant_log and '/rogue' in plant_log
    dropped = [line for line in plant_log.splitlines() if 'of a foreign publisher' in line]
    assert dropped and contract.VALVE_COMMAND in dropped[0], plant_log[-2000:]
    errors = _foreign_errors(bag)
    assert any(values['topic'] == contract.VALVE_COMMAND and '/rogue' in values['foreign_nodes']
               for _, values in errors), errors
    run = read_bag(bag)
    assert contract.VALVE_COMMAND in run.foreign_publishers and any('FOREIGN publishers' in n for n in run.notes)
    angle = run.series['truth'][:, 1]
    assert np.nanmax(np.abs(angle)) < 20 * DEG   # the 10 V rogue would have put it on the 45 deg stop


def test_a_foreign_reading_publisher_stops_a_lockstep_run_at_its_consumer(tmp_path):
    """The FDI and the controller take the measured readings: the first of them to see the second
    publisher stops the run (status 7, one line naming the topic and the node)."""
    _, _, lines = _lockstep_run_beside(RogueReadings, tmp_path)
    assert f'foreign publisher on {contract.MEASURED_JOINT_STATE}: /rogue_sensor' in lines[0]
    assert "stopped the run" in lines[0] and ("node 'fdi'" in lines[0] or "node 'controller'" in lines[0]), lines
