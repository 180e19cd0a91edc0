"""Command and sample integrity without DDS security (issue 14): a foreign publisher on a loop
topic is named on /diagnostics (ERROR, topic and node); lockstep stops with status 7 and one
line; realtime drops its samples (per-sample publisher GID) and goes on; the watchdog sees only
the controller's own commands; the recorder marks the foreign publisher and the analysis says so."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import contract
from ehra_ros.model.parameters import DEG

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.ros, pytest.mark.graph]

from test_reliability import close_rigs  # noqa: E402,F401 - autouse: a Rig is stopped after its test


#: Seconds the rogue gets to create its endpoints and say ``ready``.
READY_TIMEOUT_S = 60.0


def _first_line(stream, timeout_s: float) -> str | None:
    """The first line of ``stream`` (a child's stdout), or None if none came within ``timeout_s``;
    read on a daemon thread, which reads no further (the rest stays for communicate())."""
    import queue
    import threading

    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: lines.put(stream.readline()), daemon=True).start()
    try:
        return lines.get(timeout=timeout_s)
    except queue.Empty:
        return None


class RogueProcess:
    """test/rogue_node.py on the rig's domain, in a process of its own: it answers every
    /ehra/reference sample on a loop topic (see its docstring for ``args``)."""

    def __init__(self, domain_id: int, *args: str):
        import json
        import signal
        import sys

        from ehra_ros.ros.dds_env import localhost_ros_env

        self._json, self._signal = json, signal
        self.process = subprocess.Popen([sys.executable, str(ROOT / 'test' / 'rogue_node.py'), *args],
                                        env=localhost_ros_env(domain_id), stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.answered: list[tuple[float, int]] = []
        first = _first_line(self.process.stdout, READY_TIMEOUT_S)
        if first is None or first.strip() != 'ready':
            self.process.kill()
            _, err = self.process.communicate(timeout=20)
            raise AssertionError(f'the rogue did not say ready within {READY_TIMEOUT_S} s '
                                 f'(first line {first!r}, status {self.process.returncode}): {err[-2000:]}')

    @property
    def sent(self) -> int:
        return len(self.answered)

    def close(self) -> None:
        """Stop it (SIGINT) and read what it answered: [(monotonic receive time [s], stamp [ns])]."""
        if self.process.returncode is not None:
            return   # closed before
        if self.process.poll() is None:
            self.process.send_signal(self._signal.SIGINT)
        try:
            out, err = self.process.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, err = self.process.communicate()
        lines = [line for line in out.splitlines() if line.startswith('{')]
        assert lines, f'the rogue said nothing at exit (status {self.process.returncode}): {err[-2000:]}'
        self.answered = [tuple(pair) for pair in self._json.loads(lines[-1])['answered']]


def RogueController(domain_id: int, node_name: str = 'rogue', volts: float = 10.0) -> RogueProcess:
    """A well-formed ``volts`` valve command stamped with each sample, racing the controller's."""
    return RogueProcess(domain_id, node_name, 'command', repr(volts))


def RogueReadings(domain_id: int) -> RogueProcess:
    """A NaN vane reading with each sample's stamp on the measured joint state (the issue's
    "200 NaN samples")."""
    return RogueProcess(domain_id, 'rogue_sensor', 'nan_reading')


def _dropped_foreign(plant_log: str, topic: str) -> int:
    """The plant's exit count of ``topic`` samples of a foreign publisher it dropped."""
    import re

    found = re.search(re.escape(topic) + r': (\d+) sample\(s\) of a foreign publisher', plant_log)
    return int(found.group(1)) if found else 0


def _rig_command(bag: Path, *args: str) -> list[str]:
    """run_rig.sh on case 1 with the PIDC, recording ``bag``."""
    return ['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--case', '1', '--controller', 'pidc', '--bag', str(bag), *args]


def _close_at_the_runs_end(rogue: RogueProcess, plant_log: Path, process: subprocess.Popen) -> None:
    """Stop the rogue once the plant says the run is complete (or the script ended): else the
    recorder waits its 20 s for every publisher of the recorded topics to go."""
    deadline = time.monotonic() + 240
    while process.poll() is None and time.monotonic() < deadline:
        if plant_log.exists() and 'run complete' in plant_log.read_text():
            break
        time.sleep(0.05)
    rogue.close()


def _realtime_run_beside(rogue: RogueProcess, tmp_path: Path, domain_id: int, *args: str):
    """(bag, run_rig.sh result) of a realtime run with ``rogue`` on its domain, stopped at the run's end."""
    from ehra_ros.ros.dds_env import localhost_ros_env

    bag = tmp_path / 'bag'
    process = subprocess.Popen(_rig_command(bag, *args), env=localhost_ros_env(domain_id), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        _close_at_the_runs_end(rogue, Path(f'{bag}.logs') / 'plant.log', process)
        out, err = process.communicate(timeout=240)
    finally:
        rogue.close()
        if process.poll() is None:
            process.kill()
    return bag, subprocess.CompletedProcess(process.args, process.returncode, out, err)


def _run(tmp_path: Path, domain_id: int, *args: str):
    from ehra_ros.ros.dds_env import localhost_ros_env

    bag = tmp_path / 'bag'
    result = subprocess.run(_rig_command(bag, *args), env=localhost_ros_env(domain_id), capture_output=True,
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


def _commands_V(bag: Path, topic: str, raw: bool = False) -> list:
    """The effort of every valve command recorded on ``topic`` (raw: (effort, its CDR bytes))."""
    from rosbags.rosbag2 import Reader

    from ehra_ros.ros import messages

    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        found = [(messages.decode_command(bytes(data))[1], bytes(data))   # (no connection: rosbags reads all)
                 for _, _, data in reader.messages(connections=connections)] if connections else []
    return found if raw else [volts for volts, _ in found]


def _foreign_errors(bag: Path) -> list[tuple[str, dict]]:
    """(message, values) of every ERROR foreign_publisher status in the bag's /diagnostics."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    found = []
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == contract.DIAGNOSTICS]
        for connection, _, raw in (reader.messages(connections=connections) if connections else ()):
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


def _watchdog_trips_resumed(bag: Path, plant_log: str) -> list[dict]:
    """The plant's watchdog ERROR statuses (key values) in the bag, checked to be followed each by
    an OK (commands resumed) before the run's end."""
    from test_reliability import _diagnostics

    statuses = [s for array in _diagnostics(bag) for s in array.status if s.name == 'ehra/plant/watchdog']
    levels = [s.level for s in statuses]
    assert levels == [2, 0] * (len(levels) // 2) and len(levels) % 2 == 0, (levels, plant_log[-2000:])
    return [{kv.key: kv.value for kv in s.values} for s in statuses if s.level == 2]


def _tracking_error_rad(run, after_s: float = 0.5, before_s: float = 4.0) -> float:
    """RMS of (reference - vane angle) from ``after_s`` to ``before_s`` [rad] (case 1's sensor
    fault starts at 4 s, and the PID follows the faulty reading): the controller's commands applied."""
    truth = run.series['truth']
    keep = (truth[:, 0] >= after_s) & (truth[:, 0] < before_s)
    return float(np.sqrt(np.nanmean((truth[keep, 5] - truth[keep, 1]) ** 2)))


@pytest.mark.timing
def test_a_foreign_0V_publisher_cannot_keep_the_realtime_watchdog_quiet(tmp_path):
    """Before: with the controller frozen, a rogue's 0 V answers counted as commands and the
    watchdog never tripped.  The rogue must be answering during the freeze (its receive times,
    in its own process), the trip must fall in it, and the controller's commands must come
    through before and after (no trip before the freeze, commands resumed, the vane tracking)."""
    import os
    import signal

    from ehra_ros.offline.bag_analysis import read_bag
    from ehra_ros.ros.dds_env import pick_free_domain_id
    from test_reliability import Rig, node_pid

    domain_id = pick_free_domain_id()
    rogue = RogueController(domain_id, volts=0.0)
    try:
        # 6 s: the rogue and the graph can take ~2 s to discover each other on a loaded VM.
        rig = Rig(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '6',
                  '--mode', 'realtime', '--control-period', '0.002')
        rig.wait_stepping()
        plant_log = rig.logs / 'plant.log'
        deadline = time.monotonic() + 10
        while f'foreign publisher on {contract.VALVE_COMMAND}' not in plant_log.read_text():
            assert time.monotonic() < deadline and rig.process.poll() is None, rig.stderr
            time.sleep(0.02)
        time.sleep(0.4)
        controller = node_pid(domain_id, 'controller')
        # A freeze can catch the controller holding a Fast DDS shared-memory port lock, which
        # stalls the plant's publications too (no sim time passes, no reference for the rogue to
        # answer: docs/guarantees.md); so up to three freezes, until the plant has tripped.
        freezes = []
        for _ in range(3):
            assert 'run complete' not in plant_log.read_text(), 'the run ended before the freezes:\n' + rig.stderr
            frozen_from = time.monotonic()
            os.kill(controller, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(controller, signal.SIGCONT)
            freezes.append((frozen_from, time.monotonic()))
            time.sleep(0.2)
            if 'watchdog: no valve command' in plant_log.read_text():
                break
        _close_at_the_runs_end(rogue, plant_log, rig.process)
        code = rig.finish()
    finally:
        rogue.close()
    assert code == 1 and "node 'plant' failed (status 5): the watchdog tripped" in rig.stderr, rig.stderr
    log = plant_log.read_text()
    assert _dropped_foreign(log, contract.VALVE_COMMAND) >= 0.9 * rogue.sent, log[-2000:]
    trips = _watchdog_trips_resumed(rig.bag, log)
    # The trip of the freeze: its sample time among the references the rogue answered meanwhile.
    # (At 500 Hz the graph needs about both cores, so a loaded VM can add a trip elsewhere;
    # what the foreign publisher must never do is keep the watchdog quiet, or silence the
    # controller's commands for good: every trip resumed, the vane tracking.)
    frozen_from, frozen_to = freezes[-1]   # the freeze that tripped the watchdog
    in_freeze = [stamp * 1e-9 for received, stamp in rogue.answered if frozen_from <= received <= frozen_to]
    assert in_freeze, (len(rogue.answered), freezes)
    in_freeze_trips = [t for t in trips if min(in_freeze) - 0.06 < float(t['sample_time_s']) <= max(in_freeze) + 0.01]
    assert len(in_freeze_trips) == 1 and in_freeze_trips[0]['silent_node'] == 'controller', (trips, in_freeze[:3])
    trip_time_s = float(in_freeze_trips[0]['sample_time_s'])
    # The rogue answered every reference of the silence the watchdog measured (its 0 V commands
    # were there to be taken, and were dropped: the count above).
    silence_s = float(in_freeze_trips[0]['silence'].split()[0])
    in_silence = [s for _, s in rogue.answered if trip_time_s - silence_s < s * 1e-9 <= trip_time_s + 1e-9]
    assert len(in_silence) >= round(silence_s / 0.002) - 1, (len(in_silence), silence_s)
    assert _tracking_error_rad(read_bag(rig.bag), after_s=trip_time_s + 0.5) < 1 * DEG


@pytest.mark.timing
def test_realtime_drops_foreign_commands_and_goes_on(tmp_path):
    """Before: the rogue's commands were applied (the newest stamp) and kept the watchdog quiet.
    Now each of its samples is dropped (counted) and the controller's keep driving the vane."""
    from ehra_ros.offline.bag_analysis import read_bag
    from ehra_ros.ros.dds_env import pick_free_domain_id

    domain_id = pick_free_domain_id()
    rogue = RogueController(domain_id)
    bag, result = _realtime_run_beside(rogue, tmp_path, domain_id, '--mode', 'realtime', '--control-period', '0.002',
                                       '--duration', '3')
    assert rogue.sent > 100
    plant_log = (tmp_path / 'bag.logs' / 'plant.log').read_text()
    # (A loaded VM may add a watchdog trip, which ends the run non-zero, saying so.)
    assert result.returncode == 0 or (result.returncode == 1 and "failed (status 5): the watchdog tripped" in
                                      result.stderr), result.stderr[-3000:] + plant_log[-2000:]
    assert f'foreign publisher on {contract.VALVE_COMMAND}' in plant_log and '/rogue' in plant_log
    assert _dropped_foreign(plant_log, contract.VALVE_COMMAND) >= 0.9 * rogue.sent, plant_log[-2000:]
    # The controller's commands never stopped for good (before: a trip at the rogue's detection
    # that never resumed); a loaded VM may add a resumed trip (500 Hz needs about both cores).
    _watchdog_trips_resumed(bag, plant_log)
    errors = _foreign_errors(bag)
    assert any(values['topic'] == contract.VALVE_COMMAND and '/rogue' in values['foreign_nodes']
               for _, values in errors), errors
    run = read_bag(bag)
    assert contract.VALVE_COMMAND in run.foreign_publishers and any('FOREIGN publishers' in n for n in run.notes)
    assert not np.any(run.series['command_V'] == 10.0)   # never the rogue's command
    # The recorder copied the rogue's samples aside by publisher GID, from the discovery poll
    # that saw it on (discovery can take seconds on a loaded VM), and only the rogue's: every copy
    # is a 10 V command.  The samples it took before it could tell them apart (the rogue's and
    # the controller's) are copied aside as unattributed: every 10 V command recorded has a copy
    # of one kind or the other, and the analysis leaves both out.
    copies = _commands_V(bag, bag_analysis.foreign_copy_topic(contract.VALVE_COMMAND), raw=True)
    unattributed = _commands_V(bag, bag_analysis.unattributed_copy_topic(contract.VALVE_COMMAND), raw=True)
    assert copies and {volts for volts, _ in copies} == {10.0} and len(copies) <= rogue.sent, (len(copies), rogue.sent)
    aside = {raw for _, raw in copies + unattributed}
    recorded_rogue = [raw for volts, raw in _commands_V(bag, contract.VALVE_COMMAND, raw=True) if volts == 10.0]
    assert recorded_rogue and all(raw in aside for raw in recorded_rogue), \
        (len(recorded_rogue), len(copies), len(unattributed))
    assert any(n.startswith('foreign samples left out') for n in run.notes), run.notes
    assert _tracking_error_rad(run) < 1 * DEG   # the 10 V rogue would have put it on the 45 deg stop


def test_a_foreign_reading_publisher_stops_a_lockstep_run_at_its_consumer(tmp_path):
    """The FDI and the controller take the measured readings: the first of them to see the second
    publisher stops the run (status 7, one line naming the topic and the node)."""
    _, _, lines = _lockstep_run_beside(RogueReadings, tmp_path)
    assert f'foreign publisher on {contract.MEASURED_JOINT_STATE}: /rogue_sensor' in lines[0]
    assert "stopped the run" in lines[0] and ("node 'fdi'" in lines[0] or "node 'controller'" in lines[0]), lines
