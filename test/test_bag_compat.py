"""Bags recorded before contract 2 (Float64MultiArray readings, log time = the recorder's
latest /clock) still open: `ehra analyze`, the player and `ehra replay-fdi`.

The fixture is a real bag of the contract-1 graph (scripts/run_rig.sh --case 1 --controller
pidc --duration 0.05 on main before the change), kept small: 50 steps, 128 KiB."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import cdr, contract, contract_v1
from ehra_ros.offline.bag_analysis import read_bag, run_metrics
from ehra_ros.offline.bag_compat import ContractV1Upgrade
from ehra_ros.model.config import load_rig_config
from ehra_ros.sim.runner import run

V1_BAG = Path(__file__).resolve().parent / 'fixtures' / 'bags' / 'v1_case1_pidc_50steps'


def in_process_case1_pidc():
    """The fixture's run in-process, with the choices of the version that recorded it: the PIDC
    derivative as the backward difference of the error and eq 23 taken literally (issue 13
    made the velocity derivative and the latched flag the defaults; both stay reachable)."""
    config = load_rig_config('case1', 'pidc')
    controller = dataclasses.replace(config.controller, pid=dataclasses.replace(
        config.controller.pid, derivative_source='error_difference'))
    fdi = dataclasses.replace(config.fdi, flag_policy='literal')
    return run(dataclasses.replace(config, controller=controller, fdi=fdi,
                                   scenario=dataclasses.replace(config.scenario, duration_s=0.05)))


def test_the_fixture_is_a_contract_1_bag():
    recorded = read_bag(V1_BAG)
    assert recorded.contract_version == 1
    assert recorded.counts[contract_v1.MEASURED_SENSORS] == 50 and contract.RAW_JOINT_STATE not in recorded.counts


def test_contract_1_bag_analyses_as_the_in_process_runner_computes():
    recorded = read_bag(V1_BAG)
    reference = in_process_case1_pidc()
    assert run_metrics(recorded) == reference.metrics
    assert np.array_equal(recorded.series[bag_analysis.TRUTH][:, 1], reference.trace['true_angle_rad'])
    assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
    assert np.array_equal(recorded.series[bag_analysis.MEASURED][:, 1], reference.trace['measured_angle_rad'])


def test_cli_analyze_and_figures_on_a_contract_1_bag(tmp_path, capsys):
    from ehra_ros.cli.main import main

    assert main(['analyze', str(V1_BAG), '--figures', str(tmp_path)]) == 0
    assert 'pidc' in capsys.readouterr().out
    assert (tmp_path / 'fig3_case1_pidc.png').exists()


def test_contract_1_measured_sample_becomes_the_three_contract_2_readings():
    from rosbags.rosbag2 import Reader

    upgrade = ContractV1Upgrade()
    with Reader(V1_BAG) as reader:
        out = [(topic, raw) for connection, _, raw in reader.messages()
               for topic, raw in upgrade(connection.topic, bytes(raw))]
    assert upgrade.upgraded == 50
    joint_states = [cdr.decode_joint_state(raw) for topic, raw in out if topic == contract.MEASURED_JOINT_STATE]
    recorded = read_bag(V1_BAG).series[bag_analysis.MEASURED]
    assert [js.stamp_ns for js in joint_states] == [round(t * 1e9) for t in recorded[:, 0]]
    assert [js.position[0] for js in joint_states] == list(recorded[:, 1])
    pressures = [cdr.decode_fluid_pressure(raw).fluid_pressure_Pa for topic, raw in out
                 if topic == contract.MEASURED_CHAMBER_1_PRESSURE]
    assert pressures == list(recorded[:, 3])
    assert joint_states[0].effort[0] == pytest.approx(1.2e-4 * (recorded[0, 3] - recorded[0, 4]))
    assert not any(topic == contract_v1.MEASURED_SENSORS for topic, _ in out)


@pytest.mark.graph
@pytest.mark.ros
def test_replay_fdi_on_a_contract_1_bag_reproduces_its_fdi_outputs(tmp_path, ros_domain_id, capsys):
    from ehra_ros.cli.main import main

    bag = tmp_path / 'v1'
    shutil.copytree(V1_BAG, bag)
    out = tmp_path / 'replayed'
    assert main(['replay-fdi', str(bag), str(out)]) == 0, capsys.readouterr().err
    original, replayed = read_bag(bag), read_bag(out)
    assert replayed.contract_version == contract.CONTRACT_VERSION
    for signal in (bag_analysis.FAULT_FLAG, bag_analysis.FAULT_ESTIMATE, bag_analysis.ESTIMATED_ANGLE,
                   bag_analysis.TRUTH, bag_analysis.COMMAND):
        assert np.array_equal(replayed.series[signal], original.series[signal]), signal
    assert replayed.counts[contract.MEASURED_JOINT_STATE] == 50
