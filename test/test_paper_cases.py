"""Paper Sec. IV case 1 against our numbers, the CLI's JSON, and the shipped config files."""
import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.model.config import (config_dir, controller_config_from, dataclass_defaults, load_rig_config,
                                   read_flat, section)
from ehra_ros.model.controllers import BacksteppingParameters, ControllerConfig, FlowFtcParameters, PidParameters
from ehra_ros.model.isolation import IsolationParameters
from ehra_ros.model.metrics import PAPER_L2_DEG
from ehra_ros.model.nuio_design import NuioDesignParameters
from ehra_ros.model.observer import FdiParameters
from ehra_ros.model.parameters import DEG, PlantParameters
from ehra_ros.sim.runner import run
from ehra_ros.model.scenario import scenario_from_dict
from helpers import closed_form_sensor_fault  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NUIO_CONTROLLERS = ('pidc', 'tsmc', 'abtsmc')


@pytest.fixture(scope='module')
def case1(paper_runs):
    return {c: paper_runs[(1, c)] for c in ('pid',) + NUIO_CONTROLLERS}


def test_pid_case_1_matches_the_paper(case1):
    metrics = case1['pid'].metrics
    assert metrics.case == 1 and metrics.paper_l2_error_deg == 8.56
    assert metrics.l2_error_deg == pytest.approx(8.56, rel=0.05)
    # PID follows the faulty sensor for good: the true angle settles ~10 deg below the reference.
    trace = case1['pid'].trace
    late = trace['time_s'] > 12.0
    offset = np.mean(trace['true_angle_rad'][late] - trace['reference_rad'][late]) / DEG
    assert offset == pytest.approx(-10.0, abs=0.5)


@pytest.mark.parametrize('controller', NUIO_CONTROLLERS)
def test_nuio_controllers_case_1_l2(case1, controller):
    """L2 in (0.3, 1.0) deg: far better than PID, but above the paper's 0.24-0.43 deg.

    Between the onset (4 s) and the detection (|f_s_hat| >= 5 deg, ~4.63 s) eq 23 feeds the
    controller y1 = q + f_s, so it drives q to q_d - f_s: the TRUE error is ~ -f_s, rising from 0
    to the 5 deg threshold.  That window alone contributes sqrt(int f_s^2 dt / 20 s) ~ 0.44 deg to
    L2 over the 20 s run, so no controller that uses eq 23 with chi = 5 deg can reach < 0.3 deg.
    """
    result = case1[controller]
    metrics = result.metrics
    assert metrics.paper_l2_error_deg == PAPER_L2_DEG[1][controller]
    assert 0.3 < metrics.l2_error_deg < 1.0
    assert metrics.l2_error_deg < 0.15 * case1['pid'].metrics.l2_error_deg
    trace = result.trace
    t = trace['time_s']
    error = (trace['true_angle_rad'] - trace['reference_rad']) / DEG
    window = (t >= 4.0) & (t < metrics.detection_time_s)
    contribution = math.sqrt(np.sum(error[window] ** 2) / len(t))
    assert contribution > 0.3
    # ... and it is the fault itself: e ~ -f_s inside the window, lagging it by the closed loop's
    # ~1/k1 response (0.3-0.5 deg behind on the ~8 deg/s fault ramp).
    spec = result.config.scenario.sensor_fault
    fault_deg = closed_form_sensor_fault(spec, t[window]) / DEG
    assert np.corrcoef(error[window], -fault_deg)[0, 1] > 0.95
    assert -5.1 < -fault_deg[-1] < error[window][-1] < -4.0
    predicted = math.sqrt(np.sum(fault_deg ** 2) / len(t))        # if q followed y1 without lag
    assert 0.7 * predicted < contribution < predicted
    # Outside the window the tracking is good (this is what the paper's numbers reflect).
    rest = math.sqrt(np.sum(error[~window] ** 2) / len(t))
    assert rest < 0.75
    assert math.sqrt(contribution ** 2 + rest ** 2) == pytest.approx(metrics.l2_error_deg, rel=1e-9)


def test_cli_sim_json(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')]))
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'sim', '--case', '1', '--controller', 'pid',
                           '--json'], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert isinstance(rows, list) and len(rows) == 1
    row = rows[0]
    required = {'case': int, 'controller': str, 'l2_error_deg': float, 'paper_l2_error_deg': float,
                'iae_deg_s': float, 'max_abs_error_deg': float, 'detection_time_s': float,
                'max_abs_command_V': float}
    for name, kind in required.items():
        assert isinstance(row[name], kind), name
    assert row['case'] == 1 and row['controller'] == 'pid' and row['paper_l2_error_deg'] == 8.56
    assert row['l2_error_deg'] == pytest.approx(8.56, rel=0.05)
    assert 4.0 < row['detection_time_s'] < 5.0
    assert 0.0 < row['max_abs_command_V'] <= 10.0
    # IAE = int |e| dt >= L2^2 T / max|e| (Cauchy-Schwarz-type bound) and <= max|e| T.
    assert row['l2_error_deg'] <= row['max_abs_error_deg']
    assert row['l2_error_deg'] ** 2 * 20.0 / row['max_abs_error_deg'] <= row['iae_deg_s'] <= \
        row['max_abs_error_deg'] * 20.0


def test_cli_rejects_bad_configuration(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')]),
               EHRA_CONFIG_DIR=str(tmp_path))
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'sim', '--case', '1', '--json'], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert 'rig.yaml' in done.stderr and 'does not exist' in done.stderr


# --- config files vs dataclass defaults ---------------------------------------------------------

def _check_keys(flat, cls, prefix=''):
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(flat) - known)
    assert not unknown, f'{prefix}: keys {unknown} are not {cls.__name__} fields (silently ignored by the loader)'


def _check_values(flat, cls):
    defaults = dataclass_defaults(cls)
    for name, value in flat.items():
        default = defaults[name]
        if isinstance(default, tuple):
            value = tuple(value)
        assert value == pytest.approx(default, rel=1e-12) if isinstance(default, float) else value == default, name


def test_plant_yaml_matches_plant_parameters():
    flat = read_flat('plant')
    _check_keys(flat, PlantParameters, 'plant.yaml')
    assert set(flat) == set(dataclass_defaults(PlantParameters))       # every field is written out
    _check_values(flat, PlantParameters)
    assert load_rig_config('case1').plant == PlantParameters()


def test_controller_yaml_matches_the_defaults():
    flat = read_flat('controller')
    assert flat['controller_type'] == ControllerConfig().controller_type
    for prefix, cls in (('backstepping', BacksteppingParameters), ('pid', PidParameters),
                        ('flow_ftc', FlowFtcParameters), ('model', PlantParameters)):
        values = section(flat, prefix)
        _check_keys(values, cls, f'controller.yaml {prefix}')
        _check_values(values, cls)
    assert set(section(flat, 'backstepping')) == set(dataclass_defaults(BacksteppingParameters))
    assert set(section(flat, 'pid')) == set(dataclass_defaults(PidParameters))
    assert set(section(flat, 'flow_ftc')) == set(dataclass_defaults(FlowFtcParameters))
    assert set(section(flat, 'isolation')) == set(dataclass_defaults(IsolationParameters))
    _check_values(section(flat, 'isolation'), IsolationParameters)
    known_roots = {'controller_type', 'invalid_input_hold_s', 'computation_delay_steps', 'backstepping', 'pid',
                   'flow_ftc', 'isolation', 'model'}
    assert flat['invalid_input_hold_s'] == ControllerConfig().invalid_input_hold_s
    assert flat['computation_delay_steps'] == ControllerConfig().computation_delay_steps
    assert {k.split('.')[0] for k in flat} <= known_roots
    assert controller_config_from(flat) == ControllerConfig()


def test_fdi_yaml_matches_the_defaults():
    flat = read_flat('fdi')
    top = {k: v for k, v in flat.items() if '.' not in k}
    fdi_names = set(dataclass_defaults(FdiParameters))
    design_names = set(dataclass_defaults(NuioDesignParameters))
    assert top.pop('fdi_type') == 'nuio' == load_rig_config('case1').fdi_type      # ours (model.plugins: or a plugin)
    assert set(top) == fdi_names | design_names
    _check_values({k: v for k, v in top.items() if k in fdi_names}, FdiParameters)
    _check_values({k: v for k, v in top.items() if k in design_names}, NuioDesignParameters)
    model = section(flat, 'model')
    _check_keys(model, PlantParameters, 'fdi.yaml model')
    _check_values(model, PlantParameters)
    assert {k.split('.')[0] for k in flat} <= set(top) | {'model', 'fdi_type'}
    config = load_rig_config('case1')
    assert config.fdi == FdiParameters() and config.nuio_design == NuioDesignParameters()
    assert config.fdi_model == PlantParameters()


def test_rig_yaml():
    flat = read_flat('rig')
    assert flat['control_period_s'] == 1e-3
    assert (config_dir() / 'scenarios' / f'{flat["scenario"]}.yaml').is_file()


# --- the paper's 0.1 ms sample time --------------------------------------------------------------

def test_the_0_1_ms_control_period_runs_and_agrees_with_1_ms():
    quiet = scenario_from_dict({'name': 'short', 'duration_s': 2.0,
                                'reference': {'amplitude_deg': 10.0, 'frequency_hz': 1.0 / (2.0 * math.pi)}})
    results = {}
    for period in (1e-3, 1e-4):
        config = dataclasses.replace(load_rig_config('case1', 'abtsmc', period), scenario=quiet)
        results[period] = run(config)
    slow, fast = results[1e-3].metrics, results[1e-4].metrics
    assert slow.samples == 2000 and fast.samples == 20000
    assert fast.duration_s == pytest.approx(2.0) and slow.duration_s == pytest.approx(2.0)
    # Both track the 10 deg sine to a small fraction of a degree; the 1 ms loop's start-up
    # transient is less damped (0.15 vs 0.03 deg, see the report), so the match is absolute.
    assert fast.l2_error_deg < 0.1 and slow.l2_error_deg < 0.2
    assert abs(fast.l2_error_deg - slow.l2_error_deg) < 0.15
    for period, result in results.items():
        trace = result.trace
        late = trace['time_s'] >= 1.5
        assert np.abs(trace['true_angle_rad'][late] - trace['reference_rad'][late]).max() / DEG < 0.05
        assert np.abs(trace['command_V']).max() <= 10.0


# --- issue 13: the paper's controllers as their authors would tune them --------------------------

@pytest.fixture(scope='module')
def table_rows(paper_runs):
    """The rows of `ehra sim --table --json` at 1 ms (the same runs; the CLI's JSON is tested above)."""
    return {key: result.metrics.to_dict() for key, result in paper_runs.items()}


@pytest.mark.parametrize('case', (1, 2, 3))
def test_table_targets_at_1_ms(table_rows, case):
    rows = {controller: row for (c, controller), row in table_rows.items() if c == case}
    abtsmc = rows['abtsmc']
    assert abtsmc['l2_error_deg'] < rows['tsmc']['l2_error_deg']
    assert abtsmc['l2_error_deg'] < rows['pidc']['l2_error_deg']
    assert abtsmc['max_abs_error_after_recovery_deg'] <= 0.6
    assert rows['pidc']['l2_error_deg'] <= 0.66
    for controller in ('pidc', 'tsmc', 'abtsmc', 'flow_ftc'):
        assert rows[controller]['fault_flag_rises'] == 1, controller
    for row in rows.values():
        assert row['false_alarms_before_onset'] == 0
        assert row['max_abs_error_after_recovery_deg'] is not None
        assert 4.6 < row['detection_time_s'] < 4.65


def _disturbance_gain(result):
    """Least-squares gain of d_hat on d over 12-20 s (1: d_hat tracks d)."""
    trace = result.trace
    late = trace['time_s'] >= 12.0
    d, d_hat = trace['true_disturbance_rad_s2'][late], trace['disturbance_estimate_rad_s2'][late]
    return float(np.dot(d_hat, d) / np.dot(d, d))


def test_fig_7a_the_grid_rbf_tracks_the_disturbance_the_paper_layout_does_not(paper_runs):
    ours = paper_runs[(2, 'abtsmc')]
    assert 0.8 <= _disturbance_gain(ours) <= 1.2
    config = load_rig_config('case2', 'abtsmc')
    paper = dataclasses.replace(config.controller.backstepping, rbf_centre_layout='diagonal', rbf_weight_decay=0.1,
                                rbf_centres_deg=(-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0),
                                rbf_velocity_centres_deg_s=(-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0))
    literal = run(dataclasses.replace(config, controller=dataclasses.replace(config.controller, backstepping=paper)))
    assert _disturbance_gain(literal) < 0.3                    # a proportional term, not an estimate of d
    assert ours.metrics.l2_error_deg < literal.metrics.l2_error_deg


def test_cli_sim_runs_any_scenario_file_and_rejects_a_bad_one_in_one_line(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')]))
    good = tmp_path / 'mirrored.yaml'
    good.write_text('name: mirrored\nduration_s: 3.0\n'
                    'reference: {amplitude_deg: -8.0, frequency_hz: 0.2, offset_deg: -3.0, phase_deg: 30.0}\n'
                    'sensor_fault: {onset_s: 1.0, zeta_offset_deg_s: -10.0, zeta_amplitude_deg_s: -2.0, '
                    'zeta_phase_deg: 90.0}\n')
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'sim', '--scenario', str(good), '--controller',
                           'tsmc', '--control-period', '0.001', '--json'], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (row,) = json.loads(done.stdout)
    assert row['controller'] == 'tsmc' and row['case'] is None and row['samples'] == 3000
    assert row['fault_flag_rises'] == 1 and 1.0 < row['detection_time_s'] < 2.0
    bad = tmp_path / 'bad.yaml'
    bad.write_text(good.read_text().replace('phase_deg: 30.0', 'phase_deg: 900.0'))
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'sim', '--scenario', str(bad)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stdout == ''
    assert done.stderr.count('\n') == 1 and 'ehra sim: error:' in done.stderr and 'phase_deg' in done.stderr


def test_the_abtsmcs_input_gain_estimate_lowers_its_l2_in_every_paper_case(paper_runs):
    """docs/model_sensitivity.md: the option (input_gain_learning_rate, the value the study uses)
    does not cost the paper's table; the ABTSMC's L2 is lower with it in cases 1-3."""
    from ehra_ros.sim.sensitivity import VARIANTS

    kind, changes = VARIANTS['abtsmc_adaptive_gain']
    for case in (1, 2, 3):
        config = load_rig_config(f'case{case}', kind)
        gains = dataclasses.replace(config.controller.backstepping, **changes)
        adaptive = run(dataclasses.replace(config, controller=dataclasses.replace(config.controller,
                                                                                  backstepping=gains)))
        assert adaptive.metrics.l2_error_deg < paper_runs[(case, 'abtsmc')].metrics.l2_error_deg, case
