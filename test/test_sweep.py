"""Monte Carlo sweep: the vectorised lanes equal the scalar runner; scenarios are reproducible;
sharding does not change results; metrics, files and the CLI."""
from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest

from ehra_ros.model.config import load_rig_config
from ehra_ros.model.controllers import CONTROLLER_TYPES
from ehra_ros.model.nuio_design import cached_design
from ehra_ros.sim.runner import TRACE_FIELDS, map_runs, run
from ehra_ros.model.metrics import compute_metrics
from ehra_ros.sim.sweep.scenarios import (MISMATCHED_MODEL_FIELDS, NO_SENSOR_FAULT, POSITION_FAULT_CLASSES,
                                          SENSOR_FAULT_CLASSES, SweepRanges,
                                          generate_scenarios)
from ehra_ros.sim.sweep.study import lane_rows, run_shard, run_sweep, summary_table, ShardTask
from ehra_ros.sim.sweep.vectorised import LANE_CONTROLLERS, run_lanes

#: Per trace field: |scalar - lane| <= TOLERANCE * (the field's largest |scalar| value over the run),
#: sample by sample (the README's claim is 1.2e-11 over a 20 s sweep; these 3 s runs measure ~1e-16).
#: Normalising by the field's own scale, not by max(1, |value|), keeps small fields (angles in rad,
#: f_s_hat, leakage effects of ~1e-10 rad) checked at the same relative level as the pressures.
TOLERANCE = 1e-11
#: Metrics: relative, with an absolute floor far below any printed digit.
METRIC_RELATIVE, METRIC_ABSOLUTE = 1e-11, 1e-14
EQUALITY_DURATION_S = 3.0
SEED = 7


@pytest.fixture(scope='module')
def base():
    return load_rig_config()


@pytest.fixture(scope='module')
def design(base):
    return cached_design(base.nuio_design)


def _pick_varied(base, seed, duration_s, count=None):
    """Scenarios covering fault-free, every sensor-fault class, leakage, disturbance and noise."""
    drawn = generate_scenarios(seed, range(80), duration_s, base)
    wanted = [lambda s: s.fault_free and s.scenario.sensor_noise is not None,
              lambda s: s.fault_class == 'sensor_fault' and s.scenario.leakage is not None,
              lambda s: s.fault_class == 'sensor_fault' and s.scenario.disturbance is not None,
              lambda s: s.fault_class == NO_SENSOR_FAULT and not s.fault_free]
    wanted += [lambda s, c=c: s.fault_class == c for c in sorted(SENSOR_FAULT_CLASSES) if c != 'sensor_fault']
    chosen = []
    for want in wanted[:count]:
        chosen.append(next(s for s in drawn if want(s) and s not in chosen))
    return chosen


def _max_relative_difference(scalar, vector):
    """max |a - b| over the samples / max |a| (the field's scale; a field that is 0 throughout must
    be 0 in the lanes too); NaN (dropout read-outs) must sit at the same samples."""
    scalar = np.asarray(scalar, dtype=float)
    missing = np.isnan(scalar)
    if not np.array_equal(missing, np.isnan(vector)):
        return math.inf
    a, b = scalar[~missing], vector[~missing]
    largest = float(np.max(np.abs(a), initial=0.0))
    worst = float(np.max(np.abs(a - b), initial=0.0))
    if largest == 0.0:
        return 0.0 if worst == 0.0 else math.inf
    return worst / largest


def _scalar_run(job):
    scenario, controller, base = job
    return run(scenario.rig_config(controller, base))


def _check_equal(scenarios, base, design, controllers):
    lanes = run_lanes(scenarios, controllers, base, design, record=True)
    jobs = [(sc, controller, base) for sc in scenarios for controller in controllers]
    scalars = iter(map_runs(_scalar_run, jobs, start_method='spawn'))   # the scalar runner, over the cores
    worst = 0.0
    for s, sc in enumerate(scenarios):
        for c, controller in enumerate(controllers):
            scalar = next(scalars)
            assert len(scalar.trace['time_s']) == lanes.samples
            for name in TRACE_FIELDS:
                difference = _max_relative_difference(scalar.trace[name], lanes.trace[name][:, s, c])
                assert difference <= TOLERANCE, (sc.index, controller, name, difference)
                worst = max(worst, difference)
            # model.metrics with the onset of the scenario's sensor-side fault (the runner knows eq 7 only).
            tr = scalar.trace
            m = compute_metrics(time_s=tr['time_s'], true_angle_rad=tr['true_angle_rad'],
                                reference_rad=tr['reference_rad'], command_V=tr['command_V'],
                                fault_flag=tr['fault_flag'], fault_estimate_rad=tr['fault_estimate_rad'],
                                true_sensor_fault_rad=tr['true_sensor_fault_rad'],
                                sample_period_s=base.control_period_s, sensor_fault_onset_s=sc.sensor_fault_onset_s,
                                scenario_name=sc.scenario.name, controller=controller)
            if sc.scenario.sensor_fault is not None and sc.sensor_fault_onset_s == sc.scenario.sensor_fault.onset_s:
                assert m == scalar.metrics
            for name in ('l2_error_deg', 'iae_deg_s', 'max_abs_error_deg', 'max_abs_command_V'):
                assert lanes.metrics[name][s, c] == pytest.approx(getattr(m, name), rel=METRIC_RELATIVE,
                                                                   abs=METRIC_ABSOLUTE), (sc.index, controller, name)
            detection = lanes.metrics['detection_time_s'][s, c]
            assert (m.detection_time_s is None) == math.isnan(detection)
            if m.detection_time_s is not None:
                assert detection == pytest.approx(m.detection_time_s, abs=1e-12)
            assert lanes.metrics['false_alarms_before_onset'][s, c] == m.false_alarms_before_onset
            rmse = lanes.metrics['fault_estimate_rmse_deg'][s, c]
            if m.fault_estimate_rmse_deg is None:
                assert math.isnan(rmse)
            else:
                assert rmse == pytest.approx(m.fault_estimate_rmse_deg, rel=METRIC_RELATIVE, abs=METRIC_ABSOLUTE)
    return lanes, worst


def test_every_core_controller_is_vectorised():
    assert tuple(LANE_CONTROLLERS) == CONTROLLER_TYPES   # also what `ehra sweep --controllers` offers


def test_vectorised_lanes_equal_scalar_runner(base, design):
    """Every controller on ten scenarios: fault-free with sensor noise, eq-7 fault with leakage /
    disturbance, actuator faults only, and each other sensor-fault class, all inside the 3 s."""
    scenarios = _pick_varied(base, SEED, EQUALITY_DURATION_S)
    assert {sc.fault_class for sc in scenarios} == {NO_SENSOR_FAULT, *SENSOR_FAULT_CLASSES}
    assert any(sc.scenario.sensor_noise is not None for sc in scenarios)
    onsets = [sc.sensor_fault_onset_s for sc in scenarios if sc.sensor_fault_onset_s is not None]
    assert onsets and max(onsets) < EQUALITY_DURATION_S
    lanes, worst = _check_equal(scenarios, base, design, tuple(LANE_CONTROLLERS))
    # The runs are not trivial: faults were detected, and some lanes saw NaN (dropout) read-outs.
    assert np.isfinite(lanes.metrics['detection_time_s']).sum() >= len(LANE_CONTROLLERS) * 2
    assert np.isnan(lanes.trace['measured_angle_rad']).any()
    print(f'max relative difference vectorised vs scalar: {worst:.2e}')


def test_vectorised_equals_scalar_with_computation_delay(base, design):
    delayed = dataclasses.replace(base, controller=dataclasses.replace(base.controller, computation_delay_steps=1))
    scenarios = _pick_varied(delayed, SEED + 1, 2.0, count=2)
    _check_equal(scenarios, delayed, design, tuple(LANE_CONTROLLERS))


@pytest.mark.parametrize('lanes', [1, 3])
@pytest.mark.parametrize('layout', ['grid', 'diagonal'])
def test_backstepping_lanes_compute_the_scalar_bits(base, layout, lanes):
    """One step of the ABTSMC / TSMC from the same inputs and weights: the same bits, not just
    1e-9 (model.numerics).  A closed loop that runs away (ABTSMC with a computation delay on
    scenario 6 of seed 8) amplified the last-bit differences of np.exp / np.power against
    math.exp / ** and of numpy's pairwise sum over a single lane's 25 RBF terms to 5e-4."""
    from ehra_ros.model.controllers import BacksteppingTsmc
    from ehra_ros.model.observer import FdiOutput
    from ehra_ros.model.plant import SensorSample
    from ehra_ros.sim.sweep.vectorised import BacksteppingLanes

    gains = base.controller.backstepping
    if layout == 'diagonal':
        paper = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)
        gains = dataclasses.replace(gains, rbf_centre_layout='diagonal', rbf_centres_deg=paper,
                                    rbf_velocity_centres_deg_s=paper)
    model = base.controller.model
    rng = np.random.default_rng(13)
    for adaptive in (True, False):
        for _ in range(40):
            scalars = [BacksteppingTsmc(gains, model, base.control_period_s, adaptive) for _ in range(lanes)]
            vector = BacksteppingLanes(gains, [model] * lanes, base.control_period_s, adaptive)
            weights = rng.standard_normal((len(scalars[0].weights), lanes)) * 50.0
            vector.weights[...] = weights
            q, q_dot = rng.uniform(-0.3, 0.3, lanes), rng.uniform(-1.0, 1.0, lanes)
            p1, p2 = rng.uniform(3e6, 7e6, lanes), rng.uniform(3e6, 7e6, lanes)
            reference = tuple(rng.uniform(-0.2, 0.2, 4))
            out = np.empty(lanes)
            vector.compute(q, q_dot, p1, p2, q, q, reference, out)
            for i, controller in enumerate(scalars):
                controller.weights = weights[:, i].copy()
                u = controller.compute(SensorSample(0.0, q[i], q_dot[i], p1[i], p2[i]),
                                       FdiOutput(0.0, q[i], 0.0, False, q[i], True), reference)
                assert u == out[i]
                assert controller.leakage_estimate == vector.leakage_estimate[i]
                assert np.array_equal(controller.weights, vector.weights[:, i])


def test_leakage_coefficient_lanes_compute_the_scalar_bits(base):
    from ehra_ros.model.faults import leakage_coefficient
    from ehra_ros.sim.sweep.vectorised import ScenarioFaults

    drawn = [sc for sc in generate_scenarios(SEED, range(60), 2.0, base) if sc.scenario.leakage is not None][:8]
    faults = ScenarioFaults(drawn, base.control_period_s)
    out = np.empty(len(drawn))
    for t in np.arange(0.0, 2.0, 0.0137):
        faults.leakage_at(float(t), out)
        assert [leakage_coefficient(sc.scenario.leakage, float(t)) for sc in drawn] == list(out)


def test_vectorised_equals_scalar_with_nan_read_outs(base, design):
    """sensor_nan (not drawn by the generator, supported by the injector): one channel NaN
    for 30 ms, velocity, chamber 2 pressure and the angle in three scenarios."""
    from ehra_ros.model.scenario import SensorNanSpec

    channels = ('velocity', 'chamber_2_pressure', 'angle')
    picked = _pick_varied(base, SEED, 1.5, count=3)
    scenarios = [dataclasses.replace(sc, scenario=dataclasses.replace(
        sc.scenario, sensor_nan=SensorNanSpec(onset_s=0.6, duration_s=0.03, channel=channel)))
        for sc, channel in zip(picked, channels)]
    controllers = tuple(LANE_CONTROLLERS)
    lanes, _ = _check_equal(scenarios, base, design, controllers)
    assert np.isnan(lanes.trace['estimated_angle_rad']).sum() == 0   # the NUIO held or went on
    # After the 20 ms hold the valve is centred, except where the controller does not read the
    # failed channel: flow_ftc on the angle (the NUIO's x_hat_1 goes on), isolating_ftc on the
    # angle or the velocity (it goes on from the other sensor and the flow law).
    tolerated = {('angle', 'flow_ftc'), ('angle', 'isolating_ftc'), ('velocity', 'isolating_ftc')}
    late = (lanes.trace['time_s'][:, 0, 0] >= 0.6225) & (lanes.trace['time_s'][:, 0, 0] < 0.63)
    for s, channel in enumerate(channels):
        for c, controller in enumerate(controllers):
            commands = lanes.trace['command_V'][late, s, c]
            if (channel, controller) in tolerated:
                assert np.all(commands != 0.0)
            else:
                assert np.all(commands == 0.0), (channel, controller)


def test_vectorised_equals_scalar_when_the_run_starts_on_nan_read_outs(base, design):
    """Invalid samples from step 0 in one lane only: the controllers' first-sample states
    (PID's previous error, flow_ftc's q_dot_0) must wait for that lane's first valid one."""
    from ehra_ros.model.scenario import SensorNanSpec

    picked = _pick_varied(base, SEED, 1.0, count=2)
    scenarios = [dataclasses.replace(picked[0], scenario=dataclasses.replace(
        picked[0].scenario, sensor_nan=SensorNanSpec(onset_s=0.0, duration_s=0.01, channel='angle'))), picked[1]]
    lanes, _ = _check_equal(scenarios, base, design, tuple(LANE_CONTROLLERS))
    assert np.isfinite(lanes.trace['command_V']).all()


def test_scenarios_are_reproducible_and_independent_of_the_count(base):
    whole = generate_scenarios(3, range(30), 20.0, base)
    some = generate_scenarios(3, [4, 17], 20.0, base)
    assert some == [whole[4], whole[17]]
    other = generate_scenarios(4, [4], 20.0, base)
    assert other[0].model_factors != whole[4].model_factors


def test_scenario_draws_cover_the_ranges(base):
    ranges = SweepRanges()
    drawn = generate_scenarios(11, range(300), 10.0, base, ranges)
    nominal = base.controller.model
    factors = np.array([[getattr(sc.controller_model, f) / getattr(nominal, f) for f in MISMATCHED_MODEL_FIELDS]
                        for sc in drawn])
    assert np.all(np.abs(factors - 1.0) <= ranges.model_mismatch_fraction + 1e-12)
    assert np.abs(factors - 1.0).max() > 0.9 * ranges.model_mismatch_fraction
    fault_free = [sc for sc in drawn if sc.fault_free]
    assert 0 < len(fault_free) < len(drawn) / 2
    assert all(sc.scenario.sensor_fault is None and sc.scenario.leakage is None and sc.scenario.disturbance is None
               for sc in fault_free)
    onsets = np.array([sc.sensor_fault_onset_s for sc in drawn if sc.sensor_fault_onset_s is not None])
    low, high = ranges.sensor_fault_onset_fraction
    assert np.all((onsets >= low * 10.0) & (onsets <= high * 10.0))
    bound = base.controller.backstepping.max_leakage_coefficient
    leaks = [sc.scenario.leakage.coefficient_m4_sqrtN_s for sc in drawn if sc.scenario.leakage is not None]
    assert leaks and max(leaks) <= bound
    # Scalar-runnable: the same object the runner takes.
    config = drawn[0].rig_config('pid', base)
    assert config.scenario is drawn[0].scenario and config.controller.model is drawn[0].controller_model


def test_sharded_sweep_equals_one_shard(base):
    kwargs = dict(duration_s=0.3, controllers=('pid', 'abtsmc'), base=base, progress=False)
    single = run_sweep(5, SEED, workers=1, **kwargs)
    sharded = run_sweep(5, SEED, workers=2, shard_scenarios=2, **kwargs)
    assert sharded.shards == 3 and single.shards == 1
    assert len(single.rows) == 5 * 2
    assert single.rows == sharded.rows


def test_lane_rows_fdi_bookkeeping(base, design):
    """Missed detections, false alarms and delays follow from the detection times."""
    scenarios = generate_scenarios(SEED, range(8), 2.0, base)
    task = ShardTask(0, SEED, tuple(range(8)), 2.0, ('pidc',), base, design)
    result = run_shard(task)
    rows = lane_rows(result, base.fdi.threshold_deg)
    assert [r['scenario'] for r in rows] == [sc.index for sc in scenarios]
    for row, sc in zip(rows, scenarios):
        onset = sc.sensor_fault_onset_s
        detected = row['detection_time_s'] is not None
        position_fault = sc.fault_class in POSITION_FAULT_CLASSES
        assert row['missed_detection'] == (position_fault and not detected)
        assert row['flagged'] == detected
        assert row['false_alarm'] == (onset is None and detected)
        if onset is not None and detected:
            assert row['detection_delay_s'] == pytest.approx(row['detection_time_s'] - onset)
            assert row['detection_delay_s'] >= 0.0


def test_summary_files_and_cli(base, tmp_path, capsys):
    from ehra_ros.cli.main import main

    out = tmp_path / 'sweep'
    status = main(['sweep', '--scenarios', '4', '--seed', '2', '--duration', '0.2', '--workers', '1',
                   '--controllers', 'pid', 'tsmc', '--out', str(out)])
    assert status == 0
    captured = capsys.readouterr()
    printed = captured.out
    assert '100.0%' in captured.err and '[' + '#' * 30 + ']' in captured.err   # the progress bar
    assert 'Monte Carlo sweep: seed 2, 4 scenarios x 2 controllers' in printed
    assert 'pid ' in printed and 'tsmc ' in printed
    with (out / 'sweep_results.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 4 * 2
    assert {r['controller'] for r in rows} == {'pid', 'tsmc'}
    assert all(float(r['l2_error_deg']) > 0.0 for r in rows)
    assert (out / 'sweep_summary.txt').read_text().startswith('Monte Carlo sweep')
    for name in ('sweep_error_cdf.png', 'sweep_detection_delay.png'):
        assert (out / name).stat().st_size > 1000


def test_summary_counts_the_runs_that_reached_the_plants_end_stops(base):
    """The 'end stop' column counts lanes whose true angle reached the plant's vane stops
    (+-end_stop_angle_rad, where an inelastic stop leaves the angle exactly)."""
    import dataclasses as dc

    from ehra_ros.sim.sweep.study import run_sweep

    result = run_sweep(1, 3, duration_s=0.05, controllers=('pid',), workers=1, base=base, progress=False)
    stop = base.plant.end_stop_angle_rad
    assert result.end_stop_rad == (-stop, stop)
    on_stop = dict(result.rows[0], min_angle_rad=-stop)
    counted = dc.replace(result, rows=[result.rows[0], on_stop], scenarios=2)
    line = next(l for l in summary_table(counted).splitlines() if l.startswith('pid '))
    assert line.split()[-2:] == ['1', '0'], line    # end stop 1, non-finite 0


def test_summary_counts_false_alarms_and_misses(base):
    """summary_table counts from the rows: a fabricated result with known flags."""
    from ehra_ros.sim.sweep.study import SweepResult

    def row(controller, fault_free, onset, detection, crossing):
        return dict(controller=controller, fault_free=fault_free,
                    fault_class='none' if onset is None else 'sensor_fault', flagged=detection is not None,
                    sensor_fault_onset_s=onset, detection_time_s=detection, true_fault_crossing_s=crossing,
                    detection_delay_s=None if onset is None or detection is None else detection - onset,
                    delay_after_crossing_s=None if crossing is None or detection is None else detection - crossing,
                    missed_detection=onset is not None and detection is None,
                    false_alarm=onset is None and detection is not None, false_alarms_before_onset=0,
                    l2_error_deg=1.0, min_angle_rad=0.0, max_angle_rad=0.1, finite=True)

    rows = [row('pid', True, None, 1.0, None), row('pid', True, None, None, None),
            row('pid', False, 1.0, 1.5, 1.4), row('pid', False, 1.0, None, 1.2), row('pid', False, 1.0, None, None)]
    result = SweepResult(seed=0, scenarios=5, duration_s=2.0, control_period_s=1e-3, controllers=('pid',),
                         threshold_deg=5.0, rows=rows, wall_s=1.0, cpu_s=1.0, workers=1, shards=1)
    text = summary_table(result)
    line = next(l for l in text.splitlines()[8:] if l.startswith('pid'))
    assert '2/3' in line            # missed of the three faulty runs
    assert '1/2' in line            # missed of the two whose |f_s| reached chi; 1 of 2 fault-free flagged
    assert '(50.0%)' in line
