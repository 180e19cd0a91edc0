"""Bags that miss their first steps or a whole signal (a recording that began late, a signal
no node ever sent): `ehra analyze` and `ehra replay-fdi` analyse what is there with a note
naming what is missing and from when, or say in one line why they cannot; never a numpy
warning or a traceback."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehra_ros.offline.bag_analysis import COMMAND, TRUTH, read_bag, run_metrics
from ehra_ros.model.parameters import DEG
from ehra_ros.ros import contract

import synthetic_bags as known

ROOT = Path(__file__).resolve().parents[1]
ALL_STEP_TOPICS = tuple(contract.STEP_TOPICS) + (contract.CLOCK,)
LATE_START = 285   # of known.STEPS = 300: the recording began at t = 2.85 s


def _drop(topics, steps) -> list[tuple[str, int]]:
    return [(topic, k) for topic in topics for k in steps]


def _analyze(*bags: Path) -> subprocess.CompletedProcess:
    """`ehra analyze` in a process of its own, so numpy's warnings reach its stderr as a user sees them."""
    return subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'analyze', *map(str, bags)], capture_output=True,
                          text=True, timeout=120, env=dict(os.environ, PYTHONWARNINGS='default'))


def _clean(result: subprocess.CompletedProcess) -> None:
    assert 'Traceback' not in result.stderr and 'Warning' not in result.stderr, result.stderr


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('partial')
    return {
        'full': known.write_known_run(root / 'full'),
        'late': known.write_known_run(root / 'late', drop=_drop(ALL_STEP_TOPICS, range(LATE_START))),
        'no_command': known.write_known_run(root / 'no_command', drop=_drop([contract.VALVE_COMMAND],
                                                                           range(known.STEPS))),
        'no_flag': known.write_known_run(root / 'no_flag', drop=_drop([contract.FAULT_FLAG], range(known.STEPS))),
        'no_truth': known.write_known_run(root / 'no_truth', drop=_drop([contract.RAW_JOINT_STATE],
                                                                       range(known.STEPS + 1))),
        'nothing': known.write_known_run(root / 'nothing', drop=_drop(ALL_STEP_TOPICS, range(known.STEPS + 1))),
    }


def test_a_bag_missing_its_first_steps_is_analysed_from_its_first_step_with_a_note(bags):
    """Before: numpy's "Mean of empty slice" warning, then `ValueError: zero-size array to
    reduction operation maximum which has no identity`."""
    result = _analyze(bags['late'])
    _clean(result)
    assert result.returncode == 0, result.stderr
    start_s = LATE_START * known.PERIOD_S
    assert f'misses its first {LATE_START} step(s) (t < {start_s:.6g} s' in result.stderr, result.stderr
    run = read_bag(bags['late'])
    metrics = run_metrics(run)
    assert metrics.samples == known.STEPS - LATE_START
    # The same figures as the complete bag's over the same steps.
    full = read_bag(bags['full'])
    truth = full.series[TRUTH][LATE_START:known.STEPS]
    error_deg = (truth[:, 1] - truth[:, 5]) / DEG
    assert metrics.l2_error_deg == pytest.approx(float(np.sqrt(np.mean(error_deg ** 2))), rel=1e-12)
    assert metrics.max_abs_command_V == pytest.approx(np.abs(full.series[COMMAND][LATE_START:known.STEPS]).max())


def test_a_bag_without_any_command_is_analysed_and_says_so(bags):
    """Before: `lacks the step signal(s) command_V`, no metrics at all."""
    result = _analyze(bags['no_command'])
    _clean(result)
    assert result.returncode == 0, result.stderr
    assert f'holds no {contract.VALVE_COMMAND} at all' in result.stderr, result.stderr
    metrics, full = run_metrics(read_bag(bags['no_command'])), run_metrics(read_bag(bags['full']))
    assert np.isnan(metrics.max_abs_command_V)   # left out, not read as 0 V
    assert metrics.l2_error_deg == full.l2_error_deg and metrics.detection_time_s == full.detection_time_s


def test_a_bag_without_any_fault_flag_reports_no_detection_and_says_so(bags):
    result = _analyze(bags['no_flag'])
    _clean(result)
    assert result.returncode == 0 and f'holds no {contract.FAULT_FLAG} at all' in result.stderr, result.stderr
    metrics = run_metrics(read_bag(bags['no_flag']))
    assert metrics.detection_time_s is None and metrics.false_alarms_before_onset == 0


@pytest.mark.parametrize('name', ['no_truth', 'nothing'])
def test_a_bag_without_the_true_state_is_one_line_why_not(bags, name):
    result = _analyze(bags[name])
    _clean(result)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and len(lines) == 1, result.stderr
    assert lines[0].startswith('ehra analyze: error:') and 'holds no true state' in lines[0], lines


@pytest.mark.graph
def test_replay_fdi_of_a_bag_missing_its_first_steps_analyses_what_is_there(tmp_path, ros_domain_id):
    """The replayed bag starts where the recording did; its analysis says so (before: the
    replay's analysis ended in numpy's warning and a ValueError)."""
    from ehra_ros.offline.fdi_replay import replay_fdi

    first = 200
    bag = known.write_known_run(tmp_path / 'late', drop=_drop(ALL_STEP_TOPICS, range(first)),
                                scenario_file=str(ROOT / 'config' / 'scenarios' / 'case2.yaml'))
    out = tmp_path / 'replayed'
    replay_fdi(bag, out, rate=2.0, timeout_s=120)   # stops its processes itself, also on failure
    result = _analyze(out)
    _clean(result)
    assert result.returncode == 0, result.stderr
    assert f'misses its first {first} step(s)' in result.stderr, result.stderr
    assert run_metrics(read_bag(out)).samples == known.STEPS - first


def test_replay_fdi_of_a_bag_without_measured_readings_is_one_line(tmp_path, capsys):
    from ehra_ros.cli.main import main as ehra_main

    bag = known.write_known_run(tmp_path / 'no_measured', drop=_drop(contract.MEASURED_SENSOR_TOPICS,
                                                                     range(known.STEPS)))
    assert ehra_main(['replay-fdi', str(bag), str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'the FDI has nothing to replay' in err[0], err
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'out.logs').exists()


@pytest.mark.graph
def test_replay_fdi_says_in_one_line_when_the_fdi_cannot_start(tmp_path, capsys, ros_domain_id):
    """Before: the player waited its 60 s for the dead fdi, then printed its log's tail."""
    import time

    from ehra_ros.cli.main import main as ehra_main

    bag = known.write_known_run(tmp_path / 'run', scenario_file=str(tmp_path / 'no_such_scenario.yaml'))
    started = time.monotonic()
    assert ehra_main(['replay-fdi', str(bag), str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'the fdi exited with 2' in err[0] and 'no_such_scenario.yaml' in err[0], err
    assert time.monotonic() - started < 45
