"""Sensor-fault classes (stuck, drift, bias, noise burst, dropout, pressure bias), run-wide
sensor noise, their validation, the fault study (`ehra faults`), live retuning in the
fault_injector node and one lockstep graph run equal to the in-process runner."""
from __future__ import annotations

import dataclasses
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.sim import fault_study
from ehra_ros.model.config import load_rig_config, resolve_scenario
from ehra_ros.model.controllers import CONTROLLER_TYPES
from ehra_ros.model.faults import (NOISE_DRAWS_PER_STEP, FaultInjector, drift_offset_rad, is_missing, missing_sample,
                                   noise_generator)
from ehra_ros.model.parameters import DEG, MPA, ConfigError
from ehra_ros.model.plant import SensorSample
from ehra_ros.sim.runner import run
from ehra_ros.model.scenario import (FAULT_SECTIONS, PositionBiasSpec, PositionDriftSpec, PositionNoiseBurstSpec,
                                     PositionStuckSpec, PressureBiasSpec, Scenario, SensorDropoutSpec,
                                     SensorFaultSpec, SensorNoiseSpec, SineReference, load_scenario,
                                     scenario_from_dict)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
PERIOD = 1e-3


def raw(k: int) -> SensorSample:
    """A moving raw sample at step k (t = k T): angle 0.1 sin t [rad], pressures ~5 MPa [Pa]."""
    t = k * PERIOD
    return SensorSample(t, 0.1 * math.sin(t), 0.1 * math.cos(t), 5.0e6 + 1.0e5 * math.sin(3 * t), 5.1e6)


def scenario(**sections) -> Scenario:
    return Scenario(name='test', duration_s=20.0, reference=SineReference(), **sections)


def measure(injector: FaultInjector, steps):
    return {k: injector.step(raw(k)) for k in steps}


# --- each class: measured values at chosen times ------------------------------------------------

def test_stuck_sensor_repeats_the_reading_of_its_first_window_sample():
    spec = PositionStuckSpec(onset_s=1.0, duration_s=0.5)
    out = measure(FaultInjector(scenario(position_stuck=spec)), range(900, 1700))
    assert out[999].measured == raw(999)
    held = raw(1000).angle_rad
    for k in (1000, 1001, 1250, 1499):
        assert out[k].measured.angle_rad == held
        assert out[k].measured[2:] == raw(k)[2:]                       # the other channels read on
        assert out[k].truth.sensor_fault_rad == held - raw(k).angle_rad
    assert out[1499].measured.angle_rad != raw(1499).angle_rad
    assert out[1500].measured == raw(1500) and out[1500].truth.sensor_fault_rad == 0.0


def test_stuck_sensor_holds_the_faulty_reading_it_had_at_onset():
    # With the eq-7 fault running, the held value includes the fault at the onset sample.
    eq7 = SensorFaultSpec(onset_s=0.5)
    out = measure(FaultInjector(scenario(sensor_fault=eq7, position_stuck=PositionStuckSpec(onset_s=1.0,
                                                                                            duration_s=0.2))),
                  range(0, 1300))
    plain = measure(FaultInjector(scenario(sensor_fault=eq7)), range(0, 1300))
    assert out[1000].measured == plain[1000].measured                  # eq-7 fault is in the held reading
    assert out[1000].measured.angle_rad > raw(1000).angle_rad
    assert {out[k].measured.angle_rad for k in range(1000, 1200)} == {out[1000].measured.angle_rad}
    assert out[1200].measured.angle_rad != out[1000].measured.angle_rad


def test_drift_ramps_over_its_window_then_holds():
    spec = PositionDriftSpec(onset_s=1.0, duration_s=2.0, rate_deg_s=1.5)
    out = measure(FaultInjector(scenario(position_drift=spec)), (999, 1000, 2000, 3000, 5000))
    assert out[999].measured == raw(999) and out[1000].truth.sensor_fault_rad == 0.0
    assert out[2000].truth.sensor_fault_rad == pytest.approx(1.5 * DEG, rel=1e-12)     # 1 s into the ramp
    assert out[3000].truth.sensor_fault_rad == pytest.approx(3.0 * DEG, rel=1e-12)     # end: 1.5 deg/s * 2 s
    assert out[5000].truth.sensor_fault_rad == pytest.approx(3.0 * DEG, rel=1e-12)     # held afterwards
    for k in (2000, 3000, 5000):
        assert out[k].measured.angle_rad == raw(k).angle_rad + out[k].truth.sensor_fault_rad
        assert out[k].measured[2:] == raw(k)[2:]
    assert drift_offset_rad(None, 10.0) == 0.0


def test_bias_step_only_in_its_window():
    spec = PositionBiasSpec(onset_s=1.0, duration_s=0.5, bias_deg=-3.0)
    out = measure(FaultInjector(scenario(position_bias=spec)), (999, 1000, 1499, 1500))
    assert out[999].measured == raw(999) and out[1500].measured == raw(1500)
    for k in (1000, 1499):
        assert out[k].measured.angle_rad == raw(k).angle_rad - 3.0 * DEG
        assert out[k].truth.sensor_fault_rad == -3.0 * DEG


def test_noise_burst_draws_one_normal_per_step_and_has_its_std():
    spec = PositionNoiseBurstSpec(onset_s=1.0, duration_s=4.0, std_deg=2.0, seed=11)
    out = measure(FaultInjector(scenario(position_noise_burst=spec)), range(0, 6000))
    normals = noise_generator('position_noise_burst', 11).standard_normal(6000)
    offsets = np.array([out[k].measured.angle_rad - raw(k).angle_rad for k in range(6000)])
    assert np.all(offsets[:1000] == 0.0) and np.all(offsets[5000:] == 0.0)
    # One draw per step from t = 0 (also outside the window): sample k uses normal k.
    assert np.allclose(offsets[1000:5000], 2.0 * DEG * normals[1000:5000], rtol=0, atol=1e-15)
    window = offsets[1000:5000] / DEG
    assert np.std(window) == pytest.approx(2.0, rel=0.05) and abs(np.mean(window)) < 0.1
    assert all(out[k].measured[2:] == raw(k)[2:] for k in (1500, 3000))


def test_dropout_gives_the_no_new_sample_marker_over_its_window():
    spec = SensorDropoutSpec(onset_s=1.0, duration_s=0.05)
    out = measure(FaultInjector(scenario(position_bias=PositionBiasSpec(onset_s=0.5), sensor_dropout=spec)),
                  range(990, 1060))
    dropped = [k for k, o in out.items() if is_missing(o.measured)]
    assert dropped == list(range(1000, 1050))
    assert out[1000].measured == missing_sample(1.0)._replace(time_s=raw(1000).time_s)
    assert out[1000].measured.time_s == raw(1000).time_s                 # the time is kept
    assert out[1000].truth.sensor_fault_rad == PositionBiasSpec().bias_deg * DEG   # truth goes on
    assert not is_missing(out[1050].measured) and not is_missing(raw(0))
    assert not is_missing(SensorSample(0.0, math.nan, 0.0, 0.0, 0.0))   # a NaN read-out is not a dropout


@pytest.mark.parametrize('channel, index', [('chamber_1', 3), ('chamber_2', 4)])
def test_pressure_bias_on_its_chamber_in_MPa(channel, index):
    spec = PressureBiasSpec(onset_s=1.0, duration_s=0.5, channel=channel, bias_MPa=0.25)
    out = measure(FaultInjector(scenario(pressure_bias=spec)), (999, 1000, 1499, 1500))
    assert out[999].measured == raw(999) and out[1500].measured == raw(1500)
    for k in (1000, 1499):
        expected = list(raw(k))
        expected[index] += 0.25 * MPA
        assert list(out[k].measured) == expected
        assert out[k].truth.sensor_fault_rad == 0.0


# --- run-wide sensor noise -----------------------------------------------------------------------

def noisy(seed=3, steps=20000, **sections):
    injector = FaultInjector(scenario(sensor_noise=SensorNoiseSpec(seed=seed), **sections))
    return np.array([list(injector.step(raw(k)).measured) for k in range(steps)])


def test_sensor_noise_has_the_default_stds_and_zero_mean():
    spec = SensorNoiseSpec()
    assert (spec.position_std_deg, spec.velocity_std_deg_s, spec.chamber_1_pressure_std_MPa,
            spec.chamber_2_pressure_std_MPa) == (0.01, 0.1, 0.05, 0.05)
    measured = noisy()
    clean = np.array([list(raw(k)) for k in range(20000)])
    noise = measured - clean
    assert np.all(noise[:, 0] == 0.0)                                   # time untouched
    expected = [0.01 * DEG, 0.1 * DEG, 0.05 * MPA, 0.05 * MPA]
    for channel, std in enumerate(expected, start=1):
        assert np.std(noise[:, channel]) == pytest.approx(std, rel=0.03)
        assert abs(np.mean(noise[:, channel])) < 4 * std / math.sqrt(20000)
    correlation = np.corrcoef(noise[:, 1:].T)
    assert np.max(np.abs(correlation - np.eye(4))) < 0.05                # channels independent


def test_sensor_noise_is_reproducible_and_seeded():
    a, b = noisy(seed=3, steps=2000), noisy(seed=3, steps=2000)
    assert np.array_equal(a, b)                                         # bit-identical
    c = noisy(seed=4, steps=2000)
    assert not np.any(a[:, 1:] == c[:, 1:])
    # Four normals per step in channel order (angle, velocity, chamber 1, chamber 2).
    normals = noise_generator('sensor_noise', 3).standard_normal((2000, NOISE_DRAWS_PER_STEP['sensor_noise']))
    velocity_noise = a[:, 2] - np.array([raw(k).velocity_rad_s for k in range(2000)])
    assert np.allclose(velocity_noise, 0.1 * DEG * normals[:, 1], rtol=0, atol=1e-15)


def test_noise_draws_do_not_depend_on_the_other_faults():
    # A stuck window and a dropout in the middle: the noise after them is the same samples.
    plain = noisy(steps=3000)
    faulty = noisy(steps=3000, position_stuck=PositionStuckSpec(onset_s=1.0, duration_s=0.5),
                   sensor_dropout=SensorDropoutSpec(onset_s=2.0, duration_s=0.2))
    assert np.array_equal(plain[:1000], faulty[:1000]) and np.array_equal(plain[2200:], faulty[2200:])
    assert np.array_equal(plain[1500:2000], faulty[1500:2000])
    assert np.all(np.isnan(faulty[2000:2200, 1:]))
    stuck = faulty[1000:1500, 1]
    assert np.all(stuck == stuck[0]) and np.array_equal(plain[1000:1500, 2:], faulty[1000:1500, 2:])
    # The burst has its own stream: the same seed in both does not correlate them.
    burst = PositionNoiseBurstSpec(onset_s=0.0, duration_s=10.0, std_deg=1.0, seed=3)
    both = noisy(steps=3000, position_noise_burst=burst)
    assert np.array_equal(both[:, 2:], plain[:, 2:])                    # other channels: same noise
    burst_part = (both[:, 1] - plain[:, 1]) / DEG
    assert abs(np.corrcoef(burst_part, plain[:, 1] - [raw(k).angle_rad for k in range(3000)])[0, 1]) < 0.1


def test_live_retuning_keeps_the_noise_stream_unless_the_seed_changes():
    reference = FaultInjector(scenario(sensor_noise=SensorNoiseSpec(seed=5)))
    retuned = FaultInjector(scenario(sensor_noise=SensorNoiseSpec(seed=5)))
    for k in range(100):
        reference.step(raw(k))
        retuned.step(raw(k))
    retuned.configure(None, None, None, sensor_noise=SensorNoiseSpec(velocity_std_deg_s=0.2, seed=5))
    a, b = reference.step(raw(100)).measured, retuned.step(raw(100)).measured
    assert b.velocity_rad_s - raw(100).velocity_rad_s == pytest.approx(
        2.0 * (a.velocity_rad_s - raw(100).velocity_rad_s), rel=1e-9)
    retuned.configure(None, None, None, sensor_noise=SensorNoiseSpec(seed=5))   # restarts? no: same seed
    assert retuned.step(raw(101)).measured == reference.step(raw(101)).measured
    retuned.configure(None, None, None, sensor_noise=SensorNoiseSpec(seed=6))
    restarted = FaultInjector(scenario(sensor_noise=SensorNoiseSpec(seed=6)))
    assert retuned.step(raw(102)).measured == restarted.step(raw(102)).measured


# --- scenario files ------------------------------------------------------------------------------

GOOD = """\
name: custom
duration_s: 5.0
reference: {amplitude_deg: 5.0}
"""


@pytest.mark.parametrize('section, text, field', [
    ('position_stuck', '{onset_s: 1.0, duration: 1.0}', 'duration'),               # unknown field
    ('position_stuck', '{onset_s: 1.0, duration_s: -0.5}', 'duration_s'),          # negative duration
    ('position_drift', '{rate_deg_s: 500.0}', 'rate_deg_s'),                       # above 100 deg/s
    ('position_drift', '{rate_deg_s: fast}', 'rate_deg_s'),                        # wrong type
    ('position_bias', '{bias_deg: 120.0}', 'bias_deg'),
    ('position_bias', '{onset_s: -1.0}', 'onset_s'),
    ('position_noise_burst', '{std_deg: -1.0}', 'std_deg'),
    ('position_noise_burst', '{seed: 1.5}', 'seed'),                                # seeds are integers
    ('sensor_dropout', '{duration_s: 7200.0}', 'duration_s'),
    ('pressure_bias', '{channel: chamber_3}', 'channel'),
    ('pressure_bias', '{bias_Pa: 1.0e5}', 'bias_Pa'),                               # the unit is MPa
    ('sensor_noise', '{seed: -1}', 'seed'),
    ('sensor_noise', '{seed: 9223372036854775808}', 'seed'),                        # above int64
    ('sensor_noise', '{position_std_deg: -0.01}', 'position_std_deg'),
    ('sensor_noise', '{pressure_std_MPa: 0.05}', 'pressure_std_MPa'),               # per chamber
    ('sensor_noise', '[1, 2]', 'sensor_noise'),                                     # not a mapping
])
def test_bad_fault_class_field_gives_one_line_naming_file_and_field(tmp_path, section, text, field):
    path = tmp_path / 'bad.yaml'
    path.write_text(GOOD + f'{section}: {text}\n')
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message and field in message and section in message and '\n' not in message


def test_rig_check_rejects_a_bad_fault_class_field_before_anything_starts(tmp_path, capsys):
    from ehra_ros.ros.rig_check import main as rig_check

    path = tmp_path / 'bad_rig.yaml'
    path.write_text(GOOD + 'pressure_bias: {channel: chamber_1, bias_MPa: 1000.0}\n')
    assert rig_check(['--scenario', str(path)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and str(path) in error[0] and 'pressure_bias' in error[0] and 'bias_MPa' in error[0]


def test_empty_sections_take_the_defaults_and_round_trip(tmp_path):
    path = tmp_path / 'all.yaml'
    path.write_text(GOOD + ''.join(f'{name}: {{}}\n' for name in FAULT_SECTIONS))
    loaded = load_scenario(path)
    for name, cls in FAULT_SECTIONS.items():
        assert getattr(loaded, name) == cls()
    assert scenario_from_dict(loaded.to_dict()) == loaded


def test_example_scenario_file_loads_and_runs_with_finite_results():
    example = load_scenario(resolve_scenario('fault_classes_example'))
    for name in fault_study.STUDY_CLASSES:
        assert getattr(example, name) is not None, name
    config = load_rig_config('fault_classes_example', 'tsmc')
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=3.0))
    result = run(config)
    assert math.isfinite(result.metrics.l2_error_deg) and np.all(np.isfinite(result.trace['command_V']))
    # The classes act on the readings: measured differs from true once a window opens, and the
    # run still tracks the true angle to within the fault classes' documented effect.
    trace = result.trace
    assert np.nanmax(np.abs(trace['measured_angle_rad'] - trace['true_angle_rad'])) > 0.01
    assert result.metrics.max_abs_error_deg < 10.0


# --- dropout in the closed loop (in-process) -----------------------------------------------------

def test_dropout_freezes_the_nuio_and_the_controller_holds_then_centres_the_valve():
    config = load_rig_config('case1', 'tsmc')
    hold_steps = round(config.controller.invalid_input_hold_s / config.control_period_s)
    onset, steps = 2.0, 100
    scenario_ = Scenario(name='dropout', duration_s=3.0, reference=config.scenario.reference,
                         sensor_dropout=SensorDropoutSpec(onset_s=onset, duration_s=steps * config.control_period_s))
    trace = run(dataclasses.replace(config, scenario=scenario_)).trace
    first = int(np.argmax(trace['time_s'] >= onset))
    window = slice(first, first + steps)
    assert np.all(np.isnan(trace['measured_angle_rad'][window]))
    assert not np.isnan(trace['measured_angle_rad'][[first - 1, first + steps]]).any()
    for name in ('estimated_angle_rad', 'fault_estimate_rad'):                 # NUIO output frozen
        assert np.all(trace[name][window] == trace[name][first - 1])
    command = trace['command_V']
    assert np.all(command[first:first + hold_steps] == command[first - 1]) and command[first - 1] != 0.0
    assert np.all(command[first + hold_steps:first + steps] == 0.0)            # then 0 V
    assert command[first + steps] != 0.0                                        # resumes with the samples
    assert np.all(np.isfinite(command)) and not trace['fault_flag'].any()


# --- the study (`ehra faults`) -------------------------------------------------------------------

def test_study_covers_every_controller_type():
    assert set(fault_study.study_controllers()) == set(CONTROLLER_TYPES)
    assert fault_study.study_controllers()[:4] == ('pid', 'pidc', 'tsmc', 'abtsmc')


@pytest.mark.parametrize('fault_class', fault_study.STUDY_CLASSES)
def test_each_class_runs_in_process_with_finite_results(fault_class):
    config = fault_study.study_config(fault_class, 'abtsmc', 6.0)
    assert [n for n in FAULT_SECTIONS if getattr(config.scenario, n) is not None] == [fault_class]
    assert config.scenario.reference == load_rig_config('case1').scenario.reference
    row = fault_study.run_one((fault_class, 'abtsmc', 6.0))
    assert row['finite'] and math.isfinite(row['l2_error_deg']) and row['duration_s'] == pytest.approx(6.0)
    # What each class does to the NUIO flag within 6 s (README, Fault classes; the study's
    # numbers are pinned by the faults section, EHRA_SLOW_TESTS=1): reading offsets that reach
    # chi = 5 deg are flagged at once (bias: its first sample; burst: the first 2.5-sigma
    # sample; stuck: once the true angle is 5 deg from the frozen reading), a 1 deg/s drift is
    # still below chi at 6 s, and faults that are not angle offsets are never flagged.
    first_flag = {'position_stuck': (4.2, 4.5), 'position_bias': (4.0, 4.0005), 'position_noise_burst': (4.0, 4.2)}
    detection = row['detection_time_s']
    if fault_class.startswith('velocity_'):
        # The paper's NUIO dead-reckons from the velocity sensor: a velocity fault is outside its
        # scope (stuck: 42 deg, burst: 15 deg here; README, Fault classes), and isolating_ftc's
        # own tests hold what tolerates it (test_isolating_ftc.py).
        assert row['false_alarms_before_onset'] == 0
        return
    if fault_class in first_flag:
        low, high = first_flag[fault_class]
        assert detection is not None and low <= detection <= high, detection
    else:
        assert detection is None, detection
    assert row['false_alarms_before_onset'] == 0
    # Bounded tracking of the TRUE angle: the controller follows the faulty reading only up to the
    # flag (stuck: ~4 deg), the drift's 2 deg at 6 s, and otherwise its fault-free 0.58 deg (the start-up transient).
    bound_deg = {'position_stuck': 4.5, 'position_drift': 2.2}.get(fault_class, 0.7)
    assert row['max_abs_error_deg'] < bound_deg, row['max_abs_error_deg']
    assert row['onset_s'] == (0.0 if fault_class == 'sensor_noise' else load_rig_config('case1').scenario
                              .sensor_fault.onset_s)


def test_study_table_and_readme_section(tmp_path):
    result = fault_study.run_fault_study(classes=('none', 'position_bias'), controllers=('pid', 'tsmc'),
                                         duration_s=5.0, workers=1)
    rows = {(r['fault_class'], r['controller']): r for r in result['runs']}
    # An 8 deg bias step crosses the 5 deg threshold at once: flagged at the onset sample.
    assert rows['position_bias', 'tsmc']['detection_time_s'] == pytest.approx(4.0)
    assert rows['none', 'tsmc']['detection_time_s'] is None
    assert rows['position_bias', 'pid']['l2_error_deg'] > 5 * rows['none', 'pid']['l2_error_deg']   # PID: no FDI
    table = fault_study.markdown(result)
    assert '| `position_bias` (onset_s 4, duration_s 8, bias_deg 8) | 4.000 |' in table
    assert table.count('\n| `') == 2 and 'pid | tsmc |' in table
    from ehra_ros.bench.suite import replace_readme_section

    readme = tmp_path / 'README.md'
    readme.write_text(f'head\n{fault_study.README_START}\nold\n{fault_study.README_END}\ntail\n')
    replace_readme_section(table, fault_study.README_START, fault_study.README_END, readme)
    assert readme.read_text() == f'head\n{fault_study.README_START}\n{table}\n{fault_study.README_END}\ntail\n'
    assert fault_study.README_START in (ROOT / 'docs' / 'fault_classes.md').read_text()


def test_cli_has_the_faults_command():
    from ehra_ros.cli import faults
    from ehra_ros.cli.main import build_parser

    args = build_parser().parse_args(['faults', '--json', '--update-readme'])
    assert args.json and args.update_readme and args.func is faults.run


# --- ROS: live retuning in the node, and a lockstep graph run ------------------------------------

@pytest.mark.graph
@pytest.mark.ros
def test_new_sections_are_retuned_live_in_the_node(ros_domain_id):
    from helpers import FaultInjectorProbe

    with FaultInjectorProbe(ros_domain_id) as probe:
        def sample(sample_time_s):
            return probe.sample([sample_time_s, 0.1, 0.2, 5.0e6, 5.1e6])

        set_parameters = probe.set_parameters
        assert sample(1.0) == [1.0, 0.1, 0.2, 5.0e6, 5.1e6]
        assert set_parameters(**{'pressure_bias.enabled': True, 'pressure_bias.onset_s': 1.5,
                                 'pressure_bias.channel': 'chamber_2', 'pressure_bias.bias_MPa': 0.5})[0].successful
        assert sample(2.0)[4] == 5.1e6 + 0.5e6
        result = set_parameters(**{'pressure_bias.channel': 'chamber_3'})[0]
        assert not result.successful and 'channel' in result.reason              # rejected, nothing changed
        assert sample(2.5)[4] == 5.1e6 + 0.5e6
        assert set_parameters(**{'sensor_dropout.enabled': True, 'sensor_dropout.onset_s': 2.95})[0].successful
        dropped = sample(3.0)
        assert dropped[0] == 3.0 and all(math.isnan(v) for v in dropped[1:])    # the 'no new sample' marker
        assert set_parameters(**{'sensor_dropout.enabled': False, 'pressure_bias.enabled': False,
                                 'position_bias.enabled': True, 'position_bias.onset_s': 3.5,
                                 'position_bias.bias_deg': 2.0,
                                 'sensor_noise.enabled': True, 'sensor_noise.seed': 9})[0].successful
        noisy_sample = sample(4.0)
        expected = FaultInjector(scenario(position_bias=PositionBiasSpec(onset_s=3.5, bias_deg=2.0),
                                          sensor_noise=SensorNoiseSpec(seed=9))).step(
            SensorSample(4.0, 0.1, 0.2, 5.0e6, 5.1e6)).measured
        assert noisy_sample == list(expected)                                    # same model injector, same bits


GRAPH_SCENARIO = """\
name: graph_fault_classes
duration_s: 3.0
reference: {amplitude_deg: 10.0, frequency_hz: 0.15915494309189535}
sensor_noise: {seed: 21}
position_bias: {onset_s: 1.0, duration_s: 1.5, bias_deg: 8.0}
sensor_dropout: {onset_s: 2.0, duration_s: 0.05}
"""


@pytest.mark.graph
def test_lockstep_graph_with_noise_bias_and_dropout_equals_the_in_process_runner(tmp_path):
    from ehra_ros.offline import bag_analysis
    from ehra_ros.ros import contract
    from ehra_ros.offline.bag_analysis import read_bag
    from ehra_ros.ros.dds_env import localhost_ros_env, pick_free_domain_id

    scenario_file = tmp_path / 'graph_fault_classes.yaml'
    scenario_file.write_text(GRAPH_SCENARIO)
    bag = tmp_path / 'bag'
    started = time.monotonic()
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--scenario', str(scenario_file),
                             '--controller', 'abtsmc', '--bag', str(bag)],
                            env=localhost_ros_env(pick_free_domain_id()), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    recorded = read_bag(bag)
    reference = run(load_rig_config(str(scenario_file), 'abtsmc'))
    steps = len(reference.trace['time_s'])
    assert steps == 3000, time.monotonic() - started
    for topic in contract.STEP_TOPICS:
        assert recorded.counts[topic] == steps, topic                       # lockstep advanced through the dropout
    measured = recorded.series[bag_analysis.MEASURED]
    assert np.array_equal(measured[:, 1], reference.trace['measured_angle_rad'], equal_nan=True)
    dropped = np.all(np.isnan(measured[:, 1:]), axis=1)
    assert dropped.sum() == 50 and not np.isnan(measured[~dropped]).any()
    # Every channel of every measured sample equals the model injector's on the recorded raw samples.
    injector = FaultInjector(reference.config.scenario)
    replayed = np.array([list(injector.step(SensorSample(*row)).measured)
                         for row in recorded.series[bag_analysis.TRUTH][:, :5].tolist()])
    assert np.array_equal(measured, replayed, equal_nan=True)
    assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
    assert np.array_equal(recorded.series[bag_analysis.TRUTH][:, 1], reference.trace['true_angle_rad'])
    assert np.array_equal(recorded.series[bag_analysis.FAULT_ESTIMATE], reference.trace['fault_estimate_rad'])
    assert np.array_equal(recorded.series[bag_analysis.TRUTH_FAULTS][:, 1], reference.trace['true_sensor_fault_rad'])
    assert reference.trace['fault_flag'].any()                              # the 8 deg bias was flagged
