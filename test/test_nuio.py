"""NUIO design (eqs 10-22) and the run-time observer with its detector (eqs 13, 14, 23)."""
import dataclasses
import math
import os

import numpy as np
import pytest

from ehra_ros.model import nuio_design
from ehra_ros.model.config import load_rig_config
from ehra_ros.model.nuio_design import (C_MATRIX, F_MATRIX, PAPER_L, PAPER_Q, NuioDesign, NuioDesignParameters,
                                        ObserverDesignError, cached_design, decoupling_matrices, design_nuio,
                                        paper_lmi_status)
from ehra_ros.model.observer import FdiParameters, Nuio
from ehra_ros.model.parameters import DEG, ConfigError, PlantParameters
from ehra_ros.model.plant import SensorSample
from ehra_ros.sim.runner import run
from ehra_ros.model.scenario import scenario_from_dict
from helpers import closed_form_sensor_fault  # noqa: E402

NUIO_CONTROLLERS = ('pidc', 'tsmc', 'abtsmc')
PERIOD = 1e-3


@pytest.fixture(scope='module')
def design():
    return design_nuio(NuioDesignParameters())


@pytest.fixture(scope='module')
def case1(paper_runs):
    return {c: paper_runs[(1, c)] for c in ('pid',) + NUIO_CONTROLLERS}


@pytest.fixture(scope='module')
def no_fault_runs():
    base = load_rig_config('case1')
    quiet = scenario_from_dict({'name': 'no_fault', 'duration_s': 20.0,
                                'reference': {'amplitude_deg': 10.0, 'frequency_hz': 1.0 / (2.0 * math.pi)}})
    return {c: run(dataclasses.replace(base, scenario=quiet, controller=dataclasses.replace(
        base.controller, controller_type=c))) for c in ('tsmc', 'abtsmc')}


# --- decoupling (eqs 15-20) ---------------------------------------------------------------------

def test_rank_condition_18_holds_for_the_ehra(design):
    assert np.linalg.matrix_rank(C_MATRIX @ F_MATRIX) == np.linalg.matrix_rank(F_MATRIX) == 3
    assert design.report['rank_CF'] == design.report['rank_F'] == 3


def test_rank_condition_failure_is_reported():
    # Without the sensor fault in y1 (C without its 4th column entry), zeta is invisible: rank 2 < 3.
    c_blind = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]])
    with pytest.raises(ObserverDesignError, match=r'rank condition \(18\) fails') as err:
        decoupling_matrices(F_MATRIX, c_blind)
    assert 'rank(CF) = 2' in str(err.value) and 'rank(F) = 3' in str(err.value)
    with pytest.raises(ObserverDesignError, match='rank condition'):
        design_nuio(F=F_MATRIX, C=c_blind, check_paper_lmi=False)


def test_decoupling_matrices(design):
    n1, n2, n, m = decoupling_matrices()
    assert np.abs(m @ F_MATRIX).max() < 1e-12            # eq 17: unknown inputs decoupled
    assert np.abs(n2).max() < 1e-12                      # N2 = 0, J_N drops out
    assert np.allclose(n, n1) and np.allclose(m, np.eye(4) - n @ C_MATRIX)
    # M passes only xi_1 = x2 (into x1, and its negative into x4).
    expected_m = np.zeros((4, 4))
    expected_m[0, 0], expected_m[3, 0] = 1.0, -1.0
    assert np.allclose(m, expected_m, atol=1e-12)
    assert np.abs(C_MATRIX @ m).max() < 1e-12            # C M = 0: the output error is linear
    for name in ('F', 'C', 'N1', 'N2', 'N', 'M'):
        assert np.allclose(getattr(design, name), {'F': F_MATRIX, 'C': C_MATRIX, 'N1': n1, 'N2': n2, 'N': n,
                                                    'M': m}[name], atol=1e-12)


# --- the paper's LMI and ours -------------------------------------------------------------------

def test_paper_lmi_is_infeasible(design):
    assert design.report['paper_lmi']['status'] in ('infeasible', 'infeasible_inaccurate')
    # The same holds for a much smaller kappa: the obstruction is structural, not quantitative.
    status = paper_lmi_status(design.M, C_MATRIX, kappa=1e-3, margin=1e-6)['status']
    assert status in ('infeasible', 'infeasible_inaccurate')


def test_certificate_of_infeasibility_holds_numerically(design):
    """v in null(C): v^T (-Q L C - (L C)^T Q + kappa Q M M^T Q + kappa I) v >= kappa |v|^2 > 0 for any Q, L,
    so the LMI (21) (which needs it < 0) has no solution."""
    v = np.linalg.svd(C_MATRIX)[2][-1]
    assert np.abs(C_MATRIX @ v).max() < 1e-12
    assert np.allclose(np.abs(v), np.array([1, 0, 0, 1]) / math.sqrt(2)) and v[0] * v[3] < 0
    assert np.allclose(np.abs(design.report['paper_lmi']['null_vector_of_C']), np.abs(v))
    rng = np.random.default_rng(1)
    kappa = 1.0
    m = design.M
    for _ in range(200):
        a = rng.normal(size=(4, 4)) * rng.uniform(0.1, 100)
        q = a @ a.T + 1e-3 * np.eye(4)
        gain = rng.normal(size=(4, 3)) * rng.uniform(0.1, 100)
        lc = gain @ C_MATRIX
        lmi = -q @ lc - lc.T @ q + kappa * q @ m @ m.T @ q + kappa * np.eye(4)
        assert v @ lmi @ v >= kappa * (v @ v) * (1 - 1e-9)
        assert np.linalg.eigvalsh(0.5 * (lmi + lmi.T)).max() > 0    # hence never negative definite


def test_output_error_lmi_solution_is_certified(design):
    p, c = design.P, design.C
    k = c @ design.L
    mu = NuioDesignParameters().output_error_decay_rate_per_s
    assert np.allclose(p, p.T)
    assert np.linalg.eigvalsh(p).min() > 0.999            # P >= I
    decay = p @ k + k.T @ p - 2.0 * mu * p
    assert np.linalg.eigvalsh(0.5 * (decay + decay.T)).min() > 0.0
    # The guaranteed rate is visible in the poles of y~' = -K y~.
    poles = np.linalg.eigvals(-k)
    assert np.all(poles.real <= -mu)
    assert design.report['output_error_lmi']['status'] in ('optimal', 'optimal_inaccurate')


def test_our_gain_equals_the_paper_gain_and_is_c_pinv_mu(design):
    # docs/modelling.md: to 1e-6, the paper's printed digits
    assert np.abs(design.L - PAPER_L).max() < 1e-6
    c_pinv = C_MATRIX.T @ np.linalg.inv(C_MATRIX @ C_MATRIX.T)
    mu = NuioDesignParameters().output_error_decay_rate_per_s
    assert np.abs(design.L - mu * c_pinv).max() < 1e-6
    assert design.report['paper_comparison']['max_abs_L_difference'] < 1e-6
    # The x1 and x4 rows split the angle innovation equally (C^+ of y1 = x1 + x4).
    assert design.L[0, 0] == pytest.approx(design.L[3, 0], abs=1e-9)


def test_paper_q_is_not_positive_definite(design):
    eigs = np.linalg.eigvalsh(PAPER_Q)
    assert eigs.min() < 0.0
    assert eigs.min() == pytest.approx(17.0351 - 17.0876, abs=1e-9)   # the [1,0,0,-1] direction
    assert design.report['paper_comparison']['paper_Q_positive_definite'] is False


def test_design_json_round_trip(design):
    back = NuioDesign.from_json(design.to_json())
    for name in ('F', 'C', 'N1', 'N2', 'N', 'M', 'L', 'P'):
        assert np.array_equal(getattr(back, name), getattr(design, name))
    assert back.report == design.report


def test_cached_design_is_solved_once_then_read(tmp_path, monkeypatch, design):
    monkeypatch.setenv('EHRA_CACHE_DIR', str(tmp_path))
    calls = []

    def counting_design(params):
        calls.append(params)
        return design

    monkeypatch.setattr(nuio_design, 'design_nuio', counting_design)
    first = cached_design(NuioDesignParameters())
    files = list(tmp_path.glob('nuio_design_*.json'))
    assert len(calls) == 1 and len(files) == 1
    assert not list(tmp_path.glob('*.tmp*'))             # the atomic write left no temporary file
    mtime = os.stat(files[0]).st_mtime_ns

    def must_not_solve(params):
        raise AssertionError('cached_design re-solved although the cache file exists')

    monkeypatch.setattr(nuio_design, 'design_nuio', must_not_solve)
    second = cached_design(NuioDesignParameters())
    assert os.stat(files[0]).st_mtime_ns == mtime
    assert np.array_equal(second.L, first.L) and np.array_equal(second.M, design.M)
    # Different parameters: a different cache entry (and a solve).
    monkeypatch.setattr(nuio_design, 'design_nuio', counting_design)
    cached_design(NuioDesignParameters(output_error_decay_rate_per_s=2.0))
    assert len(calls) == 2 and len(list(tmp_path.glob('nuio_design_*.json'))) == 2
    # A damaged entry is re-solved instead of crashing.
    files[0].write_text('{not json')
    cached_design(NuioDesignParameters())
    assert len(calls) == 3
    assert NuioDesign.from_json(files[0].read_text()).L.shape == (4, 3)


# --- run-time observer ---------------------------------------------------------------------------

@pytest.mark.parametrize('controller', ['tsmc', 'abtsmc'])
def test_without_fault_the_estimated_angle_tracks_the_true_angle(no_fault_runs, controller):
    trace = no_fault_runs[controller].trace
    error = (trace['estimated_angle_rad'] - trace['true_angle_rad']) / DEG
    # The forward-Euler dead reckoning lags by T/2 (q_dot - q_dot(0)): ~0.01 deg at the start-up
    # transient's 0.35 rad/s (ABTSMC), 0.002 deg in the steady tracking.
    velocity = trace['true_velocity_rad_s']
    assert np.abs(error).max() < 1.05 * 0.5 * PERIOD * np.abs(velocity - velocity[0]).max() / DEG + 1e-4
    assert np.abs(error).max() < 0.011
    assert not trace['fault_flag'].any()
    assert np.abs(trace['fault_estimate_rad']).max() / DEG < 0.011   # = the angle error (x_hat_1 + x_hat_4 = y1)


@pytest.mark.parametrize('controller', ['tsmc', 'abtsmc'])
def test_the_estimated_angle_is_the_dead_reckoned_velocity(case1, controller):
    """x_hat_1 = y1(0) + T sum_{j<k} y2_j (forward Euler, module doc of observer.py): its error is the
    left Riemann-sum error -T/2 (q_dot(t) - q_dot(0)) + O(T^2), through the sensor fault too."""
    trace = case1[controller].trace
    velocity = trace['true_velocity_rad_s']
    error = trace['estimated_angle_rad'] - trace['true_angle_rad']
    assert np.abs(error + 0.5 * PERIOD * (velocity - velocity[0])).max() / DEG < 1e-3
    # x_hat_1 + x_hat_4 = y1 exactly (output error stays zero): fault error = -angle error.
    fault_error = trace['fault_estimate_rad'] - trace['true_sensor_fault_rad']
    assert np.abs(fault_error + error).max() < 1e-12


@pytest.mark.parametrize('controller', ('pid',) + NUIO_CONTROLLERS)
def test_detection_time_in_case_1(case1, controller):
    metrics = case1[controller].metrics
    assert 4.0 < metrics.detection_time_s < 5.0
    assert metrics.false_alarms_before_onset == 0
    # Detection happens when the TRUE fault crosses chi = 5 deg (the estimate is that good).
    spec = case1[controller].config.scenario.sensor_fault
    t = case1[controller].trace['time_s']
    crossing = t[np.argmax(closed_form_sensor_fault(spec, t) >= 5.0 * DEG)]
    assert abs(metrics.detection_time_s - crossing) < 0.01
    flag = case1[controller].trace['fault_flag']
    assert not flag[t < metrics.detection_time_s].any() and flag[t >= metrics.detection_time_s + 0.1].all()


@pytest.mark.parametrize('controller, limit', [
    ('tsmc', 0.05), ('abtsmc', 0.05),
    # PID/PIDC at T = 1 ms ring at ~50 Hz with |q_dot| up to ~2.7 rad/s; the forward-Euler dead
    # reckoning then errs by ~T/2 |q_dot| = 0.08 deg (see the report), so 0.05 deg is not met.
    ('pid', 0.1), ('pidc', 0.1)])
def test_fault_estimate_rmse_after_onset(case1, controller, limit):
    rmse = case1[controller].metrics.fault_estimate_rmse_deg
    assert rmse is not None and 0.0 < rmse < limit


def _observer(design):
    return Nuio(design, FdiParameters(), PlantParameters(), PERIOD)


def test_nan_velocity_holds_the_outputs(design):
    """The z update reads the velocity: without it everything is held, z frozen."""
    observer = _observer(design)
    outputs = [observer.update(SensorSample(k * PERIOD, 0.01 * k * PERIOD, 0.01, 5.1e6, 4.9e6)) for k in range(50)]
    last = outputs[-1]
    assert last.sensor_valid and math.isfinite(last.estimated_angle_rad)
    assert observer.z_channels == {1}  # the velocity channel alone, with the paper's C and our design
    for _ in range(3):
        held = observer.update(SensorSample(0.05, 0.0005, math.nan, 5.1e6, 4.9e6))
        assert held.sensor_valid is False
        assert held.time_s == 0.05
        assert held[1:5] == last[1:5]                     # estimates, flag and selected angle held
        assert math.isfinite(held.fault_estimate_rad)
    resumed = observer.update(SensorSample(0.05, 0.0005, 0.01, 5.1e6, 4.9e6))
    assert resumed.sensor_valid and math.isfinite(resumed.fault_estimate_rad)
    assert resumed.estimated_angle_rad == pytest.approx(last.estimated_angle_rad + PERIOD * 0.01, abs=1e-15)


@pytest.mark.parametrize('field', ['angle_rad', 'chamber_1_pressure_Pa', 'chamber_2_pressure_Pa'])
def test_nan_angle_or_pressure_keeps_the_dead_reckoned_angle(design, field):
    """x_hat_1 does not read the angle or the pressures: it goes on through their NaN read-outs, with
    no offset afterwards.  f_s_hat = z4 + y1 needs the angle only: held on an angle NaN (and the flag
    with it), live on a pressure NaN."""
    reference, observer = _observer(design), _observer(design)
    window = range(50, 55)
    before = None
    for k in range(70):
        sample = SensorSample(k * PERIOD, 0.01 * k * PERIOD + (0.2 if k >= 20 else 0.0), 0.01, 5.1e6, 4.9e6)
        expected = reference.update(sample)
        got = observer.update(sample._replace(**{field: math.nan}) if k in window else sample)
        assert got.estimated_angle_rad == pytest.approx(expected.estimated_angle_rad, abs=1e-15)
        if k not in window:
            assert got.sensor_valid and got.fault_estimate_rad == pytest.approx(expected.fault_estimate_rad, abs=1e-12)
            before = got
            continue
        assert got.sensor_valid is False
        if field == 'angle_rad':
            assert got.fault_estimate_rad == before.fault_estimate_rad
            assert got.fault_detected is before.fault_detected is True   # a 0.2 rad offset since k = 20
            assert got.selected_angle_rad == got.estimated_angle_rad     # eq 23 with the held flag
        else:
            assert got.fault_estimate_rad == pytest.approx(expected.fault_estimate_rad, abs=1e-12)
            assert got.selected_angle_rad == got.estimated_angle_rad


def test_nan_angle_before_detection_leaves_no_selected_angle(design):
    observer = _observer(design)
    for k in range(5):
        observer.update(SensorSample(k * PERIOD, 0.0, 0.0, 5e6, 5e6))
    out = observer.update(SensorSample(5 * PERIOD, math.nan, 0.0, 5e6, 5e6))
    assert not out.fault_detected and math.isnan(out.selected_angle_rad)   # eq 23 would pick the sensor
    assert out.estimated_angle_rad == 0.0


def test_nan_before_the_first_valid_sample(design):
    first = _observer(design).update(SensorSample(0.0, math.nan, 0.0, 5e6, 5e6))
    assert first.sensor_valid is False and first.fault_detected is False
    assert first.fault_estimate_rad == 0.0


def test_detector_switches_to_the_estimate_at_the_threshold(design):
    """With a frozen true angle, a measured offset appears entirely as f_s_hat; eq 23 switches at chi."""
    observer = _observer(design)
    observer.update(SensorSample(0.0, 0.0, 0.0, 5e6, 5e6))
    below = observer.update(SensorSample(PERIOD, 4.9 * DEG, 0.0, 5e6, 5e6))
    assert below.fault_estimate_rad == pytest.approx(4.9 * DEG, abs=1e-12)
    assert not below.fault_detected and below.selected_angle_rad == 4.9 * DEG
    above = observer.update(SensorSample(2 * PERIOD, 5.0 * DEG, 0.0, 5e6, 5e6))
    assert above.fault_detected
    assert above.selected_angle_rad == above.estimated_angle_rad == pytest.approx(0.0, abs=1e-12)


def _flag_sequence(design, policy, readings_deg):
    """Flags of an observer fed a frozen true angle and these angle readings (f_s_hat = reading)."""
    observer = Nuio(design, FdiParameters(flag_policy=policy), PlantParameters(), PERIOD)
    observer.update(SensorSample(0.0, 0.0, 0.0, 5e6, 5e6))
    flags = [observer.update(SensorSample((k + 1) * PERIOD, r * DEG, 0.0, 5e6, 5e6)).fault_detected
             for k, r in enumerate(readings_deg)]
    return flags, observer


@pytest.mark.parametrize('policy, expected, rises', [
    ('literal', [False, True, False, True, False, False, True], 3),
    ('latched', [False, True, True, True, True, True, True], 1),
    ('hysteresis', [False, True, True, True, False, False, True], 2),
])
def test_flag_policies(design, policy, expected, rises):
    """chi = 5 deg, clear level 2.5 deg: |f_s_hat| 4.9, 5, 4, 6, 2, 3, 5 deg."""
    flags, observer = _flag_sequence(design, policy, [4.9, 5.0, 4.0, 6.0, 2.0, 3.0, 5.0])
    assert flags == expected
    assert observer.flag_rises == rises


def test_latched_flag_clears_only_on_reset(design):
    flags, observer = _flag_sequence(design, 'latched', [6.0, 0.0])
    assert flags == [True, True]
    observer.reset_flag()
    after = observer.update(SensorSample(3 * PERIOD, 0.0, 0.0, 5e6, 5e6))
    assert not after.fault_detected and after.selected_angle_rad == 0.0


def test_flag_policy_parameters_are_checked():
    with pytest.raises(ConfigError, match='flag_policy'):
        FdiParameters(flag_policy='sticky')
    with pytest.raises(ConfigError, match='clear_threshold_deg'):
        FdiParameters(clear_threshold_deg=6.0)
