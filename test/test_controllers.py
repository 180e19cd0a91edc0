"""Controllers (eqs 24-44, PID baselines): information boundary, validation, eq 44, projection."""
import dataclasses
import inspect
import math

import numpy as np
import pytest

from ehra_ros.sim import runner
from ehra_ros.model.config import controller_config_from, load_rig_config
from ehra_ros.model.controllers import (CONTROLLER_TYPES, BacksteppingParameters, BacksteppingTsmc,
                                        ControllerConfig, Pid, PidParameters, make_controller)
from ehra_ros.model.faults import FaultInjector, InjectorOutput, TrueFaults
from ehra_ros.model.observer import FdiOutput
from ehra_ros.model.parameters import DEG, ConfigError, PlantParameters
from ehra_ros.model.plant import SensorSample
from ehra_ros.model.scenario import SensorNanSpec

PERIOD = 1e-3
SATURATION = PlantParameters().valve_saturation_V


@pytest.fixture(scope='module')
def case1(paper_runs):
    # The paper table's runs, and case 1 of the controllers outside it (isolating_ftc).
    return {c: paper_runs[(1, c)] if (1, c) in paper_runs else runner.run_case('case1', c) for c in CONTROLLER_TYPES}


@pytest.fixture(scope='module')
def case3_abtsmc(paper_runs):
    return paper_runs[(3, 'abtsmc')]


def short_config(scenario='case1', controller='abtsmc', duration=5.0):
    config = load_rig_config(scenario, controller)
    return dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration))


def fdi_for(sample, detected=False, estimate=None):
    estimate = sample.angle_rad if estimate is None else estimate
    return FdiOutput(sample.time_s, estimate, 0.0, detected, estimate if detected else sample.angle_rad, True)


# --- information boundary -----------------------------------------------------------------------

@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_compute_sees_only_measured_fdi_and_reference(kind):
    controller = make_controller(ControllerConfig(controller_type=kind), PERIOD)
    assert list(inspect.signature(controller.compute).parameters) == ['sample', 'fdi', 'reference']
    sample = SensorSample(0.0, 0.01, 0.0, 5.05e6, 5.05e6)
    u = controller.compute(sample, fdi_for(sample), (0.0, 10.0 * DEG, 0.0, -10.0 * DEG))
    assert math.isfinite(u) and abs(u) <= SATURATION
    assert u != 0.0


class Spy:
    """Wraps a controller and records every argument it is given."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []

    def compute(self, sample, fdi, reference):
        self.calls.append((sample, fdi, reference))
        return self.inner.compute(sample, fdi, reference)

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.mark.parametrize('kind', ['pid', 'abtsmc'])
def test_runner_feeds_the_controller_the_faulty_measurement(monkeypatch, kind):
    spies = []
    real_make = runner.make_controller

    def make_spy(config, period):
        spies.append(Spy(real_make(config, period)))
        return spies[-1]

    monkeypatch.setattr(runner, 'make_controller', make_spy)
    result = runner.run(short_config('case1', kind, 5.0))
    (spy,) = spies
    trace = result.trace
    assert len(spy.calls) == len(trace['time_s'])
    for k, (sample, fdi, reference) in enumerate(spy.calls):
        assert type(sample) is SensorSample and type(fdi) is FdiOutput and len(reference) == 4
        assert sample.time_s == trace['time_s'][k]
        assert sample.angle_rad == trace['true_angle_rad'][k] + trace['true_sensor_fault_rad'][k]
        assert sample.velocity_rad_s == trace['true_velocity_rad_s'][k]
    after = trace['time_s'] >= 4.5
    offset = np.array([s.angle_rad for s, _, _ in spy.calls])[after] - trace['true_angle_rad'][after]
    assert np.all(offset > 2.0 * DEG)                     # the controller really got the faulty angle


def test_commands_do_not_depend_on_the_true_fault_record(monkeypatch):
    """Poison the injector's ground truth: the commands (and the plant) must not change."""
    reference = runner.run(short_config('case3', 'abtsmc', 9.0)).trace
    real_step = FaultInjector.step

    def poisoned(self, raw):
        out = real_step(self, raw)
        return InjectorOutput(out.measured, out.actuator, TrueFaults(out.truth.time_s, math.nan, math.nan, math.nan))

    monkeypatch.setattr(FaultInjector, 'step', poisoned)
    poisoned_trace = runner.run(short_config('case3', 'abtsmc', 9.0)).trace
    assert np.isnan(poisoned_trace['true_sensor_fault_rad']).all()
    for name in ('command_V', 'true_angle_rad', 'estimated_angle_rad', 'leakage_estimate_rad_s3'):
        assert np.array_equal(poisoned_trace[name], reference[name])


# --- configuration and validation ---------------------------------------------------------------

def test_unknown_controller_type_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown controller_type 'lqr'") as err:
        make_controller(ControllerConfig(controller_type='lqr'), PERIOD)
    for kind in CONTROLLER_TYPES:
        assert kind in str(err.value)
    with pytest.raises(ConfigError, match='controller_type'):
        runner.Rig(load_rig_config('case1', 'ABTSMC'))


@pytest.mark.parametrize('cls, name, value', [
    (BacksteppingParameters, 'surface_exponent', 1.2),
    (BacksteppingParameters, 'surface_exponent', 0.5),      # (1/2, 1) is open at 1/2
    (BacksteppingParameters, 'reaching_exponent', 1.5),
    (BacksteppingParameters, 'position_error_gain_per_s', -15.0),
    (BacksteppingParameters, 'velocity_error_gain_per_s', 0.0),
    (BacksteppingParameters, 'singularity_band_rad_s', 0.0),
    (BacksteppingParameters, 'rbf_learning_rate', math.nan),
    (PidParameters, 'proportional_gain_V_rad', -50.0),
    (PidParameters, 'derivative_gain_V_s_rad', math.inf),
])
def test_out_of_range_gain_names_the_parameter(cls, name, value):
    with pytest.raises(ConfigError, match=name):
        cls(**{name: value})


def test_out_of_range_gain_in_a_parameter_file_names_the_parameter():
    with pytest.raises(ConfigError, match='surface_exponent'):
        controller_config_from({'controller_type': 'abtsmc', 'backstepping.surface_exponent': 1.2},
                               'controller.yaml')
    with pytest.raises(ConfigError, match='proportional_gain_V_rad') as err:
        controller_config_from({'pid.proportional_gain_V_rad': 'fifty'}, 'controller.yaml')
    assert 'controller.yaml' in str(err.value)              # type errors do name the file
    with pytest.raises(ConfigError, match='rbf_centres_deg'):
        BacksteppingParameters(rbf_centres_deg=())


def test_out_of_range_gain_in_a_parameter_file_names_the_file():
    with pytest.raises(ConfigError, match='surface_exponent') as err:
        controller_config_from({'controller_type': 'abtsmc', 'backstepping.surface_exponent': 1.2},
                               'controller.yaml')
    assert 'controller.yaml' in str(err.value)


# --- eq 44 and the projection law ---------------------------------------------------------------

def test_surface_term_is_odd_and_c1_at_the_singularity_band():
    gains = BacksteppingParameters()
    controller = BacksteppingTsmc(gains, PlantParameters(), PERIOD, adaptive=True)
    band, lam, alpha = gains.singularity_band_rad_s, gains.surface_gain, gains.surface_exponent
    eps = band * 1e-9
    for z in (band, -band):
        inside, outside = controller.surface_term(z - math.copysign(eps, z)), controller.surface_term(
            z + math.copysign(eps, z))
        assert inside[0] == pytest.approx(outside[0], rel=1e-7)          # continuous value
        assert inside[1] == pytest.approx(outside[1], rel=1e-7)          # continuous slope
        assert outside[0] == pytest.approx(lam * band ** alpha * math.copysign(1.0, z), rel=1e-7)
        assert outside[1] == pytest.approx(lam * alpha * band ** (alpha - 1.0), rel=1e-7)
    assert controller.surface_term(0.0) == (0.0, pytest.approx(lam * (2.0 - alpha) * band ** (alpha - 1.0)))
    for z in np.linspace(-5 * band, 5 * band, 101):
        value, slope = controller.surface_term(z)
        assert controller.surface_term(-z)[0] == -value
        assert slope > 0.0 and math.isfinite(slope)                      # no 1/|z|^(1-alpha) singularity
        h = band * 1e-6
        numeric = (controller.surface_term(z + h)[0] - controller.surface_term(z - h)[0]) / (2 * h)
        assert slope == pytest.approx(numeric, rel=1e-4)
    # Outside the band it is Lambda |z|^alpha sign(z) (eq 43).
    assert controller.surface_term(0.3)[0] == pytest.approx(lam * 0.3 ** alpha)


def test_projection_keeps_the_leakage_estimate_bounded():
    model = PlantParameters()
    gains = BacksteppingParameters()
    controller = BacksteppingTsmc(gains, model, PERIOD, adaptive=True)
    # Eq 40 bound from eq 9 at the operating load pressure: Ct_max beta A / J (1/V01 + 1/V02) sqrt(P_L,max).
    bound = (gains.max_leakage_coefficient * model.bulk_modulus_Pa * model.displacement_m3_rad
             / model.inertia_kg_m2 * (2.0 / 1.2e-4) * math.sqrt(gains.max_load_pressure_Pa))
    assert controller.leakage_bound == pytest.approx(bound, rel=1e-12)
    assert controller.leakage_bound == pytest.approx(1631.7, abs=0.1)
    # The paper's literal bound (|P_L| <= Ps - Pr) stays reachable.
    literal = BacksteppingTsmc(dataclasses.replace(gains, max_load_pressure_Pa=9.9e6), model, PERIOD, adaptive=True)
    assert literal.leakage_bound == pytest.approx(bound * math.sqrt(9.9e6 / 2.0e5), rel=1e-12)
    # A persistent large tracking error drives s hard one way: the estimate saturates at the bound.
    for sign in (1.0, -1.0):
        for k in range(3000):
            sample = SensorSample(k * PERIOD, -sign * 0.3, 0.0, 5.05e6, 5.05e6)
            controller.compute(sample, fdi_for(sample), (0.0, 0.0, 0.0, 0.0))
            assert abs(controller.leakage_estimate) <= controller.leakage_bound
        assert abs(controller.leakage_estimate) == controller.leakage_bound
    tsmc = BacksteppingTsmc(gains, model, PERIOD, adaptive=False)
    sample = SensorSample(0.0, 0.3, 0.0, 5.05e6, 5.05e6)
    tsmc.compute(sample, fdi_for(sample), (0.0, 0.0, 0.0, 0.0))
    assert tsmc.leakage_estimate == 0.0 and list(tsmc.weights) == [0.0] * 25   # TSMC adapts nothing (5 x 5 grid)


def test_projection_holds_in_case_3(case3_abtsmc):
    estimate = case3_abtsmc.trace['leakage_estimate_rad_s3']
    bound = BacksteppingTsmc(BacksteppingParameters(), PlantParameters(), PERIOD, True).leakage_bound
    assert np.abs(estimate).max() <= bound
    assert np.abs(estimate).max() > 0.0
    assert np.abs(case3_abtsmc.trace['command_V']).max() <= SATURATION


# --- command behaviour in the runs --------------------------------------------------------------

def test_pidc_derivative_kick_at_detection_only_with_the_error_difference(case1):
    # Default: de/dt from the velocity sensor, which does not see the jump of x_bar_1.
    assert case1['pidc'].metrics.max_abs_command_V < SATURATION
    config = short_config('case1', 'pidc', 5.0)
    config = dataclasses.replace(config, controller=dataclasses.replace(
        config.controller, pid=dataclasses.replace(config.controller.pid, derivative_source='error_difference')))
    result = runner.run(config)
    trace, metrics = result.trace, result.metrics
    t, u = trace['time_s'], trace['command_V']
    detection = metrics.detection_time_s
    # x_bar_1 jumps by ~f_s = 5 deg at detection; kd * 5 deg / T = 113 V >> u_max: a saturated pulse.
    near = np.abs(t - detection) <= 0.002
    assert np.abs(u[near]).max() == SATURATION
    assert np.abs(u[t < detection - 0.01]).max() < SATURATION    # nothing like it before
    assert metrics.max_abs_command_V == SATURATION
    # PID without the observer never switches, so no pulse.
    assert case1['pid'].metrics.max_abs_command_V < SATURATION


@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_command_always_within_saturation(case1, kind):
    u = case1[kind].trace['command_V']
    assert np.isfinite(u).all() and np.abs(u).max() <= SATURATION


def test_pid_law_with_the_velocity_derivative():
    gains = PidParameters()
    assert gains.derivative_source == 'velocity'
    pid = Pid(gains, PlantParameters(), PERIOD, use_observer=False)
    s0 = SensorSample(0.0, 0.002, 0.05, 5e6, 5e6)
    u0 = pid.compute(s0, fdi_for(s0), (0.01, 0.2, 0, 0))
    assert u0 == pytest.approx(gains.proportional_gain_V_rad * 0.008 + gains.integral_gain_V_rad_s * PERIOD * 0.008
                               + gains.derivative_gain_V_s_rad * (0.2 - 0.05))
    with pytest.raises(ConfigError, match='derivative_source'):
        PidParameters(derivative_source='backward')


def test_pid_law():
    gains = PidParameters(derivative_source='error_difference')
    pid = Pid(gains, PlantParameters(), PERIOD, use_observer=False)
    s0 = SensorSample(0.0, 0.0, 0.0, 5e6, 5e6)
    u0 = pid.compute(s0, fdi_for(s0, detected=True, estimate=1.0), (0.01, 0, 0, 0))
    assert u0 == pytest.approx(gains.proportional_gain_V_rad * 0.01 + gains.integral_gain_V_rad_s * PERIOD * 0.01)
    s1 = SensorSample(PERIOD, 0.001, 0.0, 5e6, 5e6)
    u1 = pid.compute(s1, fdi_for(s1), (0.01, 0, 0, 0))
    assert u1 == pytest.approx(gains.proportional_gain_V_rad * 0.009 + gains.integral_gain_V_rad_s * PERIOD * 0.019
                               + gains.derivative_gain_V_s_rad * (-0.001 / PERIOD))
    pidc = Pid(gains, PlantParameters(), PERIOD, use_observer=True)
    assert pidc.compute(s0, fdi_for(s0, detected=True, estimate=0.01), (0.01, 0, 0, 0)) == 0.0


@pytest.mark.parametrize('kind, channel', [('abtsmc', 'velocity'), ('pid', 'angle')])
def test_sensor_nan_scenario_runs_through(kind, channel):
    config = short_config('case1', kind, 5.2)
    config = dataclasses.replace(config, scenario=dataclasses.replace(
        config.scenario, sensor_nan=SensorNanSpec(onset_s=5.0, duration_s=0.05, channel=channel)))
    trace = runner.run(config).trace
    assert np.isfinite(trace['command_V']).all()
    # the last good command is held for invalid_input_hold_s (20 ms), then the valve is centred
    t, u = trace['time_s'], trace['command_V']
    window = (t >= 5.0) & (t < 5.05)
    held = window & (t < 5.0 + config.controller.invalid_input_hold_s - 1e-9)
    last_good = u[np.searchsorted(t, 5.0) - 1]
    assert np.all(u[held] == last_good)
    assert np.all(u[window & (t >= 5.0 + config.controller.invalid_input_hold_s + 1e-9)] == 0.0)
