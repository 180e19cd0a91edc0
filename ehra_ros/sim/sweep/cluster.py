"""The sweep on a Dask cluster (``ehra sweep --dask-scheduler ADDRESS``).

The cluster runs the very shards the local pool would (``study.run_sweep`` cuts them, with the
cluster's worker threads in place of ``--workers``), through dask.distributed's
``concurrent.futures`` executor; the results come back in shard order, so the CSV is
byte-identical to a local run.  dask.distributed is an optional extra
(``pip install ehra_ros[dask]``): it is imported here, only when a cluster is asked for, and
nothing else in the sweep imports this module.

Every way this can fail before or during the run is a ``ClusterError`` with a one-line reason:
dask not installed, the scheduler not answering within the connect timeout (a timeout, never
a hang), no worker joining it, a worker whose shard code differs from ours, or a shard whose
workers kept dying (dask reruns a shard whose worker died on another worker, up to
``distributed.scheduler.allowed-failures`` times, default 3, then gives up on it).
"""
from __future__ import annotations

import asyncio
import hashlib
import importlib.metadata
from pathlib import Path

import numpy as np

from .study import SweepResult, run_sweep

DASK_EXTRA_HINT = 'install the dask extra: pip install ehra_ros[dask]'
#: [s] to reach the scheduler, and then for a first worker to be there.
DEFAULT_CONNECT_TIMEOUT_S = 10.0
_PACKAGE_DIR = Path(__file__).resolve().parents[2]
#: What a shard imports (run_shard: the model and the simulation); its bits decide the results.
SHARD_CODE_DIRS = ('model', 'sim')


class ClusterError(RuntimeError):
    """Why the sweep cannot run, or stopped, on the cluster (one line)."""


def _distributed():
    try:
        import distributed
    except ImportError as error:
        raise ClusterError(f'dask.distributed is not importable ({error}): {DASK_EXTRA_HINT}') from None
    return distributed


def shard_code_identity() -> dict:
    """The ehra_ros version, a digest of the code a shard runs and the numpy version: the
    results are the local run's bits only where all three are ours (called on every worker)."""
    digest = hashlib.sha256()
    for path in sorted(p for name in SHARD_CODE_DIRS for p in (_PACKAGE_DIR / name).rglob('*.py')):
        digest.update(path.relative_to(_PACKAGE_DIR).as_posix().encode() + b'\0' + path.read_bytes())
    try:
        version = importlib.metadata.version('ehra_ros')
    except importlib.metadata.PackageNotFoundError:
        version = 'not installed'
    return {'ehra_ros': version, 'shard code': digest.hexdigest()[:12], 'numpy': np.__version__}


def connect(address: str, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S):
    """A Client of the scheduler at ``address`` (e.g. tcp://host:8786)."""
    distributed = _distributed()

    async def handshake():
        comm = await distributed.comm.connect(address, timeout=timeout_s)
        await comm.close()

    # Reached first with a bare comm: a Client whose constructor times out is left half-built
    # and its __del__ later blocks for seconds on a loop that is gone.
    try:
        asyncio.run(handshake())
    except (OSError, ValueError) as error:
        raise ClusterError(f'cannot reach the Dask scheduler at {address!r}: {error}') from None
    return distributed.Client(address, timeout=timeout_s, set_as_default=False)


def check_workers(client, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S, expected: dict | None = None) -> int:
    """Wait up to ``timeout_s`` for a worker; refuse any worker whose ``shard_code_identity``
    differs from ``expected`` (default: ours).  Returns the worker threads of the cluster."""
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except TimeoutError:
        raise ClusterError(f'no Dask worker joined the scheduler {client.scheduler.address} within {timeout_s:g} s '
                           f'(start some: dask worker {client.scheduler.address})') from None
    expected = expected or shard_code_identity()
    for worker, identity in sorted(client.run(shard_code_identity, on_error='return').items()):
        if isinstance(identity, BaseException):
            reason = ' '.join(str(identity).split())     # a remote traceback's text, on one line
            raise ClusterError(f'Dask worker {worker} cannot run shards ({reason}): it needs this ehra_ros, '
                               f'{DASK_EXTRA_HINT}')
        if identity != expected:
            differing = ', '.join(f'{k} {identity[k]} (here {expected[k]})' for k in expected
                                  if identity.get(k) != expected[k])
            raise ClusterError(f'Dask worker {worker} runs different code: {differing}; install this ehra_ros '
                               f'and numpy on every worker')
    return sum(client.nthreads().values())


def run_sweep_on_cluster(address: str, scenarios: int, seed: int, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                         **sweep_options) -> SweepResult:
    """``run_sweep(scenarios, seed, **sweep_options)`` with its shards on the cluster at ``address``:
    one shard per worker thread by default (at most MAX_SHARD_SCENARIOS scenarios each)."""
    distributed = _distributed()
    client = connect(address, connect_timeout_s)
    try:
        threads = check_workers(client, connect_timeout_s)
        # pure=False: no hashing of the (large) tasks for keys, and no reuse of another run's results.
        executor = client.get_executor(pure=False)
        try:
            return run_sweep(scenarios, seed, workers=threads, executor=executor, **sweep_options)
        except distributed.KilledWorker as error:
            raise ClusterError(f'a shard was lost: all {error.allowed_failures + 1} workers that ran it died (dask '
                               f'reruns it on another worker up to distributed.scheduler.allowed-failures = '
                               f'{error.allowed_failures} times); the last was {error.last_worker.address}: '
                               f'see its log') from None
        finally:
            executor.shutdown(wait=False)    # cancels the shards still queued (Ctrl-C, a lost shard)
    finally:
        client.close()
