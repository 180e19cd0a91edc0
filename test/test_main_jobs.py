"""The README's jobs as a user runs them: scripts/run_rig.sh with its defaults (the main job) and
scripts/run_paper_table.sh; each printed table equals `ehra sim`'s for the same runs (lockstep
graph runs are bit-exact with the in-process runner)."""
from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import pytest

from ehra_ros.model.config import load_rig_config
from ehra_ros.model.metrics import format_table, table_order
from ehra_ros.ros.dds_env import localhost_ros_env, pick_free_domain_id
from ehra_ros.sim.runner import run

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.ros, pytest.mark.graph]

#: The paper table's controllers, in the script's order.
PAPER_TABLE_CONTROLLERS = ('pid', 'pidc', 'tsmc', 'abtsmc')
#: A short paper table: every case and controller, cheap enough for the graph tier.
SHORT_TABLE_DURATION_S = 0.5


def in_process_metrics(case: int, controller: str, duration_s: float | None = None):
    config = load_rig_config(f'case{case}', controller)
    if duration_s is not None:
        config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration_s))
    return run(config).metrics


def _script(*command: str, timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', *command], env=localhost_ros_env(pick_free_domain_id()), capture_output=True,
                          text=True, timeout=timeout_s, cwd=ROOT)


@pytest.mark.slow   # 20 s of simulated time in lockstep: one to two minutes on two cores
def test_the_readme_main_job_prints_the_in_process_table(tmp_path):
    """`scripts/run_rig.sh` as the README's main job (its defaults: case 3, ABTSMC, the scenario's
    20 s, lockstep), with only a bag path given: exit 0, the bag, and the table of `ehra sim`."""
    bag = tmp_path / 'main_job'
    result = _script(str(ROOT / 'scripts' / 'run_rig.sh'), '--bag', str(bag), timeout_s=900)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'ehra rig: case3, abtsmc, lockstep' in result.stderr, result.stderr[:1000]
    assert result.stdout.splitlines()[0] == f'bag: {bag}'
    expected = format_table([in_process_metrics(3, 'abtsmc')])
    assert expected in result.stdout, (expected, result.stdout[:2000])


def test_the_paper_table_script_prints_the_in_process_table(tmp_path):
    """`scripts/run_paper_table.sh DIR --duration S`: the twelve graph runs, then the table of
    their bags, which is `ehra sim`'s table of the same twelve runs."""
    directory = tmp_path / 'table'
    result = _script(str(ROOT / 'scripts' / 'run_paper_table.sh'), str(directory), '--duration',
                     str(SHORT_TABLE_DURATION_S), timeout_s=540)
    assert result.returncode == 0, result.stderr[-3000:]
    bags = sorted(p.name for p in directory.iterdir() if (p / 'metadata.yaml').exists())
    assert bags == sorted(f'case{case}_{controller}' for case in (1, 2, 3) for controller in PAPER_TABLE_CONTROLLERS)
    rows = sorted((in_process_metrics(case, controller, SHORT_TABLE_DURATION_S)
                   for case in (1, 2, 3) for controller in PAPER_TABLE_CONTROLLERS), key=table_order)
    expected = format_table(rows)
    assert result.stdout.startswith(expected), (expected, result.stdout[:3000])
