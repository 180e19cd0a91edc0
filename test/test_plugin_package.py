"""examples/my_pid_controller as a user publishes it: pip-installed (into a temporary target,
removed afterwards), its controller and FDI plugins named by their entry points only, run
through `ehra sim`, `ehra sweep`, the node graph (scripts/run_rig.sh) and `ehra analyze --compare`."""
from __future__ import annotations

import csv
import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / 'examples' / 'my_pid_controller'
CONTROLLER, FDI = 'ff_pid', 'residual'       # the entry points the package's setup.py registers
GRAPH_DURATION_S = 5.0


@pytest.fixture(scope='module')
def installed(tmp_path_factory):
    """``pip install --target`` of the example package; the target is on sys.path and PYTHONPATH
    while the module's tests run, and deleted after them."""
    target = tmp_path_factory.mktemp('site')
    build = tmp_path_factory.mktemp('build')
    shutil.copytree(EXAMPLE, build / 'my_pid_controller')     # the source tree stays clean of build files
    result = subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps', '--no-build-isolation',
                             '--no-index', '--target', str(target), str(build / 'my_pid_controller')],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert list(target.glob('my_pid_controller-*.dist-info/entry_points.txt'))
    sys.path.insert(0, str(target))
    import importlib

    importlib.invalidate_caches()
    yield target
    sys.path.remove(str(target))
    for name in [m for m in sys.modules if m == 'my_pid_controller' or m.startswith('my_pid_controller.')]:
        del sys.modules[name]
    shutil.rmtree(target)
    shutil.rmtree(build)


def environment(target: Path) -> dict:
    paths = [str(target)] + ([os.environ['PYTHONPATH']] if os.environ.get('PYTHONPATH') else [])
    return {**os.environ, 'PYTHONPATH': os.pathsep.join(paths)}


def test_the_entry_points_are_found_and_run_in_sim(installed, capsys):
    from ehra_ros.cli.main import main
    from ehra_ros.model import plugins

    assert plugins.load_class(CONTROLLER, plugins.CONTROLLER).__module__ == 'my_pid_controller.plugins'
    assert plugins.load_class(FDI, plugins.FDI).__name__ == 'ResidualFdi'
    assert main(['sim', '--case', '3', '--duration', '6', '--controller', CONTROLLER, '--fdi', FDI]) == 0
    out, err = capsys.readouterr()
    assert err == '' and f'{CONTROLLER}+{FDI}' in out
    row = next(line for line in out.splitlines() if line.strip().startswith(f'3 {CONTROLLER}+{FDI}'))
    detect = float(row.split()[5])
    assert 4.0 < detect < 5.0          # case 3's sensor fault (onset 4 s) detected by the plugin FDI


def test_a_small_sweep_local_and_on_dask_give_the_same_csv(installed, tmp_path, capsys):
    """The plugins beside ours: a local pool of 2 processes and a Dask LocalCluster (its worker
    processes import the plugins from the installed package) write the same CSV."""
    distributed = pytest.importorskip('distributed')
    from ehra_ros.cli.main import main

    args = ['sweep', '--scenarios', '4', '--seed', '3', '--duration', '1.0', '--no-progress', '--no-plots',
            '--controllers', 'pidc', CONTROLLER, '--fdi', 'nuio', FDI, '--shard-scenarios', '2']
    assert main(args + ['--workers', '2', '--out', str(tmp_path / 'local')]) == 0
    saved = os.environ.get('PYTHONPATH')
    os.environ['PYTHONPATH'] = environment(installed)['PYTHONPATH']   # the Dask workers' import path
    try:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                                      dashboard_address=None,
                                      scheduler_kwargs={'dashboard_address': '127.0.0.1:0'}) as local_cluster:
            assert main(args + ['--dask-scheduler', local_cluster.scheduler_address,
                                '--out', str(tmp_path / 'dask')]) == 0
    finally:
        if saved is None:
            del os.environ['PYTHONPATH']
        else:
            os.environ['PYTHONPATH'] = saved
    capsys.readouterr()
    local = (tmp_path / 'local' / 'sweep_results.csv').read_bytes()
    assert local == (tmp_path / 'dask' / 'sweep_results.csv').read_bytes()
    labels = {row['controller'] for row in csv.DictReader(open(tmp_path / 'local' / 'sweep_results.csv'))}
    assert labels == {'pidc', CONTROLLER, f'pidc+{FDI}', f'{CONTROLLER}+{FDI}'}


@pytest.mark.ros
@pytest.mark.graph
def test_the_graph_runs_the_plugins_to_the_bit_and_compare_labels_them(installed, tmp_path, case1_abtsmc_graph):
    """run_rig.sh with the plugins in our controller and FDI nodes: lockstep equals the in-process
    runner to the bit; `ehra analyze --compare` names the run by the plugins beside our ABTSMC."""
    from ehra_ros.model.config import load_rig_config
    from ehra_ros.offline import bag_analysis
    from ehra_ros.ros.dds_env import localhost_ros_env, pick_free_domain_id
    from ehra_ros.sim.runner import run

    bag = tmp_path / 'plugin_bag'
    env = {**environment(installed), **localhost_ros_env(pick_free_domain_id())}
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--case', '1', '--controller', CONTROLLER,
                             '--fdi', FDI, '--duration', str(GRAPH_DURATION_S), '--bag', str(bag)],
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f'{result.stdout[-2000:]}{result.stderr[-3000:]}'
    recorded = bag_analysis.read_bag(bag)
    config = load_rig_config('case1', CONTROLLER, fdi_type=FDI)
    reference = run(dataclasses.replace(config, scenario=dataclasses.replace(config.scenario,
                                                                             duration_s=GRAPH_DURATION_S)))
    assert reference.faults == ''
    truth = recorded.series[bag_analysis.TRUTH]
    assert np.array_equal(truth[:, 0], reference.trace['time_s'])
    assert np.array_equal(truth[:, 1], reference.trace['true_angle_rad'])
    assert np.array_equal(recorded.series[bag_analysis.COMMAND], reference.trace['command_V'])
    assert recorded.controller_type == f'{CONTROLLER}+{FDI}'
    compared = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'analyze', '--compare', str(bag),
                               str(case1_abtsmc_graph.bag)], env=env, capture_output=True, text=True, timeout=300)
    assert compared.returncode == 0, compared.stderr[-2000:]
    lines = compared.stdout.splitlines()
    assert any(f'{CONTROLLER}+{FDI}' in line for line in lines) and any('abtsmc' in line for line in lines)
