"""isolating_ftc (issue 15): the estimator from encoder, velocity sensor and flow law, detection
and isolation of a fault on either sensor, bumpless switching, return, the isolation topic in
the graph and in `ehra analyze`."""
from __future__ import annotations

import dataclasses
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from ehra_ros.sim import isolation_study, runner
from ehra_ros.model.config import load_rig_config
from ehra_ros.model.isolation import (DETECTED, HEALTHY, POSITION_FAULTY, VELOCITY_FAULTY, IsolatingEstimator,
                                      IsolationParameters, isolation_report)
from ehra_ros.model.parameters import DEG
from helpers import delayed_config_with_scenario, run_rig_on_scenario_file

ROOT = Path(__file__).resolve().parents[1]


def study_run(fault_class, corner='nominal', duration_s=10.0, case='case1'):
    config = isolation_study.run_config(case, 'isolating_ftc', corner, fault_class, duration_s)
    result = runner.run(config)
    report = isolation_report(result.trace['time_s'], result.trace['sensor_isolation'], config.scenario.to_dict())
    return result, report


@pytest.mark.parametrize('case', ['case1', 'case2', 'case3'])
def test_paper_cases_ideal_within_a_hundredth_of_a_degree_and_the_fault_isolated(case):
    result = runner.run_case(case, 'isolating_ftc')
    assert result.metrics.l2_error_deg <= 0.01
    report = isolation_report(result.trace['time_s'], result.trace['sensor_isolation'],
                              result.config.scenario.to_dict())
    (fault,) = report['faults']
    assert fault['correct'] and fault['latency_s'] <= 0.05 and report['false_alarms'] == 0


@pytest.mark.parametrize('fault_class', ['velocity_bias', 'velocity_scale', 'velocity_stuck', 'velocity_noise_burst'])
def test_velocity_faults_are_isolated_and_tolerated(fault_class):
    result, report = study_run(fault_class, corner='k_t -20%')
    (fault,) = report['faults']
    assert fault['isolated'] == 'velocity sensor' and fault['correct'], fault
    assert report['false_alarms'] == 0
    assert result.metrics.l2_error_deg <= 0.02
    # flow_ftc, which integrates the faulty velocity, is far off on the lasting faults.
    if fault_class in ('velocity_bias', 'velocity_stuck'):
        flow = runner.run(isolation_study.run_config('case1', 'flow_ftc', 'k_t -20%', fault_class, 10.0)).metrics
        assert flow.l2_error_deg > 3 * result.metrics.l2_error_deg


@pytest.mark.parametrize('fault_class', ['sensor_fault', 'position_drift', 'position_stuck'])
def test_position_faults_are_isolated_within_50_ms_and_tolerated(fault_class):
    result, report = study_run(fault_class)
    (fault,) = report['faults']
    assert fault['isolated'] == 'position sensor' and fault['correct'], fault
    assert fault['latency_s'] <= 0.05 and report['false_alarms'] == 0
    assert result.metrics.l2_error_deg <= 0.02


def test_missing_velocity_is_named_and_bridged_by_the_flow_law():
    result, report = study_run('velocity_dropout')
    codes, t = result.trace['sensor_isolation'], result.trace['time_s']
    window = (t >= 5.0) & (t < 5.5)
    assert np.all(codes[window] == VELOCITY_FAULTY) and np.all(codes[t >= 5.5] == HEALTHY)
    assert np.all(np.abs(result.trace['command_V'][window]) > 0.0)      # no hold-then-0 V: it keeps tracking
    assert result.metrics.l2_error_deg <= 0.01


def test_a_fault_that_clears_hands_back_to_the_encoder_without_a_bump():
    config = isolation_study.run_config('case1', 'isolating_ftc', 'nominal', 'position_bias', 8.0)
    scenario = config.scenario.to_dict()
    scenario['position_bias'].update(onset_s=2.0, duration_s=1.0)
    from ehra_ros.model.scenario import scenario_from_dict

    result = runner.run(dataclasses.replace(config, scenario=scenario_from_dict(scenario)))
    codes, t, u = result.trace['sensor_isolation'], result.trace['time_s'], result.trace['command_V']
    isolated = np.flatnonzero(codes == POSITION_FAULTY)
    assert t[isolated[0]] == pytest.approx(2.0) and isolated[-1] == np.flatnonzero(codes)[-1]
    back = t[isolated[-1] + 1]
    params = result.config.controller.isolation
    # trusted again once it agreed for the hold (counted from its last disagreeing sample, 2.999 s)
    assert 3.0 + params.return_hold_s - 0.0015 <= back < 3.0 + params.return_hold_s + 0.5
    assert np.all(codes[t > back] == HEALTHY)
    # Bumpless: the command changes at the switches no more than elsewhere in the run.
    du = np.abs(np.diff(u))
    switches = np.flatnonzero(np.diff(codes) != 0)
    assert du[switches].max() <= 2.0 * np.percentile(du, 99.9)
    assert result.metrics.l2_error_deg <= 0.01


@pytest.mark.parametrize('corner', ['nominal', 'J+ B- beta+ k_t- C0+'])
def test_no_false_alarm_fault_free_realistic(corner):
    config = isolation_study.run_config('fault-free', 'isolating_ftc', corner)
    result = runner.run(config)
    assert not np.any(result.trace['sensor_isolation'])
    assert result.metrics.l2_error_deg <= 0.01


def _with_isolation(config, **changes):
    isolation = dataclasses.replace(config.controller.isolation, **changes)
    return dataclasses.replace(config, controller=dataclasses.replace(config.controller, isolation=isolation))


def test_eq7_case_realistic_within_a_hundredth_of_a_degree_at_the_former_worst_corner():
    """Case 2 realistic at J- B+ beta- k_t+ C0- was 0.0122 deg with the angle on the velocity
    integral alone for the 16 s after the eq-7 isolation (a random walk); weighing the flow law's
    track, whose error stays bounded, against it brings the run under 0.01 deg (0.0070)."""
    from ehra_ros.sim.robustness import study_config

    config = study_config('case2', 'isolating_ftc', 'J- B+ beta- k_t+ C0-')
    fused = runner.run(config).metrics.l2_error_deg
    # Without the flow law (its error assumed huge, so its weight is ~0): the random walk.
    alone = runner.run(_with_isolation(config, flow_track_error_std_deg=10.0)).metrics.l2_error_deg
    assert fused <= 0.01 < alone


def test_a_leakage_fault_drops_the_flow_law_while_the_encoder_is_isolated():
    """Case 3's leakage fault from 8 s moves the flow track by ~0.1 deg: the gate drops it (the angle
    is then the dead reckoning alone), so the run stays where the velocity integral puts it."""
    from ehra_ros.sim.robustness import study_config

    config = study_config('case3', 'isolating_ftc', 'nominal')
    rig = runner.Rig(config)
    isolator = rig.controller.inner.isolator
    dropped_s = None
    for _ in range(rig.steps):
        raw = rig.plant.sample()
        measured, actuator, _truth = rig.injector.step(raw)
        u = rig.controller.compute(measured, rig.fdi.update(measured), config.scenario.reference(raw.time_s))
        if dropped_s is None and isolator.mode == POSITION_FAULTY and not isolator.fusing:
            dropped_s = raw.time_s
        rig.plant.advance(u, actuator)
    assert isolator.mode == POSITION_FAULTY and 8.0 < dropped_s < 11.0
    alone = runner.run(_with_isolation(config, flow_track_error_std_deg=10.0)).metrics.l2_error_deg
    assert runner.run(config).metrics.l2_error_deg <= alone + 0.0005


def test_two_faulty_sensors_are_not_tolerated():
    """The limit the README states: with the encoder AND the velocity sensor faulty the referee can
    only say something is wrong; the angle rests on a faulty source and the error grows."""
    config = isolation_study.run_config('case1', 'isolating_ftc', 'nominal', 'velocity_bias', 10.0)
    scenario = config.scenario.to_dict()
    scenario['velocity_bias'].update(bias_deg_s=2.0)
    scenario['position_bias'] = {'onset_s': 5.0, 'duration_s': 5.0, 'bias_deg': 8.0}
    from ehra_ros.model.scenario import scenario_from_dict

    result = runner.run(dataclasses.replace(config, scenario=scenario_from_dict(scenario)))
    assert result.metrics.l2_error_deg > 0.05


def _random_inputs(steps, lanes, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 1e-3
    angle = 0.1 * np.sin(t)[:, None] + 1.7e-4 * rng.standard_normal((steps, lanes))
    velocity = 0.1 * np.cos(t)[:, None] + 1.7e-3 * rng.standard_normal((steps, lanes))
    valve = 1e-3 * 0.1 * np.cos(t)[:, None] * (1.0 + 0.2 * np.arange(lanes)) + 1e-7 * rng.standard_normal((steps, lanes))
    compression = 1e-6 * rng.standard_normal((steps, lanes))
    angle[300:, 0] += 5 * DEG                      # an encoder bias on lane 0
    velocity[400:, 1] += 2 * DEG                   # a velocity bias on lane 1
    angle[500:520, 2] = np.nan                     # missing readings on lane 2
    velocity[600:650, 2] = np.nan
    valve[0] = compression[0] = np.nan              # no command yet at the first sample
    return t, angle, velocity, valve, compression


def test_the_estimator_gives_the_same_bits_on_floats_and_on_lanes():
    steps, lanes = 1500, 3
    t, angle, velocity, valve, compression = _random_inputs(steps, lanes)
    params = IsolationParameters()
    vector = IsolatingEstimator(params, 1e-3, lanes)
    scalars = [IsolatingEstimator(params, 1e-3) for _ in range(lanes)]
    for k in range(steps):
        estimate = vector.update(float(t[k]), angle[k], velocity[k], valve[k], compression[k])
        for i, scalar in enumerate(scalars):
            value = scalar.update(float(t[k]), float(angle[k, i]), float(velocity[k, i]), float(valve[k, i]),
                                  float(compression[k, i]))
            assert value == estimate[i] or (math.isnan(value) and math.isnan(estimate[i])), (k, i)
            assert scalar.isolation == vector.isolation[i]
        if k == 700:
            vector.missed(np.full(lanes, 1e-4), np.array([True, False, True]))
            for i in (0, 2):
                scalars[i].missed(1e-4, True)
    assert [s.first_isolation for s in scalars] == list(vector.first_isolation) == [POSITION_FAULTY,
                                                                                     VELOCITY_FAULTY, POSITION_FAULTY]


def test_isolation_report_counts_latency_rightness_and_false_alarms():
    t = np.arange(0, 10, 0.001)
    codes = np.zeros_like(t, dtype=int)
    codes[(t >= 1.0) & (t < 1.2)] = DETECTED                   # a false alarm
    codes[(t >= 4.02) & (t < 4.03)] = DETECTED
    codes[(t >= 4.03) & (t < 7.0)] = POSITION_FAULTY
    report = isolation_report(t, codes, {'position_bias': {'onset_s': 4.0, 'duration_s': 2.0},
                                         'leakage': {'onset_s': 1.0}})
    (fault,) = report['faults']
    assert fault['latency_s'] == pytest.approx(0.02) and fault['correct'] and fault['isolated_s'] == pytest.approx(4.03)
    assert report['false_alarms'] == 1
    wrong = isolation_report(t, np.where(codes == POSITION_FAULTY, VELOCITY_FAULTY, codes),
                             {'position_bias': {'onset_s': 4.0, 'duration_s': 2.0}})
    assert not wrong['faults'][0]['correct']


def test_sim_duration_option_and_its_bad_value(capsys):
    from ehra_ros.cli.main import main

    assert main(['sim', '--case', '1', '--controller', 'isolating_ftc', '--duration', '-1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'duration' in err[0]


@pytest.mark.graph
def test_graph_equals_the_in_process_runner_and_analyze_reports_the_isolation(tmp_path):
    """A lockstep graph run of isolating_ftc with noise, a one-period delay, a velocity bias and a
    position bias: bit for bit as in-process, /ehra/fdi/isolation recorded and analysed."""
    from ehra_ros.offline import bag_analysis
    from ehra_ros.ros import contract
    from ehra_ros.offline.bag_analysis import read_bag, run_metrics, sensor_isolation_report

    config_dir, scenario_file = delayed_config_with_scenario(
        tmp_path, ROOT, 'case1', 'case1_two_faults', duration_s=4.0, sensor_fault=None, sensor_noise={'seed': 7},
        velocity_bias={'onset_s': 1.0, 'duration_s': 1.0, 'bias_deg_s': 1.0},
        position_bias={'onset_s': 3.0, 'duration_s': 0.5, 'bias_deg': 2.0})
    bag = tmp_path / 'bag'
    result = run_rig_on_scenario_file(scenario_file, 'isolating_ftc', config_dir, bag)
    assert result.returncode == 0, result.stderr[-3000:]
    reference = runner.run(load_rig_config(str(scenario_file), 'isolating_ftc', directory=config_dir))
    recorded = read_bag(bag)
    assert recorded.counts[contract.SENSOR_ISOLATION] == 4000
    assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
    assert np.array_equal(recorded.series[bag_analysis.TRUTH][:, 1], reference.trace['true_angle_rad'])
    isolation = recorded.series[bag_analysis.SENSOR_ISOLATION]
    assert np.array_equal(isolation[:, 1], reference.trace['sensor_isolation'])
    report = sensor_isolation_report(recorded)
    assert sorted((f['fault'], f['isolated'], f['correct']) for f in report['faults']) == [
        ('position_bias', 'position sensor', True), ('velocity_bias', 'velocity sensor', True)]
    assert report['false_alarms'] == 0
    assert run_metrics(recorded).l2_error_deg <= 0.02
    analyzed = subprocess.run([str(ROOT / '.venv' / 'bin' / 'ehra'), 'analyze', str(bag)], capture_output=True,
                              text=True, timeout=120)
    assert analyzed.returncode == 0 and 'sensor isolation (/ehra/fdi/isolation):' in analyzed.stdout
    assert 'velocity_bias (onset 1 s, velocity sensor): detected after' in analyzed.stdout


@pytest.mark.parametrize('index', [394, 9, 429])
def test_the_sweeps_velocity_noise_bursts_are_isolated_as_the_velocity_sensor(index):
    """Runs 394, 9 and 429 of the seed-1 sweep (velocity noise bursts of 1.7-2.3 deg/s under a ±20 %
    model): the burst's velocity integral, a random walk, stayed inside the referee's margin, so
    394 was first dropped and then read as an encoder fault on a 3-sigma encoder reading, and 9
    and 429 were dropped after 2 s.  The velocity noise test names the velocity sensor."""
    from ehra_ros.sim.sweep.scenarios import generate_scenarios

    base = load_rig_config()
    (scenario,) = generate_scenarios(1, [index], 20.0, base)
    assert scenario.fault_class == 'velocity_noise_burst'
    result = runner.run(scenario.rig_config('isolating_ftc', base))
    report = isolation_report(result.trace['time_s'], result.trace['sensor_isolation'], scenario.scenario.to_dict())
    assert [(f['fault'], f['isolated'], f['correct']) for f in report['faults']] == [
        ('velocity_noise_burst', 'velocity sensor', True)], report
    assert report['false_alarms'] == 0
    codes = result.trace['sensor_isolation']
    assert not np.any(codes == POSITION_FAULTY)      # never the encoder
    assert result.metrics.l2_error_deg <= 0.02
