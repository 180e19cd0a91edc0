"""Reliability of the emulator (issue 6): bad input, watchdog, dead and signalled nodes, a killed
recorder, NaN sensor data, isolation between domains, and a 10-run soak.

Every graph run is scripts/run_rig.sh on its own ROS_DOMAIN_ID with LOCALHOST discovery;
runs are short (1-3 s of sim time) to keep the module around two minutes.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import contract
from ehra_ros.offline.bag_analysis import BagError, read_bag
from ehra_ros.ros.dds_env import domain_port_range, localhost_ros_env, pick_free_domain_id
from helpers import assert_no_orphans, processes_on_domain  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUN_RIG = ROOT / 'scripts' / 'run_rig.sh'
CONFIG = ROOT / 'config'

# ------------------------------------------------------------------------------ helpers


def node_pid(domain_id: int, node: str) -> int:
    """PID of the python process running ``node`` on ``domain_id``."""
    for pid in processes_on_domain(domain_id):
        try:
            argv = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if any(arg.endswith(f'/bin/{node}'.encode()) or arg == f'ehra_ros.nodes.{node}_node'.encode()
               for arg in argv[:3]):
            return pid
    raise LookupError(f'no {node} process on domain {domain_id}')


class Rig:
    """run_rig.sh in the background; stderr lines are timestamped as they arrive, stdout is read
    on a thread of its own (no read of the child's output can block the test).  Every Rig is
    stopped after its test, passed or failed (the module's ``close_rigs`` fixture: close())."""

    #: Rigs started and not closed yet (close_rigs stops them after each test).
    running: list['Rig'] = []
    #: Seconds run_rig.sh gets to stop its nodes on SIGTERM in close() before they are all killed.
    CLOSE_GRACE_S = 60.0

    def __init__(self, bag: Path, domain_id: int, *args: str):
        self.bag, self.domain_id = bag, domain_id
        self.logs = Path(f'{bag}.logs')
        self.process = subprocess.Popen(['bash', str(RUN_RIG), '--bag', str(bag), *args],
                                        env=localhost_ros_env(domain_id), stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, start_new_session=True)
        Rig.running.append(self)
        self.lines: list[tuple[float, str]] = []
        self.stdout: str | None = None
        self._stdout_parts: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._stdout_reader = threading.Thread(target=lambda: self._stdout_parts.append(self.process.stdout.read()),
                                               daemon=True)
        self._stdout_reader.start()

    def _read(self) -> None:
        for line in self.process.stderr:
            self.lines.append((time.monotonic(), line.rstrip('\n')))

    def close(self) -> None:
        """Stop the run if it is still going (SIGTERM: the script stops its nodes and closes the
        bag; after CLOSE_GRACE_S its process group and every process on its domain are killed),
        and the watch of its /clock."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=self.CLOSE_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)
        for pid in processes_on_domain(self.domain_id):   # a node the script left (it was killed)
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        self._stop_watch()
        if self in Rig.running:
            Rig.running.remove(self)

    def _stop_watch(self) -> None:
        if getattr(self, '_watcher', None) is not None:
            self._watching = False
            self._watcher.join(timeout=5)

    def wait_stepping(self, timeout_s: float = 60.0, after_s: float = 0.0) -> None:
        deadline = time.monotonic() + timeout_s
        plant_log = self.logs / 'plant.log'
        while time.monotonic() < deadline:
            if plant_log.exists() and 'all nodes ready: stepping' in plant_log.read_text():
                time.sleep(after_s)
                return
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError('the graph did not start stepping:\n' + self.stderr)

    @staticmethod
    def _clock_probe(domain_id: int, name: str, on_clock):
        """A probe node on ``domain_id`` calling ``on_clock(sim time [s])`` for each /clock;
        returns (executor, close)."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock

        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain_id)
        node = rclpy.create_node(name, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        node.create_subscription(Clock, contract.CLOCK, lambda m: on_clock(m.clock.sec + m.clock.nanosec * 1e-9), 100)

        def close() -> None:
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=context)
        return executor, close

    def wait_sim_time(self, domain_id: int, sim_s: float, timeout_s: float = 60.0) -> None:
        """Wait until the graph's /clock has reached ``sim_s`` (however slow the machine is)."""
        from helpers import spin_until

        latest = [0.0]
        executor, close = self._clock_probe(domain_id, 'sim_time_probe', lambda t: latest.__setitem__(0, t))
        try:
            reached = spin_until(executor, lambda: latest[0] >= sim_s or self.process.poll() is not None, timeout_s)
        finally:
            close()
        assert reached and latest[0] >= sim_s, f'the graph reached only t = {latest[0]} s:\n{self.stderr}'

    def watch_clock(self) -> list[tuple[float, float]]:
        """Start recording (monotonic wall time, /clock sim time) pairs on a thread until
        finish(); returns the list it appends to."""
        seen: list[tuple[float, float]] = []
        executor, close = self._clock_probe(self.domain_id, 'sim_time_watch', lambda t: seen.append((time.monotonic(), t)))
        self._watching = True

        def spin() -> None:
            while self._watching:
                executor.spin_once(timeout_sec=0.02)
            close()
        self._watcher = threading.Thread(target=spin, daemon=True)
        self._watcher.start()
        return seen

    def finish(self, timeout_s: float = 90.0) -> int:
        """The script's exit status once it has ended; a script still running after ``timeout_s``
        is stopped (close()) and fails the test."""
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.close()
            raise AssertionError(f'run_rig.sh did not end within {timeout_s} s (stopped):\n{self.stderr}') from None
        self._reader.join(timeout=5)
        self._stdout_reader.join(timeout=5)
        self.stdout = ''.join(self._stdout_parts)
        self._stop_watch()
        if self in Rig.running:
            Rig.running.remove(self)
        return self.process.returncode

    @property
    def stderr(self) -> str:
        return '\n'.join(line for _, line in self.lines)

    def first_line_time(self, text: str) -> float:
        for stamp, line in self.lines:
            if text in line:
                return stamp
        raise AssertionError(f'{text!r} not in the script output:\n{self.stderr}')


@pytest.fixture(autouse=True)
def close_rigs():
    """Every Rig a test started is stopped after it, also when an assertion failed."""
    yield
    while Rig.running:
        Rig.running[-1].close()


def run_rig(bag: Path, *args: str, domain_id: int | None = None, timeout_s: float = 120.0):
    env = localhost_ros_env(domain_id if domain_id is not None else pick_free_domain_id())
    return subprocess.run(['bash', str(RUN_RIG), '--bag', str(bag), *args], env=env, capture_output=True,
                          text=True, timeout=timeout_s)


def in_process(scenario: str, controller: str, duration_s: float):
    from ehra_ros.model.config import load_rig_config
    from ehra_ros.sim.runner import run

    config = load_rig_config(scenario, controller)
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration_s))
    return run(config)


def listing(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob('*'))


# --------------------------------------------------------------------------- bad input
def _config_copy(tmp_path: Path, file: str, old: str, new: str) -> Path:
    directory = tmp_path / 'config'
    directory.mkdir()
    for name in ('rig', 'plant', 'fdi', 'controller'):
        text = (CONFIG / f'{name}.yaml').read_text()
        if f'{name}.yaml' == file:
            assert old in text
            text = text.replace(old, new)
        (directory / f'{name}.yaml').write_text(text)
    return directory


BAD_SCENARIOS = {
    'malformed': 'name: broken\nduration_s: [1.0\n',
    'unknown_key': (CONFIG / 'scenarios' / 'case1.yaml').read_text() + 'sensor_fualt: {onset_s: 1.0}\n',
}


@pytest.mark.parametrize('case, named', [
    ('scenario_malformed', 'not valid YAML'),
    ('scenario_unknown_key', 'sensor_fualt'),
    ('negative_inertia', 'inertia_kg_m2'),
    ('zero_threshold', 'threshold_deg'),
    ('period_not_multiple', 'not a positive whole multiple'),
    ('period_above_stability_bound', 'RK4 stability bound'),
    ('unknown_controller', 'lqr'),
    ('unknown_controller_in_file', 'lqr'),
    ('existing_bag', 'already exists'),
    ('missing_scenario', 'does not exist'),
])
def test_bad_input_is_one_error_line_and_writes_nothing(tmp_path, case, named):
    args = ['--case', '1', '--duration', '1']
    bag = tmp_path / 'out' / 'bag'
    if case.startswith('scenario_'):
        scenario = tmp_path / f'{case}.yaml'
        scenario.write_text(BAD_SCENARIOS[case[len('scenario_'):]])
        args += ['--scenario', str(scenario)]
    elif case == 'negative_inertia':
        args += ['--config', str(_config_copy(tmp_path, 'plant.yaml', 'inertia_kg_m2: 0.37', 'inertia_kg_m2: -0.37'))]
    elif case == 'zero_threshold':
        args += ['--config', str(_config_copy(tmp_path, 'fdi.yaml', 'threshold_deg: 5.0', 'threshold_deg: 0.0'))]
    elif case == 'period_not_multiple':
        args += ['--control-period', '0.00015']
    elif case == 'period_above_stability_bound':
        # A 1 ms RK4 step (in range, period a whole multiple) far above the stiffness bound.
        args += ['--control-period', '0.001', '--config',
                 str(_config_copy(tmp_path, 'plant.yaml', 'integration_step_s: 1.0e-4', 'integration_step_s: 1.0e-3'))]
    elif case == 'unknown_controller':
        args += ['--controller', 'lqr']
    elif case == 'unknown_controller_in_file':
        # The file's type is overridden by --controller, so check the core path directly too.
        from ehra_ros.ros.rig_check import main as rig_check

        directory = _config_copy(tmp_path, 'controller.yaml', 'controller_type: abtsmc', 'controller_type: lqr')
        assert rig_check(['--scenario', 'case1', '--config-dir', str(directory)]) == 2
        args += ['--controller', 'lqr']
    elif case == 'existing_bag':
        bag.mkdir(parents=True)
        (bag / 'keep.txt').write_text('an earlier recording')
    elif case == 'missing_scenario':
        args += ['--scenario', str(tmp_path / 'no_such_scenario.yaml')]
    before = listing(tmp_path)
    result = run_rig(bag, *args, timeout_s=60)
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if 'error' in line.lower()]
    assert len(errors) == 1 and named in errors[0], result.stderr
    assert errors[0].startswith('run_rig.sh: error: ')
    assert listing(tmp_path) == before  # nothing written: no bag, no logs, no parent directory
    if case == 'existing_bag':
        assert (bag / 'keep.txt').read_text() == 'an earlier recording'


def test_analyze_of_a_missing_bag_is_a_clear_error(tmp_path, capsys):
    from ehra_ros.cli.main import main

    assert main(['analyze', str(tmp_path / 'nothing_here')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'does not exist' in err[0] and 'nothing_here' in err[0]


@pytest.mark.graph
def test_startup_failure_removes_the_empty_bag_and_keeps_the_logs(tmp_path):
    """A node that dies during start-up (before stepping): exit non-zero, no bag left, logs kept."""
    domain_id = pick_free_domain_id()
    bag = tmp_path / 'bag'
    rig = Rig(bag, domain_id, '--case', '1', '--duration', '1')
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(node_pid(domain_id, 'fdi'), signal.SIGKILL)  # long before it can announce itself
            break
        except LookupError:
            time.sleep(0.01)
    assert rig.finish() == 1, rig.stderr
    assert "node 'fdi' died during the run" in rig.stderr
    assert 'removed the empty bag' in rig.stderr, rig.stderr
    assert not bag.exists()
    assert (tmp_path / 'bag.logs' / 'plant.log').exists()
    assert_no_orphans(domain_id)


# ------------------------------------------------------------------ watchdog and signals
def _diagnostics(bag: Path) -> list:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        return [typestore.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
                if c.topic == contract.DIAGNOSTICS]


@pytest.mark.timing
@pytest.mark.graph
def test_lockstep_watchdog_centres_the_valve_names_the_silent_node_and_fails(tmp_path):
    domain_id = pick_free_domain_id()
    rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '3')
    rig.wait_stepping(after_s=0.3)
    controller = node_pid(domain_id, 'controller')
    os.kill(controller, signal.SIGSTOP)  # frozen: alive for the script, silent for the plant
    frozen_at = time.monotonic()
    assert rig.finish() == 1, rig.stderr
    assert 'watchdog' in rig.stderr and "silent node: controller" in rig.stderr
    fired = rig.first_line_time("node 'plant' failed (status 5)")
    # The script reports it after the 2 s watchdog, up to 2 s waiting for the frozen reader's
    # acknowledgements and the teardown: bounded loosely (a loaded machine); the watchdog's
    # own timing is the silence it measured, below.
    assert 2.0 <= fired - frozen_at < 20.0
    statuses = [s for array in _diagnostics(rig.bag) for s in array.status]
    errors = [s for s in statuses if s.name == 'ehra/plant/watchdog']
    assert len(errors) == 1 and errors[0].level == 2  # ERROR
    values = {kv.key: kv.value for kv in errors[0].values}
    # The frozen controller is named first.  A SIGSTOP can catch it holding a Fast DDS
    # shared-memory port lock, which then stalls its writers' peers too (the fault injector
    # publishing its readings to it): then the injector's missing faults name it as well.
    assert values['silent_node'].split(',')[0] == 'controller' and values['applied_command_V'] == '0.0'
    silence_s = float(values['silence'].split()[0])      # '2.05 s wall time'
    assert values['silence'].endswith('s wall time') and 2.0 <= silence_s < 3.0, values['silence']
    recorded = read_bag(rig.bag)  # finalized
    # The plant stopped stepping at the trip: the last sample it published is the one it waited
    # for (samples 0 .. k at t = k ms), none after.
    trip_step = round(float(values['sample_time_s']) / 0.001)
    assert 0 < trip_step < 3000 and recorded.counts[contract.RAW_JOINT_STATE] == trip_step + 1, \
        (trip_step, recorded.counts[contract.RAW_JOINT_STATE])
    assert_no_orphans(domain_id)


@pytest.mark.timing
@pytest.mark.graph
def test_realtime_watchdog_applies_zero_volts_and_recovers(tmp_path):
    domain_id = pick_free_domain_id()
    # 2 ms period: at 1 kHz with the recorder the graph needs more CPU than two cores give, so in
    # realtime the nodes fall behind and commands still queued for the plant can mask a 0.3 s
    # silence (measured: 3 of 50 loaded 1 kHz runs without a trip; 0 of 25 at 2 ms).
    rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '4',
              '--mode', 'realtime', '--control-period', '0.002')
    clock = rig.watch_clock()   # from the start: it matches /clock while the graph starts up
    try:
        rig.wait_stepping(after_s=0.4)
        deadline = time.monotonic() + 20
        while not clock and time.monotonic() < deadline and rig.process.poll() is None:
            time.sleep(0.01)
        assert clock and clock[-1][1] < 2.0, f'the /clock watch saw {clock[-1:]}:\n{rig.stderr}'
        controller = node_pid(domain_id, 'controller')
        # At 500 Hz the graph needs about both cores: on a slow VM the controller's first commands
        # can come late enough to trip the watchdog at start-up (CI: at t = 0.052 s, RTF 0.85).
        # So freeze only once commands flow (every trip so far resumed), and take the first trip
        # after the freeze began as its trip.
        trips_before = _trips_resumed_so_far(rig, clock, deadline_s=20)
        # A freeze can catch the controller holding a Fast DDS shared-memory port lock, which then
        # stalls the plant's publication to it as well: no sim time passes, nothing to trip on
        # (docs/guarantees.md).  So freeze it up to three times, until the plant has tripped.
        frozen_at_sim_s = []
        for _ in range(3):
            frozen_at_sim_s.append(clock[-1][1])
            os.kill(controller, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(controller, signal.SIGCONT)
            time.sleep(0.2)
            if (rig.logs / 'plant.log').read_text().count('watchdog: no valve command') > trips_before:
                break
    finally:
        code = rig.finish()   # (also stops the /clock watch's thread)
    # Realtime keeps running (the trips are in the bag) and ends non-zero, saying so.
    assert code == 1 and "node 'plant' failed (status 5): the watchdog tripped" in rig.stderr, rig.stderr
    statuses = [s for array in _diagnostics(rig.bag) for s in array.status if s.name == 'ehra/plant/watchdog']
    plant_log = (rig.logs / 'plant.log').read_text()
    levels = [s.level for s in statuses]   # each trip (ERROR) followed by its resumption (OK)
    assert levels == [2, 0] * (len(levels) // 2) and len(levels) > 2 * trips_before, \
        f'{trips_before} trip(s) before the freeze; {statuses}\n{rig.stderr}\n{plant_log}'
    statuses = statuses[2 * trips_before:]   # the freeze's trip, then its resumption
    values = {kv.key: kv.value for kv in statuses[0].values}
    assert values['silent_node'] == 'controller' and values['mode'] == 'realtime'
    # The README's 50 ms: it trips at the first plant step after 50 ms of sim time without a
    # command (the check runs every control period, 2 ms here), and centres the valve.
    silence_s = float(values['silence'].split()[0])      # '0.052 s sim time'
    assert values['silence'].endswith('s sim time') and 0.05 < silence_s <= 0.05 + 0.002 + 1e-9, values['silence']
    assert values['applied_command_V'] == '0.0'
    # The trip falls in a freeze (not at start-up, not after it) ...
    trip_s = float(values['sample_time_s'])
    assert any(start <= trip_s <= start + 0.3 + 0.1 for start in frozen_at_sim_s), (trip_s, frozen_at_sim_s)
    recorded = read_bag(rig.bag)
    assert recorded.counts[contract.RAW_JOINT_STATE] == 2000
    # ... and the valve really was at 0 V from the trip until commands resumed: the recorded true
    # state steps exactly as the plant model with u = 0 (case 1 has no actuator fault before 4 s).
    from ehra_ros.model.plant import EhraPlant
    from ehra_ros.model.leakage_truth import plant_parameters_from_run_info

    resumed_s = float({kv.key: kv.value for kv in statuses[1].values}['sample_time_s'])
    truth = recorded.series['truth']
    plant = EhraPlant(plant_parameters_from_run_info(recorded.run_info['plant']['plant']), 0.002)
    first, last = round(trip_s / 0.002), round(resumed_s / 0.002)
    assert last - first >= 10, (trip_s, resumed_s)
    for k in range(first, last):
        plant.state = tuple(float(v) for v in truth[k, 1:5])
        plant.advance(0.0)
        np.testing.assert_allclose(plant.state, truth[k + 1, 1:5], rtol=1e-12, atol=0, err_msg=f'step {k}')
    assert 'not acknowledged' not in rig.stderr + plant_log  # the trips reached the recorder in time
    # The realtime bag carries the command latency, and the script's summary (ehra analyze) prints it.
    latency = recorded.command_latency_us
    assert recorded.run_summary['mode'] == 'realtime' and 0 < latency['count'] <= 2000
    assert 0 < latency['median'] <= latency['p99'] <= latency['max']
    assert 'command latency (sample published -> command at the plant, realtime): median' in rig.stdout
    # Even around the 0.3 s stall every step message is logged at its sample time (contract 2).
    assert set(recorded.log_time_offsets_ns) == set(contract.STEP_TOPICS)
    assert max(recorded.log_time_offsets_ns.values()) == 0, recorded.log_time_offsets_ns
    assert 'command latency over' in plant_log


def _trips_resumed_so_far(rig: Rig, clock: list, deadline_s: float) -> int:
    """The watchdog trips of the run so far, once each has resumed (the controller's commands
    flow) and the run is past 0.4 s of sim time."""
    deadline = time.monotonic() + deadline_s
    while True:
        log = (rig.logs / 'plant.log').read_text()
        trips = log.count('watchdog: no valve command')
        if trips == log.count('watchdog: valve commands resumed') and clock and clock[-1][1] >= 0.4:
            return trips
        assert time.monotonic() < deadline and rig.process.poll() is None, \
            f'commands did not flow (trips {trips}, /clock {clock[-1:]}):\n{log[-2000:]}'
        time.sleep(0.01)


def _wait_for_exit(pid: int, timeout_s: float = 20.0) -> float:
    """Monotonic time at which process ``pid`` (a child of the script, not ours) has exited:
    polled every ms for it to become a zombie or vanish (the script reaps it at once)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
        except (OSError, IndexError):
            return time.monotonic()
        if state in ('Z', 'X'):
            return time.monotonic()
        time.sleep(0.001)
    raise AssertionError(f'process {pid} did not exit within {timeout_s} s')


@pytest.mark.timing
@pytest.mark.graph
@pytest.mark.parametrize('node', ['controller', 'fdi', 'fault_injector'])
def test_sigkill_of_a_node_is_noticed_named_and_the_bag_closed(tmp_path, node):
    domain_id = pick_free_domain_id()
    rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '3')
    rig.wait_stepping()
    rig.wait_sim_time(domain_id, 0.2)
    os.kill(node_pid(domain_id, node), signal.SIGKILL)
    killed_at = time.monotonic()
    assert rig.finish() == 1, rig.stderr
    noticed = rig.first_line_time(f"node '{node}' died during the run (killed by signal 9 (SIGKILL))")
    assert noticed - killed_at < 0.1  # the README's claim: named within 0.1 s
    assert 'did not stop on SIGINT' not in rig.stderr, rig.stderr   # the others stopped themselves
    recorded = read_bag(rig.bag)  # metadata written, readable
    assert recorded.counts[contract.RAW_JOINT_STATE] > 100
    assert set(recorded.run_info) == {'plant', 'fault_injector', 'fdi', 'controller'}
    print(f'{node}: noticed {noticed - killed_at:.3f} s after SIGKILL, script exit '
          f'{time.monotonic() - killed_at:.2f} s after')
    assert_no_orphans(domain_id)


@pytest.mark.timing
@pytest.mark.graph
@pytest.mark.parametrize('node, sig', [('controller', signal.SIGTERM), ('plant', signal.SIGINT)])
def test_signal_to_a_node_stops_the_run_cleanly(tmp_path, node, sig):
    domain_id = pick_free_domain_id()
    rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '3')
    rig.wait_stepping()
    rig.wait_sim_time(domain_id, 0.2)
    pid = node_pid(domain_id, node)
    os.kill(pid, sig)
    exited_at = _wait_for_exit(pid)  # the node first stops cleanly by itself; it is named once it exits
    assert rig.finish() == 1, rig.stderr
    if node == 'plant':
        noticed = rig.first_line_time("node 'plant' failed (status 130)")
    else:
        noticed = rig.first_line_time(f"node '{node}' died during the run (exit code 0)")
    assert noticed - exited_at < 0.1, (noticed - exited_at, rig.stderr)  # the README: named within 0.1 s
    assert 'did not stop on SIGINT' not in rig.stderr, rig.stderr   # the others stopped themselves, none killed
    recorded = read_bag(rig.bag)
    assert 100 < recorded.counts[contract.RAW_JOINT_STATE] < 3000
    assert_no_orphans(domain_id)


@pytest.mark.timing
@pytest.mark.graph
def test_sigkill_of_the_recorder_then_reindex(tmp_path, capsys):
    from ehra_ros.offline.bag_tools import reindex_bag

    domain_id = pick_free_domain_id()
    rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '3')
    clock = rig.watch_clock()
    rig.wait_stepping(after_s=1.1)  # > chunk_flush_period_s (1 s): a chunk on disk
    # The watch's first /clock may come late (DDS discovery of the probe on a loaded machine):
    # kill once it has watched for longer than the bound below, so the bound has a reference.
    deadline = time.monotonic() + 30.0
    while not (clock and clock[0][0] <= time.monotonic() - 1.3) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(node_pid(domain_id, 'recorder'), signal.SIGKILL)
    killed_at = time.monotonic()
    assert rig.finish() == 1, rig.stderr
    assert "node 'recorder' died during the run" in rig.stderr, rig.stderr
    assert 'ehra bag reindex' in rig.stderr
    with pytest.raises(BagError, match='was not closed.*ehra bag reindex'):
        read_bag(rig.bag)
    summary = reindex_bag(rig.bag)
    assert summary.unclosed_path.exists() and summary.mcap_path.exists()
    recorded = read_bag(rig.bag)
    assert not recorded.closed and any('NOT closed cleanly' in note for note in recorded.notes)
    truth = recorded.series[bag_analysis.TRUTH]
    n = len(truth)
    assert n > 0  # how many is the wall-time bound below (independent of the load)
    # All step topics hold the steps up to the last flushed chunk (a chunk ends mid-step; a
    # sample DDS had to repair arrives up to one 100 ms heartbeat later, ~100 steps here).
    for topic in contract.STEP_TOPICS:
        assert abs(recorded.counts[topic] - n) <= 150, (topic, recorded.counts[topic], n)
    # The README's bound: at most chunk_flush_period_s (1 s) of wall time is lost.  Every
    # sample the graph had reached 1 s (+0.2 s for a late flush timer on a loaded machine)
    # before the kill is in the recovered bag.
    reached_before = [sim for wall, sim in clock if wall <= killed_at - 1.2]
    assert reached_before, f'the clock watch saw nothing in time: {clock[:3]} ... {len(clock)}, killed at {killed_at}'
    # A row's time is NaN where one of the sample's messages is missing: the tail after the last
    # flushed chunk may hold such steps (a chunk ends mid-step), none may come before.
    complete = ~np.isnan(truth[:, 0])
    reached_step = round(reached_before[-1] / recorded.control_period_s)
    assert n > reached_step and complete[:reached_step + 1].all(), \
        (n, reached_step, np.flatnonzero(~complete[:reached_step + 1])[:10])
    print(f'recorder SIGKILL: last complete recovered sample t = {truth[complete][-1, 0]:.3f} s; the clock was at '
          f'{reached_before[-1]:.3f} s 1.2 s before the kill and at {clock[-1][1] if clock else float("nan"):.3f} s at the end')
    reference = in_process('case1', 'pid', 3.0)
    assert np.array_equal(truth[complete, 1], reference.trace['true_angle_rad'][:n][complete])
    from ehra_ros.cli.main import main

    assert main(['analyze', str(rig.bag)]) == 0
    assert 'NOT closed cleanly' in capsys.readouterr().err
    with pytest.raises(Exception, match='already closed'):
        reindex_bag(rig.bag)


# ------------------------------------------------------------------------------ bad data
@pytest.mark.graph
def test_sensor_nan_never_reaches_the_valve(tmp_path):
    scenario = tmp_path / 'nan_case.yaml'
    scenario.write_text((CONFIG / 'scenarios' / 'case1.yaml').read_text().replace('name: case1', 'name: nan_case')
                        + 'sensor_nan:\n  onset_s: 0.5\n  duration_s: 0.05\n  channel: angle\n')
    bag = tmp_path / 'bag'
    result = run_rig(bag, '--scenario', str(scenario), '--controller', 'abtsmc', '--duration', '1.5')
    assert result.returncode == 0, result.stderr[-3000:]
    recorded = read_bag(bag)
    steps = 1500
    for topic in contract.STEP_TOPICS:
        assert recorded.counts[topic] == steps, topic
    measured = recorded.series[bag_analysis.MEASURED]
    assert np.isnan(measured[:, 1]).sum() == 50  # the fault injector did inject
    command = recorded.series[bag_analysis.COMMAND]
    assert np.isfinite(command).all()
    state = recorded.series[bag_analysis.CONTROLLER_STATE]
    invalid = state[:, 6] == 0.0
    window = (state[:, 0] >= 0.5 - 1e-9) & (state[:, 0] < 0.55 - 1e-9)
    assert invalid[window].all() and np.all(state[invalid, 0] >= 0.5 - 1e-9)
    statuses = [s for array in _diagnostics(bag) for s in array.status if s.name == 'ehra/controller/input']
    assert [s.level for s in statuses] == [1, 0]  # WARN at the first NaN, OK when valid again
    reference = in_process(str(scenario), 'abtsmc', 1.5)
    assert np.array_equal(command, reference.trace['command_V'])


# ----------------------------------------------------------------------------- isolation
class UdpCapture:
    """UDP frames on a non-loopback interface, from a raw AF_PACKET socket (needs root/CAP_NET_RAW)."""

    def __init__(self, interface: str):
        self.interface = interface
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0003))
        self.sock.bind((interface, 0))
        self.sock.settimeout(0.2)
        self.packets: list[tuple[str, int, str, int]] = []  # (source, port, destination, port)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                frame = self.sock.recv(65535)
            except (socket.timeout, OSError):
                continue
            ethertype = struct.unpack('!H', frame[12:14])[0]
            if ethertype == 0x0800 and frame[23] == 17:
                offset = 14 + (frame[14] & 0x0F) * 4
                source, destination = socket.inet_ntoa(frame[26:30]), socket.inet_ntoa(frame[30:34])
            elif ethertype == 0x86DD and frame[20] == 17:
                offset = 14 + 40
                source = socket.inet_ntop(socket.AF_INET6, frame[22:38])
                destination = socket.inet_ntop(socket.AF_INET6, frame[38:54])
            else:
                continue
            sport, dport = struct.unpack('!HH', frame[offset:offset + 4])
            self.packets.append((source, sport, destination, dport))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


def _capture_interface() -> tuple[str, str] | None:
    """(name, IPv4 address) of an up, non-loopback interface with an address, if any."""
    import fcntl

    for _, name in socket.if_nameindex():
        if name == 'lo':
            continue
        try:
            if Path(f'/sys/class/net/{name}/operstate').read_text().strip() != 'up':
                continue
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            request = struct.pack('256s', name.encode()[:15])
            address = socket.inet_ntoa(fcntl.ioctl(probe.fileno(), 0x8915, request)[20:24])  # SIOCGIFADDR
            probe.close()
            return name, address
        except OSError:
            continue
    return None


def _node_sockets(pids: list[int]) -> set[tuple[str, str, int]]:
    """(table, local address hex, local port) of every UDP/TCP socket the processes hold."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f'/proc/{pid}/fd').iterdir():
                target = os.readlink(fd)
                if target.startswith('socket:['):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    found = set()
    for table in ('udp', 'udp6', 'tcp', 'tcp6'):
        try:
            lines = Path(f'/proc/net/{table}').read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if parts[9] in inodes:
                address, port = parts[1].rsplit(':', 1)
                found.add((table, address, int(port, 16)))
    return found


LOOPBACK_OR_ANY = {'0100007F', '00000000', '00000000000000000000000001000000', '00000000000000000000000000000000'}


@pytest.mark.graph
def test_three_graphs_on_three_domains_match_the_runner_and_stay_on_loopback(tmp_path):
    """No cross-talk: three concurrent runs (the README's "three graphs at once on two cores")
    each equal the in-process runner bit for bit.

    Loopback: a raw capture on the machine's non-loopback interface must see none of the
    nodes' UDP traffic; a multicast datagram sent on that interface by the test itself proves
    the capture works.  The socket inventory is checked as well (the nodes hold no TCP
    socket); which sockets are bound to a non-loopback address is printed.  A machine with no
    non-loopback interface up has nowhere to leak to: the claim holds, said in the output.
    Where the capture cannot be opened (no CAP_NET_RAW) the loopback claim is not checked:
    the test ends as an optional skip saying so, after the other checks passed (a failure in
    CI, EHRA_REQUIRE_ALL_TESTS=1, like every skip).
    """
    domains = []
    for _ in range(3):
        domains.append(pick_free_domain_id(exclude=domains))
    capture, interface, capture_error = None, _capture_interface(), None
    if interface is not None:
        try:
            capture = UdpCapture(interface[0])
        except OSError as error:  # no CAP_NET_RAW
            capture_error = f'{type(error).__name__}: {error}'
    try:
        rigs = [Rig(tmp_path / f'bag{i}', domain, '--case', '1', '--controller', 'pid', '--duration', '2')
                for i, domain in enumerate(domains)]
        for rig in rigs:
            rig.wait_stepping(after_s=0.3)
        sockets = _node_sockets([pid for domain in domains for pid in processes_on_domain(domain)])
        codes = [rig.finish() for rig in rigs]
        if capture is not None:  # positive control: a datagram that does leave on the interface
            control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            control.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(interface[1]))
            control.sendto(b'ehra capture control', ('239.255.0.1', 9))
            control.close()
            deadline = time.monotonic() + 5.0       # until the capture thread has read it
            while time.monotonic() < deadline and ('239.255.0.1', 9) not in {
                    (dst, dport) for _, _, dst, dport in list(capture.packets)}:
                time.sleep(0.05)
    finally:
        if capture is not None:
            capture.close()
    # The reasons first (run_rig.sh and ehra analyze name them on their own lines), then the tails:
    # a CI log may keep only the first lines of the message.
    assert codes == [0, 0, 0], (codes, [[line for line in rig.stderr.splitlines()
                                         if line.startswith(('run_rig.sh:', 'ehra analyze', 'ehra:'))]
                                        for rig in rigs],
                                [rig.stderr[-2000:] + '\n--- stdout:\n' + (rig.stdout or '')[-2000:] for rig in rigs])
    reference = in_process('case1', 'pid', 2.0)
    for rig in rigs:
        recorded = read_bag(rig.bag)
        assert recorded.counts[contract.RAW_JOINT_STATE] == 2000
        assert np.array_equal(recorded.series[bag_analysis.TRUTH][:, 1], reference.trace['true_angle_rad'])
        assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
        # four announcements and the recorder's readiness, none from the others
        assert recorded.counts[contract.RUN_INFO] == 5 and not recorded.foreign_publishers
    assert sockets and not any(table.startswith('tcp') for table, _, _ in sockets), sockets
    node_ports = {port for _, _, port in sockets}.union(*(domain_port_range(domain) for domain in domains))
    non_loopback = sorted((address, port) for _, address, port in sockets if address not in LOOPBACK_OR_ANY)
    if capture is not None:
        assert ('239.255.0.1', 9) in {(dst, dport) for _, _, dst, dport in capture.packets}, 'capture saw nothing'
        leaked = [p for p in capture.packets if p[1] in node_ports or p[3] in node_ports]
        assert leaked == [], f'DDS packets on {interface[0]}: {leaked[:5]}'
    if interface is None:
        print(f'loopback check: no non-loopback interface is up (nowhere to leak to); {len(sockets)} node sockets')
        return
    if capture is None:
        pytest.skip(f'optional: the loopback claim is not checked here: no raw capture on {interface[0]} '
                    f'({capture_error}; needs CAP_NET_RAW); the graphs matched the runner')
    print(f'loopback check: {len(sockets)} node sockets, bound to a non-loopback address: {non_loopback}; '
          f'capture on {interface[0]}: {len(capture.packets)} UDP packet(s), none from or to the nodes')


# ---------------------------------------------------------------------------------- soak
def _shm_files() -> set[str]:
    try:
        return {p.name for p in Path('/dev/shm').iterdir()}
    except OSError:
        return set()


#: Runs of the soak (issue 14: one run in about 50 hung in shutdown before the 5 s DDS teardown bound).
SOAK_RUNS = int(os.environ.get('EHRA_SOAK_RUNS', '50'))


@pytest.mark.graph
@pytest.mark.slow  # long soak (50 runs, 6-10 min): EHRA_SLOW_TESTS=1 (EHRA_SOAK_RUNS to change the count)
def test_soak_runs_no_hang_no_orphans_no_leaked_shm_identical_results(tmp_path):
    before = _shm_files()
    trajectories = []
    for index in range(SOAK_RUNS):
        domain_id = pick_free_domain_id()
        bag = tmp_path / f'run{index}'
        started = time.monotonic()
        # A hang in shutdown shows as a time-out here (a run takes ~5-10 s) or as a node killed
        # by the script after its SIGINT grace ("did not stop on SIGINT"), never silently.
        result = run_rig(bag, '--case', '1', '--controller', 'pid', '--duration', '0.5', domain_id=domain_id,
                         timeout_s=60.0)
        assert result.returncode == 0, (index, result.stderr[-2000:])
        assert 'did not stop on SIGINT' not in result.stderr, result.stderr
        # ... nor a node that exited by the teardown bound (life_cycle.TEARDOWN_TIMEOUT_S): 0 hangs.
        bounded = [log.name for log in Path(f'{bag}.logs').glob('*.log') if 'DDS teardown did not return' in log.read_text()]
        assert bounded == [], (index, bounded)
        print(f'soak run {index}: {time.monotonic() - started:.1f} s')
        assert_no_orphans(domain_id)
        recorded = read_bag(bag)
        trajectories.append((recorded.series[bag_analysis.TRUTH], recorded.series[bag_analysis.COMMAND]))
    for truth, command in trajectories[1:]:
        assert np.array_equal(truth, trajectories[0][0]) and np.array_equal(command, trajectories[0][1])
    assert len(trajectories[0][0]) == 500
    leaked = {name for name in _shm_files() - before if name.startswith(('fastrtps', 'fastdds', 'sem.fastrtps'))}
    assert leaked == set(), sorted(leaked)
