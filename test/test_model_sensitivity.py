"""The backstepping controllers under controller-model error: the two evaluations of the virtual
control's derivative (BacksteppingParameters.virtual_control_derivative), the over-estimated
corners, and the one-parameter-at-a-time sensitivity study (sim.sensitivity, `ehra sensitivity`)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ehra_ros.model.config import literal_paper_choices, load_rig_config
from ehra_ros.model.controllers import BacksteppingTsmc, backstepping_law
from ehra_ros.model.nuio_design import cached_design
from ehra_ros.model.observer import FdiOutput
from ehra_ros.model.parameters import ConfigError
from ehra_ros.model.plant import SensorSample
from ehra_ros.sim import robustness, sensitivity
from ehra_ros.sim.runner import run
from ehra_ros.sim.sweep.scenarios import NO_SENSOR_FAULT, SweepScenario
from ehra_ros.sim.sweep.vectorised import run_lanes

PERIOD_S = 1e-3
OVER_ESTIMATED_CORNERS = ('all +20%', 'J- B+ beta- k_t+ C0-')


def _abtsmc(form: str) -> BacksteppingTsmc:
    config = load_rig_config('case1', 'abtsmc')
    gains = dataclasses.replace(config.controller.backstepping, virtual_control_derivative=form)
    return BacksteppingTsmc(gains, config.controller.model, PERIOD_S, adaptive=True)


def _law_inputs():
    sample = SensorSample(0.5, 0.03, 0.02, 5.3e6, 4.9e6)
    return (sample.angle_rad, sample.velocity_rad_s, sample.chamber_1_pressure_Pa, sample.chamber_2_pressure_Pa,
            (0.031, 0.018, -0.05, -0.02))


def test_the_default_leaves_d_hat_out_of_the_virtual_controls_derivative_and_the_literal_form_is_one_setting():
    assert load_rig_config().controller.backstepping.virtual_control_derivative == 'nominal'
    literal = literal_paper_choices(load_rig_config())
    assert literal.controller.backstepping.virtual_control_derivative == 'with_disturbance_estimate'
    with pytest.raises(ConfigError, match='virtual_control_derivative'):
        dataclasses.replace(load_rig_config().controller.backstepping, virtual_control_derivative='paper')


def test_the_two_forms_agree_without_a_disturbance_estimate_and_differ_with_one():
    nominal, literal = _abtsmc('nominal'), _abtsmc('with_disturbance_estimate')
    inputs = _law_inputs()
    # Zero weights: d_hat = 0, so the two models of x2' are the same numbers.
    u_nominal, s_nominal, _, d_hat, _ = backstepping_law(nominal, *inputs)
    u_literal, s_literal, _, _, _ = backstepping_law(literal, *inputs)
    assert d_hat == 0.0 and u_nominal == u_literal and s_nominal == s_literal
    # A learnt estimate: d_hat enters x3d (eq 29) in both, x2' only in the literal form.
    weights = np.linspace(-40.0, 60.0, len(nominal.weights))
    nominal.weights, literal.weights = weights.copy(), weights.copy()
    u_nominal, s_nominal, rates_nominal, d_hat, _ = backstepping_law(nominal, *inputs)
    u_literal, s_literal, rates_literal, d_hat_literal, _ = backstepping_law(literal, *inputs)
    assert d_hat == d_hat_literal and abs(d_hat) > 1.0
    np.testing.assert_array_equal(rates_nominal, rates_literal)     # eq 33 does not see x2'
    assert abs(u_nominal - u_literal) > 1e-3 and s_nominal == s_literal     # s (eq 43) holds no derivative


def test_the_lanes_compute_the_scalar_bits_in_both_forms():
    config = load_rig_config('case1', 'abtsmc')
    from ehra_ros.sim.sweep.vectorised import BacksteppingLanes

    inputs = _law_inputs()
    for form in ('nominal', 'with_disturbance_estimate'):
        scalar = _abtsmc(form)
        scalar.weights = np.linspace(-40.0, 60.0, len(scalar.weights))
        lanes = BacksteppingLanes(scalar.gains, [config.controller.model] * 2, PERIOD_S, adaptive=True)
        lanes.weights[...] = scalar.weights[:, None]
        arrays = [np.full(2, x) for x in inputs[:4]]
        u_lanes = backstepping_law(lanes, *arrays, inputs[4])[0]
        u_scalar = backstepping_law(scalar, *inputs)[0]
        assert u_lanes[0] == u_scalar and u_lanes[1] == u_scalar, form


def _corner_lanes(corners, fractions, cases):
    """One SweepScenario lane per (case, corner, fraction), noise-free, no delay."""
    lanes, keys = [], []
    for case in cases:
        for corner in corners:
            for fraction in fractions:
                conditions = robustness.StudyConditions(fraction=fraction, delay_steps=0, noise_seed=None)
                config = robustness.study_config(case, 'abtsmc', corner, conditions)
                lanes.append(SweepScenario(len(lanes), 0, NO_SENSOR_FAULT if case == robustness.FAULT_FREE
                                           else 'sensor_fault', False, config.scenario, config.controller.model, ()))
                keys.append((case, corner, fraction))
    return lanes, keys, config


@pytest.mark.slow
def test_the_abtsmc_tracks_at_the_over_estimated_corners_where_the_literal_form_runs_away():
    """At the over-estimated corners (5 % and 20 %, case 1 and fault-free, noise-free, no
    delay, 20 s) the ABTSMC's L2 is at most the TSMC's and at most 2 deg; with d_hat in the
    virtual control's derivative it is not."""
    lanes, keys, base = _corner_lanes(OVER_ESTIMATED_CORNERS, (0.05, 0.2), ('case1', robustness.FAULT_FREE))
    design = cached_design(base.nuio_design)
    result = run_lanes(lanes, ('abtsmc', 'tsmc'), base, design)
    l2 = {keys[int(i)]: result.metrics['l2_error_deg'][s] for s, i in enumerate(result.scenario_indices)}
    for key, (abtsmc, tsmc) in l2.items():
        assert abtsmc <= tsmc and abtsmc <= 2.0, (key, abtsmc, tsmc)
    literal = dataclasses.replace(base, controller=dataclasses.replace(
        base.controller, backstepping=dataclasses.replace(base.controller.backstepping,
                                                          virtual_control_derivative='with_disturbance_estimate')))
    result = run_lanes(lanes, ('abtsmc',), literal, design)
    assert max(result.metrics['l2_error_deg'][:, 0]) > 2.0


def test_the_study_runs_every_point_and_its_lanes_are_the_scalar_runs():
    rows = sensitivity.run_study(cases=('case1',), conditions=('ideal', 'realistic'), controllers=('tsmc', 'pidc'),
                                 parameters=('k_t', 'J'), factors=(0.9, 1.0, 1.1), duration_s=1.0, workers=1)
    assert len(rows) == 2 * 2 * 2 * 3
    by_key = {(r.condition, r.controller, r.parameter, r.factor): r for r in rows}
    # The exact model is one lane, shown under every parameter.
    assert by_key[('ideal', 'tsmc', 'k_t', 1.0)].l2_error_deg == by_key[('ideal', 'tsmc', 'J', 1.0)].l2_error_deg
    for (condition, controller, parameter, factor), row in by_key.items():
        config = robustness.study_config('case1', controller, 'nominal', sensitivity.CONDITIONS[condition])
        model = dataclasses.replace(config.controller.model, **{
            sensitivity.FIELD_OF_SYMBOL[parameter]:
                getattr(config.controller.model, sensitivity.FIELD_OF_SYMBOL[parameter]) * factor})
        config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=1.0),
                                     controller=dataclasses.replace(config.controller, model=model))
        scalar = run(config).metrics
        assert row.l2_error_deg == pytest.approx(scalar.l2_error_deg, rel=1e-9, abs=1e-12), (condition, controller,
                                                                                             parameter, factor)
        # Only the TSMC with kt under-estimated runs onto a stop (within the 1 s).
        assert row.end_stop is (controller == 'tsmc' and parameter == 'k_t' and factor < 1.0), row
    # The TSMC's model of k_t moves its L2, the PIDC (no model) does not move at all.
    assert by_key[('ideal', 'tsmc', 'k_t', 0.9)].l2_error_deg != by_key[('ideal', 'tsmc', 'k_t', 1.0)].l2_error_deg
    assert by_key[('ideal', 'pidc', 'k_t', 0.9)].l2_error_deg == by_key[('ideal', 'pidc', 'k_t', 1.0)].l2_error_deg
    table = sensitivity.format_markdown(rows)
    assert 'case1, ideal (no sensor noise, no delay)' in table and '| tsmc | k_t |' in table
    assert table.count('\n| pidc |') == 4


def test_an_under_estimated_k_t_drives_the_backstepping_controllers_onto_a_stop():
    """kt 10 % under: u = demand / g over-cancels the hydraulic stiffness and the vane runs to a
    stop within 2 s; 10 % over it tracks (sluggish)."""
    rows = sensitivity.run_study(cases=('case1',), conditions=('ideal',), controllers=('abtsmc', 'tsmc'),
                                 parameters=('k_t',), factors=(0.9, 1.1), duration_s=2.0, workers=1)
    for row in rows:
        assert row.end_stop is (row.factor < 1.0), row
    assert sensitivity.first_stop_factor(rows, 'case1', 'ideal', 'tsmc', 'k_t') == 0.9
    assert sensitivity.first_stop_factor(rows, 'case1', 'ideal', 'tsmc', 'k_t', below=False) is None
    assert sensitivity.summary_lines(rows) == ['tsmc: stops at k_t x0.9', 'abtsmc: stops at k_t x0.9']


def test_the_summary_names_the_stops_and_the_largest_change_the_other_parameters_make():
    row = sensitivity.SensitivityRow
    rows = [row('case1', 'ideal', 'tsmc', 'k_t', 0.9, 30.0, True), row('case1', 'ideal', 'tsmc', 'k_t', 1.0, 0.5, False),
            row('case1', 'ideal', 'tsmc', 'J', 1.0, 0.5, False), row('case1', 'ideal', 'tsmc', 'J', 1.1, 0.25, False),
            row('case1', 'ideal', 'pid', 'J', 1.0, 8.0, False), row('case1', 'ideal', 'pid', 'J', 1.1, 8.0, False)]
    assert sensitivity.summary_lines(rows) == ['pid: no stop; J change its L2 by at most x1.00 (J)',
                                               'tsmc: stops at k_t x0.9; J change its L2 by at most x2.00 (J)']


def test_the_figure_plots_the_study_rows(tmp_path):
    from ehra_ros.offline.figures import sensitivity_axes, sensitivity_figure

    rows = [sensitivity.SensitivityRow('case1', 'ideal', c, p, f, l2, stop)
            for c, scale in (('tsmc', 1.0), ('abtsmc', 2.0)) for p in ('J', 'k_t')
            for f, l2, stop in ((0.9, 30.0 * scale, True), (1.0, 0.5 * scale, False), (1.1, 0.7 * scale, False))]
    fig, panels = sensitivity_axes(rows)
    assert set(panels) == {('case1', 'ideal', 'J'), ('case1', 'ideal', 'k_t')}
    lines = {line.get_label(): line for line in panels[('case1', 'ideal', 'k_t')].get_lines()
             if not line.get_label().startswith('_')}
    assert set(lines) == {'tsmc', 'abtsmc'}
    np.testing.assert_array_equal(lines['abtsmc'].get_xdata(), [0.9, 1.0, 1.1])
    np.testing.assert_array_equal(lines['abtsmc'].get_ydata(), [60.0, 1.0, 1.4])
    stops = [line for line in panels[('case1', 'ideal', 'k_t')].get_lines() if line.get_label() == '_stop']
    assert sorted(float(line.get_ydata()[0]) for line in stops) == [30.0, 60.0]
    assert panels[('case1', 'ideal', 'J')].get_yscale() == 'log'
    path = sensitivity_figure(rows, tmp_path / 'sensitivity.png')
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_the_cli_refuses_bad_factors_in_one_line(capsys):
    from ehra_ros.cli.main import main

    assert main(['sensitivity', '--factors', '0', '--controllers', 'pid']) == 2
    err = capsys.readouterr().err.strip().split('\n')
    assert len(err) == 1 and '--factors' in err[0]
    assert math.isfinite(sensitivity.FACTORS[0]) and len(sensitivity.FACTORS) >= 9


def _with_gain_adaptation(config, rate=1.0e-6):
    gains = dataclasses.replace(config.controller.backstepping, input_gain_learning_rate=rate)
    return dataclasses.replace(config, controller=dataclasses.replace(config.controller, backstepping=gains))


def test_the_input_gain_adaptation_is_off_by_default_and_changes_nothing_then():
    config = load_rig_config('case1', 'abtsmc')
    assert config.controller.backstepping.input_gain_learning_rate == 0.0
    short = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=0.5))
    off = run(short)
    assert not off.config.controller.backstepping.input_gain_learning_rate
    on = run(_with_gain_adaptation(short))
    assert not np.array_equal(on.trace['command_V'], off.trace['command_V'])     # the option does act


def test_the_input_gain_estimate_keeps_the_abtsmc_off_the_stops_with_k_t_under_estimated():
    """kt 10 % under in the controller's model: without the estimate the ABTSMC runs onto a stop
    within 2 s; with it the vane stays off the stops and tracks, and the vectorised lanes give the
    same run."""
    config = robustness.study_config('case1', 'abtsmc', 'nominal',
                                     robustness.StudyConditions(fraction=0.0, delay_steps=0, noise_seed=None))
    model = dataclasses.replace(config.controller.model, valve_gain_m3_s_V_sqrtPa=0.9
                                * config.controller.model.valve_gain_m3_s_V_sqrtPa)
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=2.0),
                                 controller=dataclasses.replace(config.controller, model=model))
    stop = config.plant.end_stop_angle_rad
    off = run(config)
    assert np.abs(off.trace['true_angle_rad']).max() >= stop
    adaptive = _with_gain_adaptation(config)
    on = run(adaptive)
    assert np.abs(on.trace['true_angle_rad']).max() < stop and on.metrics.l2_error_deg < 1.0
    # The lanes run the same law: the same L2 from the vectorised runner.
    lanes = [SweepScenario(0, 0, 'sensor_fault', False, adaptive.scenario, model, ())]
    result = run_lanes(lanes, ('abtsmc',), adaptive, cached_design(adaptive.nuio_design))
    assert result.metrics['l2_error_deg'][0, 0] == pytest.approx(on.metrics.l2_error_deg, rel=1e-9)


def test_the_input_gain_estimate_stays_inside_its_projection_bounds():
    controller = _abtsmc('nominal')
    gains = dataclasses.replace(controller.gains, input_gain_learning_rate=1.0, min_input_gain_factor=0.9,
                                max_input_gain_factor=1.1)
    controller = BacksteppingTsmc(gains, controller.model, PERIOD_S, adaptive=True)
    sample = SensorSample(0.0, 0.03, 0.02, 5.3e6, 4.9e6)
    fdi = FdiOutput(time_s=0.0, estimated_angle_rad=0.03, fault_estimate_rad=0.0, fault_detected=False,
                    selected_angle_rad=0.03, sensor_valid=True)
    seen = set()
    for k in range(50):
        reference = (0.03 + 0.01 * math.sin(k), 0.2 * math.cos(k), 0.0, 0.0)
        controller.compute(sample, fdi, reference)
        seen.add(controller.input_gain_factor)
        assert 0.9 <= controller.input_gain_factor <= 1.1
    assert {0.9, 1.1} & seen      # a rate this large hits a bound
