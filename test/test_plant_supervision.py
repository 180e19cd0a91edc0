"""The plant's watchdog and start-up policy without ROS (ehra_ros.ros.watchdog, ehra_ros.ros.startup);
the graph tests (test_reliability, test_external_nodes) check the node that wraps them."""
import json

import pytest

from ehra_ros.ros import contract
from ehra_ros.ros.startup import StartupGate
from ehra_ros.ros.watchdog import (LockstepWatchdog, RealtimeWatchdog, missing_inputs, silent_nodes,
                                   trip_report)


def test_lockstep_watchdog_trips_only_beyond_its_bound_and_not_after_the_run():
    watchdog = LockstepWatchdog(2.0)
    assert watchdog.enabled and watchdog.poll_period_s == 0.05
    assert watchdog.silence_s(100.0) is None                  # nothing published yet
    watchdog.sample_published(10.0)
    assert watchdog.silence_s(12.0) is None                   # exactly the bound: not yet
    assert watchdog.silence_s(12.5) == pytest.approx(2.5)
    watchdog.run_ended()
    assert watchdog.silence_s(50.0) is None
    assert not LockstepWatchdog(0.0).enabled
    assert LockstepWatchdog(0.1).poll_period_s == pytest.approx(0.025)


def test_realtime_watchdog_trips_once_holds_zero_and_resumes():
    watchdog = RealtimeWatchdog(0.05)
    states = []
    for k in range(200):
        t = k * 0.001
        if k < 10 or k >= 150:                 # commands until 9 ms, silence, commands again from 150 ms
            watchdog.command_received(t)
        states.append((k, *watchdog.check(t)))
    trips = [(k, s) for k, state, s in states if state == 'trip']
    assert len(trips) == 1 and trips[0][0] == 60 and trips[0][1] == pytest.approx(0.051)   # 9 ms + 51 ms
    assert all(state == 'silent' for k, state, _ in states if 60 < k < 150)
    assert [k for k, state, _ in states if state == 'resumed'] == [150]
    assert not watchdog.tripped
    off = RealtimeWatchdog(0.0)
    assert off.check(100.0)[0] is None


def test_the_silent_node_is_the_owner_of_the_missing_input_or_the_one_without_publishers():
    assert missing_inputs({'faults'}) == ['valve command']
    assert missing_inputs({}) == ['valve command', 'actuator faults']
    every_topic_published = lambda topic: 1  # noqa: E731
    assert silent_nodes(['valve command'], every_topic_published) == ([], ['controller'])
    fdi_gone = lambda topic: 0 if topic in [t.name for t in contract.published_by('fdi')] else 1  # noqa: E731
    gone, direct = silent_nodes(['valve command'], fdi_gone)
    assert gone == ['fdi'] and direct == ['controller']
    message, values = trip_report('2.100 s wall time', ['valve command'], gone, direct, 4.2, 'lockstep')
    assert 'silent node: fdi' in message and 'no publisher left in the graph for the outputs of fdi' in message
    assert values['silent_node'] == 'fdi' and values['applied_command_V'] == '0.0'


def _announcement(role, name=None, period=0.001):
    return json.dumps({'node': role, 'name': name or role, 'contract_version': contract.CONTRACT_VERSION,
                       'rig': {'control_period_s': period}})


def test_startup_waits_for_every_role_then_starts():
    gate = StartupGate([], 0.001, True, deadline_s=10.0)
    assert gate.check(0.0, [])[0] == 'wait'
    for role in contract.SIMULATION_NODES:
        if role != 'plant':
            assert gate.on_run_info(_announcement(role), started=False) == [], role
    gate.on_run_info(_announcement('plant'), started=False)
    assert gate.missing() == []
    assert gate.check(1.0, [('/clock', 1, 2)])[0] == 'wait'      # its own publishers not matched yet
    assert gate.check(1.0, []) == ('start', '')


@pytest.mark.parametrize('left_out', [role for role in contract.SIMULATION_NODES])
def test_startup_waits_while_any_one_role_has_not_announced_itself(left_out):
    gate = StartupGate([], 0.001, True, deadline_s=10.0)
    for role in contract.SIMULATION_NODES:
        if role != left_out:
            gate.on_run_info(_announcement(role), started=False)
    assert gate.missing() == [left_out]
    assert gate.check(1.0, [])[0] == 'wait'


def test_startup_timeout_names_what_is_missing_and_what_was_ignored():
    gate = StartupGate(['controller'], 0.001, True, deadline_s=5.0)
    [ignored] = gate.on_run_info('{"node": "someone_else"}', started=False)
    assert ignored.level == 'warning' and not ignored.fail
    state, line = gate.check(6.0, [(contract.VALVE_COMMAND, 0, 2)])
    assert state == 'timeout'
    assert 'from the external controller' in line and f'{contract.VALVE_COMMAND} has 0 of 2 subscribers' in line
    assert '1 run info message(s) ignored' in line


def test_an_invalid_announcement_of_an_awaited_role_fails_at_once_and_a_duplicate_role_is_an_error():
    gate = StartupGate(['fdi'], 0.001, False, deadline_s=5.0)
    [event] = gate.on_run_info(_announcement('fdi', period=0.002), started=False)
    assert event.fail and 'external fdi' in event.text and 'invalid announcement' in event.text
    gate = StartupGate(['controller'], 0.001, False, deadline_s=5.0)
    assert [e.level for e in gate.on_run_info(_announcement('controller', 'mine'), False)] == ['info']
    events = gate.on_run_info(_announcement('controller', 'another'), False)
    assert [e.level for e in events] == ['error', 'info'] and 'two nodes announced the role controller' in events[0].text
    with pytest.raises(ValueError, match='external_nodes'):
        StartupGate(['plant'], 0.001, False, 1.0)
