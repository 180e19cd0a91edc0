"""`ehra sweep --dask-scheduler`: the shards on a Dask cluster (a loopback LocalCluster here) give
the local pool's files byte for byte; the failures are one line each and never a hang."""
from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
import time

import pytest

from ehra_ros.cli.main import main
from ehra_ros.model.controllers import CONTROLLER_TYPES
from ehra_ros.sim.sweep.cluster import (DASK_EXTRA_HINT, ClusterError, check_workers, run_sweep_on_cluster,
                                        shard_code_identity)
from ehra_ros.sim.sweep.scenarios import SweepRanges
from ehra_ros.sim.sweep.study import write_results

#: Small enough that the whole file takes seconds: 6 scenarios x every controller x 0.3 s, 2 shards.
SWEEP_ARGS = ['sweep', '--scenarios', '6', '--seed', '3', '--duration', '0.3', '--no-plots', '--no-progress']
#: Reruns of a shard whose worker died before dask gives up on it (the scheduler's default is 3).
ALLOWED_FAILURES = 1
#: What differs between two runs of the same sweep: the timings.
TIMING_KEYS = ('wall_s', 'cpu_s')
#: A LocalCluster on loopback only; no dashboard, and the scheduler's HTTP server (health routes)
#: on a free port instead of 8787, which another cluster on this machine may hold.
LOOPBACK = dict(host='127.0.0.1', dashboard_address=None, scheduler_kwargs={'dashboard_address': '127.0.0.1:0'})


def _distributed():
    return pytest.importorskip('distributed', reason=f'optional: dask.distributed is not installed ({DASK_EXTRA_HINT})')


@pytest.fixture(scope='module')
def local_pool_out(tmp_path_factory):
    """The sweep over the local pool of two processes, before any cluster exists (the pool forks
    this process, and a LocalCluster's scheduler runs threads in it)."""
    out = tmp_path_factory.mktemp('local_pool')
    assert main(SWEEP_ARGS + ['--workers', '2', '--out', str(out)]) == 0
    return out


def _two_worker_cluster():
    """A LocalCluster of two worker processes x one thread on 127.0.0.1 (no traffic leaves the host)."""
    distributed = _distributed()
    import dask

    with dask.config.set({'distributed.scheduler.allowed-failures': ALLOWED_FAILURES}):   # read as the scheduler starts
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, **LOOPBACK) as cluster:
            yield cluster.scheduler_address


@pytest.fixture(scope='module')
def cluster_address(local_pool_out):
    """The module's cluster, for the tests that leave its workers as they found them."""
    yield from _two_worker_cluster()


@pytest.fixture
def own_cluster_address(local_pool_out):
    """A cluster of the test's own, for a test that kills workers (the nannies restart them, in
    their own time): the other tests find the module's two workers whatever the order."""
    yield from _two_worker_cluster()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _single_error_line(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('ehra sweep: error: '), lines
    return lines[0]


def test_the_cluster_writes_the_local_pool_files(local_pool_out, cluster_address, tmp_path):
    out = tmp_path / 'dask'
    assert main(SWEEP_ARGS + ['--dask-scheduler', cluster_address, '--out', str(out)]) == 0
    assert (out / 'sweep_results.csv').read_bytes() == (local_pool_out / 'sweep_results.csv').read_bytes()
    local, remote = (json.loads((d / 'sweep_meta.json').read_text()) for d in (local_pool_out, out))
    assert remote['workers'] == local['workers'] == 2 and remote['shards'] == local['shards'] == 2
    for meta in (local, remote):
        for key in TIMING_KEYS:
            del meta[key]
    assert remote == local
    # The summary's last line is the wall and CPU time.
    local_summary, remote_summary = ((d / 'sweep_summary.txt').read_text().splitlines() for d in (local_pool_out, out))
    assert remote_summary[:-1] == local_summary[:-1]
    with (out / 'sweep_results.csv').open(newline='') as handle:
        assert len(list(csv.DictReader(handle))) == 6 * len(CONTROLLER_TYPES)


def test_workers_with_other_code_are_refused(cluster_address):
    distributed = _distributed()
    with distributed.Client(cluster_address, set_as_default=False) as client:
        assert check_workers(client, timeout_s=5.0) == 2
        other = dict(shard_code_identity(), numpy='0.0')
        with pytest.raises(ClusterError, match=r'runs different code: numpy .* \(here 0\.0\); install this ehra_ros'):
            check_workers(client, timeout_s=5.0, expected=other)


def _unpickled(pid: int, marker: str | None):
    """In the scheduler (this process, ``pid``) the argument stays what it is, for the workers.  On a
    worker it kills that worker: every time without a ``marker``, else only the first one (the one
    that creates the marker file) and afterwards it is the default ranges."""
    if os.getpid() == pid:
        return _KillsWorkers(pid, marker)
    if marker is None:
        os._exit(1)
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return SweepRanges()
    os._exit(1)


class _KillsWorkers:
    """A shard's ``ranges`` whose unpickling on a worker kills the worker process (see _unpickled)."""

    def __init__(self, pid: int, marker: str | None = None):
        self.pid, self.marker = pid, marker

    def __reduce__(self):
        return _unpickled, (self.pid, self.marker)


def test_a_worker_that_dies_costs_a_rerun_not_the_results(local_pool_out, own_cluster_address, tmp_path):
    """The first worker to unpickle a shard dies; dask reruns that shard on another worker and the
    CSV is still the local pool's, byte for byte."""
    result = run_sweep_on_cluster(own_cluster_address, 6, 3, duration_s=0.3, progress=False,
                                  ranges=_KillsWorkers(os.getpid(), str(tmp_path / 'a worker died')))
    assert (tmp_path / 'a worker died').exists()
    write_results(result, tmp_path)
    assert (tmp_path / 'sweep_results.csv').read_bytes() == (local_pool_out / 'sweep_results.csv').read_bytes()


def test_a_shard_whose_workers_all_die_stops_the_sweep_in_one_line(own_cluster_address):
    """Dask reruns a shard whose worker died on another, ALLOWED_FAILURES times, then gives up: one
    line says so."""
    with pytest.raises(ClusterError, match=rf'a shard was lost: all {ALLOWED_FAILURES + 1} workers that ran it died '
                                           rf'.*\.allowed-failures = {ALLOWED_FAILURES} times\); the last was tcp://'):
        run_sweep_on_cluster(own_cluster_address, 2, 0, duration_s=0.1, controllers=('pid',), progress=False,
                             ranges=_KillsWorkers(os.getpid()))


def _unreachable_scheduler(capsys) -> float:
    """Seconds `ehra sweep` takes to refuse a scheduler nobody listens at (--dask-timeout 1),
    checked to end with status 2 and one error line."""
    _distributed()
    started = time.perf_counter()
    status = main(SWEEP_ARGS + ['--dask-scheduler', f'tcp://127.0.0.1:{_free_port()}', '--dask-timeout', '1'])
    elapsed = time.perf_counter() - started
    assert status == 2
    assert 'cannot reach the Dask scheduler at' in _single_error_line(capsys)
    return elapsed


@pytest.mark.timeout(60)
def test_an_unreachable_scheduler_is_one_error_line(capsys):
    _unreachable_scheduler(capsys)


@pytest.mark.timing
def test_an_unreachable_scheduler_is_a_timeout_not_a_hang(capsys):
    assert _unreachable_scheduler(capsys) < 10.0


def test_a_scheduler_without_workers_is_a_timeout_not_a_hang(capsys):
    distributed = _distributed()
    with distributed.LocalCluster(n_workers=0, **LOOPBACK) as empty:
        assert main(SWEEP_ARGS + ['--dask-scheduler', empty.scheduler_address, '--dask-timeout', '1']) == 2
    assert f'no Dask worker joined the scheduler {empty.scheduler_address} within 1 s' in _single_error_line(capsys)


def test_without_dask_the_error_names_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, 'distributed', None)     # `import distributed` raises ImportError
    assert main(SWEEP_ARGS + ['--dask-scheduler', 'tcp://127.0.0.1:8786']) == 2
    assert _single_error_line(capsys).endswith(DASK_EXTRA_HINT)


def test_the_sweep_imports_dask_only_for_a_cluster():
    probe = ('import sys, ehra_ros.cli, ehra_ros.sim.sweep.study, ehra_ros.sim.sweep.cluster; '
             'print(sorted(m for m in sys.modules if m.split(".")[0] in ("dask", "distributed")))')
    imported = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True, check=True)
    assert imported.stdout.strip() == '[]'


def test_workers_and_a_scheduler_are_exclusive(capsys):
    assert main(SWEEP_ARGS + ['--dask-scheduler', 'tcp://127.0.0.1:8786', '--workers', '2']) == 2
    assert '--workers sizes the local pool' in _single_error_line(capsys)
