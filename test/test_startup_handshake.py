"""The start-up handshake counts only the rig's own nodes (ehra_ros/ros/startup.py): an
announcement from a foreign node or another process's node of the same name refuses the
start-up, named (node, GID); a foreign invalid one is only logged; subscribers count per
node; the plant steps only once the recorder matched every step topic; a second whole graph
on the domain: each run names the other and stops.  The rules without ROS first, then the
graph."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from ehra_ros.ros import contract
from ehra_ros.ros.startup import (SECOND_GRAPH_EXIT_CODE, STARTUP_FAILED_EXIT_CODE, Sender, StartupGate,
                                  missing_subscribers, rig_proof)

ROOT = Path(__file__).resolve().parents[1]
INTRUDER = ROOT / 'test' / 'startup_intruder.py'
TOKEN = 'a1' * 16
GID = '01f0' * 4


def _announcement(role, token=TOKEN, version=contract.CONTRACT_VERSION, **extra):
    info = {'node': role, 'name': role, 'contract_version': version, 'rig': {'control_period_s': 0.001}, **extra}
    if token:
        info['rig_proof'] = rig_proof(token, role)
    return json.dumps(info)


def _gate(external=(), recording=True, token=TOKEN):
    return StartupGate(list(external), 0.001, recording, deadline_s=10.0, token=token, instance='ours',
                       recorder_announces=True)


def _ours(role):
    return Sender(f'/{role}', GID)


# ------------------------------------------------------------------ the rules, no ROS
def test_the_rigs_own_nodes_open_the_gate_with_the_recorder():
    gate = _gate()
    for role in contract.SIMULATION_NODES:
        assert gate.on_run_info(_announcement(role), False, _ours(role)) == []
    assert gate.on_run_info(_announcement('plant', instance='ours'), False, _ours('plant')) == []
    assert gate.check(1.0, [])[0] == 'wait'          # the recorder has not matched every step topic
    assert gate.on_run_info(_announcement(contract.RECORDER), False, _ours(contract.RECORDER)) == []
    assert gate.check(1.0, []) == ('start', '')


@pytest.mark.parametrize('sender, text', [
    (Sender('/evil', GID), _announcement('controller')),                       # a foreign node, a copied proof
    (Sender('/controller', GID), _announcement('controller', token='')),        # same name, no proof
    (Sender('/controller', GID), _announcement('controller', token='b2' * 16)),  # another run's proof
    (Sender('/controller', GID), _announcement('controller', token='', rig_proof=rig_proof(TOKEN, 'fdi'))),  # fdi's
], ids=['foreign_node', 'no_proof', 'other_run', 'other_role'])
def test_a_foreign_valid_announcement_refuses_the_start_naming_node_and_gid(sender, text):
    gate = _gate()
    [event] = gate.on_run_info(text, False, sender)
    assert event.fail and event.code == STARTUP_FAILED_EXIT_CODE and event.text.startswith('start-up refused:')
    assert f'node {sender.node} (gid {GID})' in event.text and '\n' not in event.text
    assert 'controller' not in gate.announced


def test_without_a_token_the_node_name_decides():
    """Nodes started by hand (no run token): an announcement counts from the node of its role."""
    gate = _gate(token='')
    assert gate.on_run_info(_announcement('fdi', token=''), False, _ours('fdi')) == []
    [event] = gate.on_run_info(_announcement('controller', token=''), False, Sender('/evil', GID))
    assert event.fail and '/evil' in event.text


def test_a_foreign_invalid_announcement_is_only_logged_and_named():
    """Before: `/evil`'s contract-1 announcement stopped every run with "the controller
    announced itself ... with an invalid announcement", blaming the rig's own controller."""
    gate = _gate()
    [event] = gate.on_run_info(_announcement('controller', version=1, token=''), False, Sender('/evil', GID))
    assert event.level == 'warning' and not event.fail
    assert 'foreign invalid announcement of the controller' in event.text and f'node /evil (gid {GID})' in event.text
    assert 'announced itself' not in event.text
    # The rig's own invalid announcement still stops the start-up at once.
    [event] = gate.on_run_info(_announcement('controller', version=1), False, _ours('controller'))
    assert event.fail and 'the controller announced itself' in event.text


@pytest.mark.parametrize('started', [False, True])
def test_another_plant_is_a_second_graph_before_and_after_the_start(started):
    gate = _gate()
    assert gate.on_run_info(_announcement('plant', instance='ours'), started, _ours('plant')) == []
    [event] = gate.on_run_info(_announcement('plant', token='c3' * 16, instance='theirs'), started,
                               Sender('/plant', 'beef' * 4))
    assert event.fail and event.code == SECOND_GRAPH_EXIT_CODE
    assert event.text.startswith('second graph on this domain:') and 'gid beefbeefbeefbeef' in event.text


def test_a_foreign_recorder_does_not_stand_in_for_ours():
    gate = _gate()
    [event] = gate.on_run_info(_announcement(contract.RECORDER, token=''), False, Sender('/recorder', GID))
    assert event.fail and not gate.recorder_ready


def test_an_external_role_takes_a_node_of_its_own_name_but_none_of_ours():
    gate = _gate(external=['controller'])
    [event] = gate.on_run_info(_announcement('controller', token=''), False, Sender('/plant', GID))
    assert event.fail                                   # a node of ours cannot play the user's role
    events = gate.on_run_info(_announcement('controller', token=''), False, Sender('/my_pid_controller', GID))
    assert [e.level for e in events] == ['info'] and gate.aliases() == {'controller': 'my_pid_controller'}
    [event] = gate.on_run_info(_announcement('controller', token=''), False, Sender('/my_pid_controller', 'ab' * 8))
    assert event.fail and 'two nodes announced the role controller' in event.text


def test_subscribers_count_per_node_and_a_foreign_one_never_counts():
    required = contract.subscriber_nodes(contract.RAW_JOINT_STATE, recording=True)
    assert missing_subscribers(required, ['fault_injector', 'recorder']) == []
    # Before: a foreign reader on every step topic stood in for the recorder (the counts matched).
    assert missing_subscribers(required, ['fault_injector', 'evil_subscriber']) == ['recorder']
    clock = contract.subscriber_nodes(contract.CLOCK, recording=True)
    present = ['plant', 'fault_injector', 'fdi', 'controller', 'recorder']
    assert missing_subscribers(clock, present) == ['recorder']           # its recording subscription too
    assert missing_subscribers(clock, present + ['recorder']) == []
    command = contract.subscriber_nodes(contract.MEASURED_JOINT_STATE, recording=False)
    assert missing_subscribers(command, ['fdi', 'my_pid_controller'], {'controller': 'my_pid_controller'}) == []


# ------------------------------------------------------------------ the graph
def _domain() -> int:
    from ehra_ros.ros.dds_env import pick_free_domain_id

    return pick_free_domain_id()


@pytest.mark.graph
def test_foreign_nodes_named_as_the_roles_cannot_open_the_gate(tmp_path):
    """Finding: a process subscribing to every step topic and announcing fault_injector, fdi and
    controller opened the gate (the plant stepped 7.6 ms after it was ready).  Now the start-up
    is refused at once, in one line naming the foreign node and its GID."""
    from graph_runs import GraphRun, Helper

    domain_id = _domain()
    with Helper(domain_id, str(INTRUDER), '--subscribe', '--as-roles', 'fault_injector', 'fdi', 'controller'):
        with GraphRun(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '1') as run:
            code = run.finish()
    assert code == 1, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.startswith('run_rig.sh:') and 'failed' in line]
    assert len(lines) == 1 and 'start-up refused: a foreign announcement of the' in lines[0], run.stderr
    assert '(gid ' in lines[0] and 'node /' in lines[0], lines
    assert 'all nodes ready: stepping' not in run.log('plant')
    assert not (tmp_path / 'bag').exists()   # never stepped: no bag


@pytest.mark.graph
def test_a_foreign_subscriber_does_not_stand_in_for_a_stalled_recorder(tmp_path):
    """Finding: with a foreign reader on every step topic, a recorder stalled during start-up
    (SIGSTOP) lost the run's start (the bag began at t = 1.88 s of 2 s).  Now the plant waits
    for the recorder's own readiness, and the bag holds every step."""
    import os
    import signal

    from ehra_ros.offline.bag_analysis import read_bag, run_metrics
    from graph_runs import GraphRun, Helper
    from helpers import processes_on_domain

    domain_id = _domain()
    with Helper(domain_id, str(INTRUDER), '--subscribe'):
        with GraphRun(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '1',
                      '--control-period', '0.002') as run:
            assert run.wait_log('recorder', 'recording into', 90), run.stderr
            recorders = [pid for pid in processes_on_domain(domain_id)
                         if b'/recorder\x00' in Path(f'/proc/{pid}/cmdline').read_bytes()]
            assert len(recorders) == 1
            os.kill(recorders[0], signal.SIGSTOP)
            try:
                time.sleep(4.0)
                stepped_while_stalled = 'all nodes ready: stepping' in run.log('plant')
            finally:
                os.kill(recorders[0], signal.SIGCONT)
            code = run.finish()
    assert not stepped_while_stalled, run.log('plant')
    assert code == 0, run.stderr
    recorded = read_bag(tmp_path / 'bag')
    assert recorded.counts[contract.RAW_JOINT_STATE] == 500
    assert run_metrics(recorded).samples == 500 and not any('misses its first' in n for n in recorded.notes)


@pytest.mark.graph
def test_a_foreign_invalid_announcement_is_logged_and_the_run_goes_on(tmp_path):
    """Finding: `/evil` announcing the controller with contract_version 1 stopped every run,
    naming the rig's own controller."""
    from graph_runs import GraphRun, Helper

    domain_id = _domain()
    with Helper(domain_id, str(INTRUDER), '--invalid', 'controller') as intruder:   # there before the rig
        with GraphRun(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '0.5') as run:
            # (closed once the run is complete: the recorder would wait up to 20 s for its publisher to go)
            run.wait_log('plant', 'run complete', 90)
            intruder.close()
            code = run.finish()
    plant_log = run.log('plant')
    assert code == 0, run.stderr + plant_log[-2000:]
    assert 'ignoring a foreign invalid announcement of the controller' in plant_log and 'node /evil (gid ' in plant_log
    assert 'announced itself on /ehra/run_info with an invalid announcement' not in run.stderr + plant_log


@pytest.mark.graph
def test_a_second_graph_on_the_domain_each_names_the_other_and_stops(tmp_path):
    """Finding: a second graph started 2 s later took the first one's announcements and
    subscribers, stepped at once and stopped on its watchdog blaming its own nodes; no foreign
    node was named.  Now each run names a node of the other (its plant, or a publisher of the
    other on a loop topic) and stops; neither blames its own nodes."""
    from ehra_ros.ros.dds_env import localhost_ros_env

    from graph_runs import GraphRun

    domain_id = _domain()
    same_domain = {'ROS_DOMAIN_ID': str(domain_id)}
    args = ('--case', '1', '--controller', 'pid', '--duration', '30', '--control-period', '0.002')
    assert localhost_ros_env(domain_id)['ROS_DOMAIN_ID'] == str(domain_id)
    with GraphRun(tmp_path / 'first', domain_id, *args, env=same_domain) as first:
        assert first.wait_log('plant', 'all nodes ready: stepping', 90), first.stderr
        time.sleep(2.0)
        with GraphRun(tmp_path / 'second', domain_id, *args, env=same_domain) as second:
            codes = first.finish(timeout_s=120), second.finish(timeout_s=120)
    assert codes == (1, 1), (first.stderr, second.stderr)
    plants = first.log('plant') + second.log('plant')
    assert 'second graph on this domain' in plants, plants[-3000:]
    for run in (first, second):
        named = [line for line in run.stderr.splitlines()
                 if 'second graph on this domain' in line or 'foreign publisher on' in line]
        assert named and '(gid ' in named[0], run.stderr + '\n== plant.log\n' + run.log('plant')[-3000:]
        assert 'watchdog' not in run.stderr, run.stderr
