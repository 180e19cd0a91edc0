"""flow_ftc (issue 7): accuracy on the paper cases, robustness to noise, delay and model
error, the computation delay itself, the linear stability margins, and the graph."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.sim import robustness, runner
from ehra_ros.model import stability
from ehra_ros.model.config import load_rig_config
from ehra_ros.model.controllers import ControllerConfig, FlowFtcParameters, make_controller
from ehra_ros.model.observer import FdiOutput
from ehra_ros.model.parameters import ConfigError
from ehra_ros.model.plant import SensorSample
from helpers import delayed_config_with_scenario, run_rig_on_scenario_file

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('case', [1, 2, 3])
def test_paper_cases_within_a_hundredth_of_a_degree(paper_runs, case):
    metrics = paper_runs[(case, 'flow_ftc')].metrics
    assert metrics.l2_error_deg <= 0.01
    # ~2e-4 deg measured; without the trapezoidal correction of the NUIO angle it is ~4e-3
    assert metrics.l2_error_deg <= 1e-3
    assert metrics.max_abs_command_V <= 10.0
    assert metrics.detection_time_s is not None  # the FDI still reports the fault


@pytest.mark.parametrize('corner', ['all +20%', 'all -20%', 'J+ B- beta+ k_t- C0+'])
@pytest.mark.parametrize('case', ['case1', 'case3'])
def test_noise_delay_and_model_error_stay_within_five_hundredths(case, corner):
    row = robustness.run_one((case, 'flow_ftc', corner, robustness.StudyConditions()))
    assert row.l2_error_deg <= 0.05, row
    assert row.max_abs_command_V <= 10.0
    assert row.false_alarms == 0


@pytest.mark.parametrize('controller', ['tsmc', 'abtsmc'])
def test_backstepping_runs_away_with_the_valve_gain_underestimated_by_20_percent(controller):
    """The README's robustness finding: with k_t -20 % in the controller's model (noise and a
    one-period delay as in the study) the TSMC and ABTSMC leave the reference within ~0.2 s
    and saturate the valve; at the nominal model, under the same conditions, they track."""
    from ehra_ros.model.parameters import DEG

    def first_second(corner):
        config = robustness.study_config('case1', controller, corner)
        config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=1.0))
        result = runner.run(config)
        error_deg = np.abs(result.trace['true_angle_rad'] - result.trace['reference_rad']) / DEG
        return result.metrics, error_deg

    nominal, nominal_error = first_second('nominal')
    assert nominal_error.max() < 2.0 and nominal.max_abs_command_V < 5.0
    mistuned, mistuned_error = first_second('k_t -20%')
    assert mistuned_error.max() > 20.0 and mistuned.max_abs_command_V == pytest.approx(10.0)
    assert np.argmax(mistuned_error > 20.0) < 500            # gone within half a second


def test_no_false_alarm_without_a_sensor_fault():
    row = robustness.run_one((robustness.FAULT_FREE, 'flow_ftc', 'all -20%', robustness.StudyConditions()))
    assert row.false_alarms == 0 and row.detection_time_s is None
    assert row.l2_error_deg <= 0.05


def test_study_config_applies_noise_delay_and_mismatch():
    config = robustness.study_config('case2', 'tsmc', 'J+ B- beta+ k_t- C0+')
    nominal = load_rig_config('case2', 'tsmc')
    assert config.controller.computation_delay_steps == 1
    assert config.scenario.sensor_noise is not None and config.scenario.sensor_noise.seed == 1
    assert config.controller.model.inertia_kg_m2 == pytest.approx(1.2 * nominal.controller.model.inertia_kg_m2)
    assert config.controller.model.valve_gain_m3_s_V_sqrtPa == pytest.approx(
        0.8 * nominal.controller.model.valve_gain_m3_s_V_sqrtPa)
    assert config.plant == nominal.plant  # only the controller's model is wrong
    free = robustness.study_config(robustness.FAULT_FREE, 'tsmc', 'nominal')
    assert free.scenario.sensor_fault is None and free.scenario.leakage is not None


def _sample(k):
    return SensorSample(k * 1e-3, 0.01 * k, 0.1, 5.05e6 + 1e3 * k, 5.05e6 - 1e3 * k)


def _fdi(k):
    return FdiOutput(k * 1e-3, 0.01 * k, 0.0, False, 0.01 * k, True)


def test_computation_delay_shifts_the_commands_by_whole_periods():
    reference = (0.1, 0.2, 0.0, 0.0)
    plain = make_controller(ControllerConfig(controller_type='flow_ftc'), 1e-3)
    delayed = make_controller(ControllerConfig(controller_type='flow_ftc', computation_delay_steps=2), 1e-3)
    undelayed = [plain.compute(_sample(k), _fdi(k), reference) for k in range(10)]
    shifted = [delayed.compute(_sample(k), _fdi(k), reference) for k in range(10)]
    assert shifted[:2] == [0.0, 0.0]
    assert shifted[2:] == undelayed[:8]
    assert len(set(undelayed)) > 5  # the commands do change from step to step


@pytest.mark.parametrize('delay', [-1, 101, 1.5, True])
def test_out_of_range_delay_is_a_config_error(delay):
    with pytest.raises(ConfigError, match='computation_delay_steps'):
        make_controller(ControllerConfig(controller_type='flow_ftc', computation_delay_steps=delay), 1e-3)


def test_out_of_range_gain_names_the_parameter():
    with pytest.raises(ConfigError, match='position_error_gain_per_s'):
        FlowFtcParameters(position_error_gain_per_s=0.0)


def _simulated_l2(gain_scale: float, delay_steps: int, duration_s: float = 2.0) -> float:
    config = load_rig_config('case1', 'flow_ftc')
    gains = config.controller.flow_ftc
    gains = dataclasses.replace(gains, position_error_gain_per_s=gains.position_error_gain_per_s * gain_scale,
                                position_integral_gain_per_s2=gains.position_integral_gain_per_s2 * gain_scale)
    config = dataclasses.replace(
        config, scenario=dataclasses.replace(config.scenario, duration_s=duration_s),
        controller=dataclasses.replace(config.controller, flow_ftc=gains, computation_delay_steps=delay_steps))
    return runner.run(config).metrics.l2_error_deg


@pytest.mark.parametrize('delay_steps', [0, 1])
def test_linear_gain_margin_predicts_where_the_simulation_goes_unstable(delay_steps):
    config = load_rig_config('case1', 'flow_ftc')
    margin = stability.gain_margin(config.plant, config.controller.model, config.controller.flow_ftc,
                                   config.control_period_s, delay_steps)
    assert margin > 2.0  # the documented margin of the shipped gains
    assert _simulated_l2(0.8 * margin, delay_steps) < 0.01
    assert _simulated_l2(1.25 * margin, delay_steps) > 0.1


def test_shipped_gains_keep_a_margin_over_the_mismatch_box():
    """Gain margin >= 2 with 0-4 periods of delay, and stable for every corner's model."""
    config = load_rig_config('case1', 'flow_ftc')
    gains, period = config.controller.flow_ftc, config.control_period_s
    for delay in range(5):
        assert stability.gain_margin(config.plant, config.controller.model, gains, period, delay) >= 2.0
    for corner in robustness.CORNERS:  # (only k_t and C0 enter the loop linearised at rest)
        model = robustness.study_config('case1', 'flow_ftc', corner).controller.model
        assert stability.spectral_radius(config.plant, model, gains, period, 1) < 1.0, corner
    assert stability.delay_margin_steps(config.plant, config.controller.model, gains, period) >= 10


def test_study_rejects_bad_conditions_instead_of_reporting_divergence():
    with pytest.raises(ConfigError, match='computation_delay_steps'):
        robustness.run_one(('case1', 'flow_ftc', 'nominal', robustness.StudyConditions(delay_steps=-1)))
    with pytest.raises(ConfigError, match='fraction'):
        robustness.StudyConditions(fraction=1.0)


@pytest.mark.graph
def test_graph_with_noise_and_delay_equals_the_in_process_runner(tmp_path):
    """A lockstep graph run of flow_ftc with sensor noise and a one-period delay, bit for bit; case 3's
    three faults moved into 2.5 s (disturbance 0.5 s, sensor 1 s, leakage 2 s) so one short run has them all."""
    import yaml

    from ehra_ros.offline.bag_analysis import read_bag, run_metrics
    from ehra_ros.offline import bag_analysis

    case3 = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'case3.yaml').read_text())
    config_dir, scenario_file = delayed_config_with_scenario(
        tmp_path, ROOT, 'case3', 'case3_noisy', duration_s=2.5, sensor_noise={'seed': 7},
        disturbance=dict(case3['disturbance'], onset_s=0.5), sensor_fault=dict(case3['sensor_fault'], onset_s=1.0),
        leakage=dict(case3['leakage'], onset_s=2.0))
    bag = tmp_path / 'bag'
    result = run_rig_on_scenario_file(scenario_file, 'flow_ftc', config_dir, bag)
    assert result.returncode == 0, result.stderr[-3000:]
    reference = runner.run(load_rig_config(str(scenario_file), 'flow_ftc', directory=config_dir))
    assert reference.config.controller.computation_delay_steps == 1
    recorded = read_bag(bag)
    assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
    assert np.array_equal(recorded.series[bag_analysis.TRUTH][:, 1], reference.trace['true_angle_rad'])
    for fault in ('true_disturbance_rad_s2', 'true_sensor_fault_rad', 'leakage_coefficient'):   # all three ran
        assert np.count_nonzero(reference.trace[fault]) > 0, fault
    assert run_metrics(recorded).l2_error_deg <= 0.05


def _dropout_run(monkeypatch=None):
    config = load_rig_config('case1', 'flow_ftc')
    scenario = config.scenario.to_dict()
    scenario.pop('sensor_fault')
    scenario['sensor_dropout'] = {'onset_s': 4.0, 'duration_s': 0.1}
    from ehra_ros.model.scenario import scenario_from_dict

    return runner.run(dataclasses.replace(config, scenario=scenario_from_dict(scenario)))


def test_motion_during_a_dropout_is_accounted_for(monkeypatch):
    """The NUIO holds through a dropout; flow_ftc adds the motion of the applied command."""
    accounted = _dropout_run().metrics
    from ehra_ros.model.controllers import FlowFtc

    monkeypatch.setattr(FlowFtc, 'missed_sample', lambda self, command: None)
    ignored = _dropout_run().metrics
    assert accounted.l2_error_deg < 0.03
    assert ignored.l2_error_deg > 3 * accounted.l2_error_deg  # the NUIO's offset would stay for good


def _run_case3(controller: str, angle_nan: bool, duration_s: float = 8.0):
    from ehra_ros.model.scenario import SensorNanSpec

    config = load_rig_config('case3', controller)
    scenario = dataclasses.replace(config.scenario, duration_s=duration_s, sensor_nan=SensorNanSpec(
        onset_s=5.0, duration_s=1.0, channel='angle') if angle_nan else None)
    return runner.run(dataclasses.replace(config, scenario=scenario))


def test_an_angle_read_out_failure_does_not_reach_flow_ftc():
    """1 s of NaN angle read-outs after the sensor fault was flagged: the NUIO's x_hat_1 goes on
    (it never reads the angle), so flow_ftc tracks as without the failure; the paper's ABTSMC,
    which reads it, holds 20 ms and then centres the valve."""
    clean, failed = _run_case3('flow_ftc', False), _run_case3('flow_ftc', True)
    window = (failed.trace['time_s'] >= 5.0) & (failed.trace['time_s'] < 6.0)
    assert np.isnan(failed.trace['measured_angle_rad'][window]).all()
    assert np.all(failed.trace['command_V'][window] != 0.0)
    assert failed.metrics.l2_error_deg == pytest.approx(clean.metrics.l2_error_deg, rel=1e-6)
    assert failed.metrics.l2_error_deg < 0.001
    paper = _run_case3('abtsmc', True)
    centred = window & (failed.trace['time_s'] >= 5.02 + 1e-9)
    assert np.all(paper.trace['command_V'][centred] == 0.0)
    assert paper.metrics.l2_error_deg > 1.8 * _run_case3('abtsmc', False).metrics.l2_error_deg   # docs/flow_ftc.md
