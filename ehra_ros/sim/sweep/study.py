"""The Monte Carlo study: shards over an executor, FDI and tracking metrics, files, summary.

A shard is a ``ShardTask``: the seed, the scenario indices, the duration, the controllers and
the base configuration with the solved NUIO design (so a worker needs no config files, no
cvxpy and no cache).  The worker redraws its scenarios from (seed, index) and runs them
vectorised (``vectorised.run_lanes``).  ``run_sweep`` submits the shards to any
``concurrent.futures.Executor``: a local ``ProcessPoolExecutor`` by default, or a Dask
cluster's (``cluster.run_sweep_on_cluster``, ``ehra sweep --dask-scheduler``).

Metrics per (scenario, controller) lane, as model.metrics defines them for one run: L2 of the
TRUE angle error [deg] over the whole run, IAE, max |e|, max |u|; detection time (first flag
at or after the sensor-fault onset), pre-onset false alarms (rising edges), f_s_hat RMSE
after the onset.  Added here: the detection delay (detection - onset) [s] and the delay
after the true fault first reaches the threshold chi; missed detections (a sensor fault
and no flag by the end), split by whether the true |f_s| ever reached chi in the run;
false alarms on the fault-free scenarios (any flag in a run without any fault).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import Executor, FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ...model.config import RigConfig, load_rig_config
from ...model.metrics import controller_rank
from ...model.nuio_design import NuioDesign, cached_design
from ...model.plugins import NUIO, run_label
from ...model.isolation import ISOLATING_CONTROLLERS, expected_sensor
from .scenarios import NO_SENSOR_FAULT, POSITION_FAULT_CLASSES, SENSOR_FAULT_CLASSES, SweepRanges, generate_scenarios
from .vectorised import LANE_CONTROLLERS, LaneResults, run_lanes

#: Scenarios per shard at most: measured on this machine (2 cores, 2 MiB L2 each), 500
#: scenarios x 5 controllers per process ran fastest per lane (larger shards fall out of L2,
#: smaller ones pay numpy's per-call overhead on fewer lanes).
MAX_SHARD_SCENARIOS = 500
#: In-shard progress reports per shard.
PROGRESS_REPORTS = 100


@dataclass(frozen=True)
class ShardTask:
    shard: int
    seed: int
    indices: tuple
    duration_s: float
    controllers: tuple
    base: RigConfig
    design: NuioDesign
    ranges: SweepRanges = SweepRanges()
    #: The FDIs each controller runs with (a run of all lanes per FDI): 'nuio' and/or plugins.
    fdis: tuple = (NUIO,)


@dataclass
class ShardResult:
    shard: int
    scenario_rows: list          # SweepScenario.describe() per scenario, shard order
    lanes: LaneResults
    cpu_s: float                 # process CPU time of the shard [s]
    wall_s: float


def run_shard(task: ShardTask, progress_queue=None) -> ShardResult:
    """Draw and run one shard (top-level, so executors can pickle it)."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    scenarios = generate_scenarios(task.seed, task.indices, task.duration_s, task.base, task.ranges)
    steps = round(task.duration_s / task.base.control_period_s)
    every = max(1, steps // PROGRESS_REPORTS)
    parts = []
    for part, fdi in enumerate(task.fdis):
        report = None if progress_queue is None else (
            lambda done, total, offset=part * steps: progress_queue.put((task.shard, offset + done)))
        base = task.base if fdi == task.base.fdi_type else dataclasses.replace(task.base, fdi_type=fdi)
        lanes = run_lanes(scenarios, task.controllers, base, task.design, progress=report, progress_every=every)
        parts.append(dataclasses.replace(lanes, controllers=tuple(run_label(c, fdi) for c in lanes.controllers)))
    lanes = parts[0] if len(parts) == 1 else merge_lanes(parts)
    return ShardResult(task.shard, [sc.describe() for sc in scenarios], lanes,
                       time.process_time() - cpu0, time.perf_counter() - wall0)


def merge_lanes(parts: list[LaneResults]) -> LaneResults:
    """The LaneResults of runs of the same scenarios side by side (their controllers concatenated)."""
    first = parts[0]
    return dataclasses.replace(
        first, controllers=tuple(c for part in parts for c in part.controllers),
        metrics={name: np.concatenate([part.metrics[name] for part in parts], axis=1) for name in first.metrics},
        true_fault_crossing_s=np.concatenate([part.true_fault_crossing_s for part in parts], axis=1), trace=None)


class _LocalProgress:
    """The progress queue of an in-process run: updates the bar directly."""

    def __init__(self, done_steps: dict, bar):
        self.done_steps, self.bar = done_steps, bar

    def put(self, item) -> None:
        shard, done = item
        self.done_steps[shard] = done
        if self.bar:
            self.bar.update(sum(self.done_steps.values()))


class ProgressBar:
    """A text progress bar on stderr (carriage-return updates on a terminal, else every 10 %)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30):
        self.total, self.label, self.width = max(total, 1), label, width
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.start = time.perf_counter()
        self._last_draw, self._last_decile = 0.0, -1

    def update(self, done: int, force: bool = False) -> None:
        now = time.perf_counter()
        fraction = min(done / self.total, 1.0)
        decile = int(fraction * 10)
        if not force and (now - self._last_draw < 0.2 if self.tty else decile == self._last_decile):
            return
        self._last_draw, self._last_decile = now, decile
        elapsed = now - self.start
        eta = elapsed * (1.0 - fraction) / fraction if fraction > 0 else math.nan
        filled = int(round(self.width * fraction))
        text = (f'{self.label} [{"#" * filled}{"." * (self.width - filled)}] {100 * fraction:5.1f}% '
                f'{elapsed:6.1f} s elapsed, ETA {eta:6.1f} s')
        self.stream.write(('\r' + text) if self.tty else text + '\n')
        self.stream.flush()

    def close(self, done: int) -> None:
        self.update(done, force=True)
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


@dataclass
class SweepResult:
    seed: int
    scenarios: int
    duration_s: float
    control_period_s: float
    controllers: tuple
    threshold_deg: float
    rows: list                    # one dict per (scenario, controller), scenario order
    wall_s: float                 # the simulation, shards submitted to all returned [s]
    cpu_s: float                  # summed shard CPU time [s]
    workers: int
    shards: int
    end_stop_rad: tuple = field(default=(-math.inf, math.inf))

    def column(self, name: str, controller: str | None = None, where: Callable[[dict], bool] | None = None):
        return np.array([r[name] if r[name] is not None else np.nan for r in self.rows
                         if (controller is None or r['controller'] == controller) and (where is None or where(r))],
                        dtype=float)


def _shards(n: int, size: int) -> list[tuple]:
    return [tuple(range(start, min(start + size, n))) for start in range(0, n, size)]


def run_sweep(scenarios: int, seed: int, duration_s: float = 20.0, controllers: tuple | None = None,
              workers: int | None = None, executor: Executor | None = None, shard_scenarios: int | None = None,
              base: RigConfig | None = None, ranges: SweepRanges = SweepRanges(), progress: bool = True,
              progress_stream=None, fdis: tuple | None = None) -> SweepResult:
    """Run ``scenarios`` random scenarios of ``seed`` with every controller.

    ``executor``: any concurrent.futures.Executor (e.g. Dask's ``client.get_executor()``, see
    cluster.py; ``workers`` then only sizes the shards); by default a ProcessPoolExecutor with
    ``workers`` processes (1: in this process).
    """
    base = base or load_rig_config()
    controllers = tuple(controllers or LANE_CONTROLLERS)
    fdis = tuple(fdis or (base.fdi_type,))
    design = cached_design(base.nuio_design)
    workers = workers or os.cpu_count() or 1
    size = shard_scenarios or max(1, min(MAX_SHARD_SCENARIOS, math.ceil(scenarios / workers)))
    tasks = [ShardTask(i, seed, indices, duration_s, controllers, base, design, ranges, fdis)
             for i, indices in enumerate(_shards(scenarios, size))]
    steps = round(duration_s / base.control_period_s) * len(fdis)
    total = steps * len(tasks)
    bar = ProgressBar(total, f'sweep {scenarios} x {len(controllers)}', progress_stream) if progress else None
    done_steps = {t.shard: 0 for t in tasks}
    results: dict[int, ShardResult] = {}
    start = time.perf_counter()
    if executor is None and workers <= 1:
        local = _LocalProgress(done_steps, bar)
        for task in tasks:
            results[task.shard] = run_shard(task, local)
    else:
        own_pool = executor is None
        manager = queue = None
        if own_pool:
            import multiprocessing

            manager = multiprocessing.Manager()
            queue = manager.Queue()
            executor = ProcessPoolExecutor(max_workers=min(workers, len(tasks)))
        try:
            futures = {executor.submit(run_shard, task, queue): task.shard for task in tasks}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                if queue is not None:
                    while not queue.empty():
                        shard, done = queue.get_nowait()
                        done_steps[shard] = max(done_steps[shard], done)
                for future in finished:
                    result = future.result()
                    results[result.shard] = result
                    done_steps[result.shard] = steps
                if bar:
                    bar.update(sum(done_steps.values()))
        except BaseException:
            if own_pool:   # Ctrl-C or a failed shard: stop our own workers now, not after their shards
                for process in list(getattr(executor, '_processes', {}).values()):
                    process.terminate()
            raise
        finally:
            if own_pool:
                executor.shutdown(cancel_futures=True)
                manager.shutdown()
    wall = time.perf_counter() - start
    if bar:
        bar.close(total)
    rows = []
    for shard in sorted(results):
        rows.extend(lane_rows(results[shard], base.fdi.threshold_deg))
    p = base.plant
    return SweepResult(seed=seed, scenarios=scenarios, duration_s=duration_s, control_period_s=base.control_period_s,
                       controllers=tuple(run_label(c, fdi) for fdi in fdis for c in controllers),
                       threshold_deg=base.fdi.threshold_deg, rows=rows, wall_s=wall,
                       cpu_s=sum(r.cpu_s for r in results.values()), workers=1 if executor is None else workers,
                       shards=len(tasks),
                       # The plant's vane stops (inelastic: a lane that reaches one rests exactly on it).
                       end_stop_rad=(-p.end_stop_angle_rad, p.end_stop_angle_rad))


def _value(x):
    x = x.item() if hasattr(x, 'item') else x
    return None if isinstance(x, float) and not math.isfinite(x) else x


def lane_rows(result: ShardResult, threshold_deg: float) -> list[dict]:
    """One flat dict per (scenario, controller) of a shard: scenario description + metrics."""
    lanes = result.lanes
    rows = []
    for s, scenario_row in enumerate(result.scenario_rows):
        onset = scenario_row['sensor_fault_onset_s']
        for c, controller in enumerate(lanes.controllers):
            crossing = _value(lanes.true_fault_crossing_s[s, c])
            m = {name: _value(values[s, c]) for name, values in lanes.metrics.items()}
            detection = m['detection_time_s']
            has_fault = onset is not None
            position_fault = scenario_row['fault_class'] in POSITION_FAULT_CLASSES
            row = dict(scenario_row, controller=controller)
            row.update(m)
            row.update(
                true_fault_crossing_s=crossing,
                detection_delay_s=None if not has_fault or detection is None else detection - onset,
                delay_after_crossing_s=None if crossing is None or detection is None else detection - crossing,
                flagged=detection is not None,
                # Only position-reading faults are the NUIO's to flag (f_s_hat estimates an angle offset).
                missed_detection=position_fault and detection is None,
                false_alarm=(not has_fault and detection is not None),
                threshold_deg=threshold_deg)
            rows.append(row)
    return rows


# --------------------------------------------------------------------------- summary

def _quantiles(values: np.ndarray) -> str:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return f'{"-":>8} {"-":>8} {"-":>8} {"-":>8} {"-":>8}'
    q = np.quantile(v, (0.0, 0.5, 0.9, 0.99, 1.0))
    return ' '.join(f'{x:8.3f}' for x in q)


def summary_table(result: SweepResult) -> str:
    """Tracking and FDI summary per controller (printed by `ehra sweep`)."""
    controllers = sorted(result.controllers, key=controller_rank)
    low, high = result.end_stop_rad
    lines = [f'Monte Carlo sweep: seed {result.seed}, {result.scenarios} scenarios x {len(controllers)} controllers '
             f'x {result.duration_s:g} s at {result.control_period_s * 1e3:g} ms control',
             '',
             'Tracking: L2 of the true angle error over the whole run [deg] (model.metrics), quantiles over scenarios',
             f'{"controller":<12} {"min":>8} {"median":>8} {"p90":>8} {"p99":>8} {"max":>8} {"mean":>8} '
             f'{"end stop":>9} {"non-finite":>10}']
    for c in controllers:
        l2 = result.column('l2_error_deg', c)
        end = np.sum((result.column('min_angle_rad', c) <= low) | (result.column('max_angle_rad', c) >= high))
        bad = int(np.sum(result.column('finite', c) == 0))
        lines.append(f'{c:<12} {_quantiles(l2)} {np.nanmean(l2):8.3f} {int(end):9d} {bad:10d}')
    lines += end_stops_by_input_gain(result, controllers)
    faulty = lambda r: r['fault_class'] in POSITION_FAULT_CLASSES  # noqa: E731
    detectable = lambda r: faulty(r) and r['true_fault_crossing_s'] is not None  # noqa: E731
    fault_free = lambda r: bool(r['fault_free'])  # noqa: E731
    no_sensor = lambda r: r['fault_class'] == NO_SENSOR_FAULT and not r['fault_free']  # noqa: E731
    lines += ['',
              f'FDI (threshold chi = {result.threshold_deg:g} deg), position-sensor faults '
              f'({", ".join(POSITION_FAULT_CLASSES)}): detection delay after the onset [s], quantiles over detected',
              f'{"controller":<12} {"min":>8} {"median":>8} {"p90":>8} {"p99":>8} {"max":>8} '
              f'{"missed":>12} {"missed, |fs|>=chi":>18} {"pre-onset FA":>12} '
              f'{"FA fault-free":>14} {"FA act. only":>13}']
    for c in controllers:
        delays = result.column('detection_delay_s', c, faulty)
        n_faulty = len(delays)
        missed = int(np.sum(result.column('missed_detection', c, faulty)))
        n_detectable = len(result.column('missed_detection', c, detectable))
        missed_detectable = int(np.sum(result.column('missed_detection', c, detectable)))
        pre = int(np.sum(result.column('false_alarms_before_onset', c, faulty) > 0))
        free = result.column('false_alarm', c, fault_free)
        act = result.column('false_alarm', c, no_sensor)
        lines.append(f'{c:<12} {_quantiles(delays)} {f"{missed}/{n_faulty}":>12} '
                     f'{f"{missed_detectable}/{n_detectable}":>18} {f"{pre}/{n_faulty}":>12} '
                     f'{_rate(free):>14} {_rate(act):>13}')
    lines += ['', 'Per fault class (all controllers): runs flagged, missed of those whose true |f_s| reached chi, '
              'detection delay after the onset [s]',
              f'{"fault class":<22} {"runs":>6} {"flagged":>8} {"missed":>9} {"min":>8} {"median":>8} {"p90":>8} '
              f'{"p99":>8} {"max":>8}']
    classes = [NO_SENSOR_FAULT] + sorted(SENSOR_FAULT_CLASSES)
    for name in classes:
        of_class = [r for r in result.rows if r['fault_class'] == name]
        if not of_class:
            continue
        if name == NO_SENSOR_FAULT:
            label = 'none (actuator/free)'
        else:
            label = name if name in POSITION_FAULT_CLASSES else f'{name} (*)'
        flagged = sum(bool(r['flagged']) for r in of_class)
        reached = [r for r in of_class if r['true_fault_crossing_s'] is not None]
        missed = sum(r['detection_time_s'] is None for r in reached)
        delays = np.array([r['detection_delay_s'] for r in of_class if r['detection_delay_s'] is not None], dtype=float)
        lines.append(f'{label:<22} {len(of_class):6d} {flagged:8d} {f"{missed}/{len(reached)}":>9} '
                     f'{_quantiles(delays)}')
    lines.append('(*) not a position-reading fault: the NUIO is not meant to flag it (not counted as missed)')
    lines += isolation_summary(result)
    delays = result.column('delay_after_crossing_s', None, detectable)
    lines += ['', f'Delay after the true |f_s| first reaches chi [s] (all controllers): {_quantiles(delays)} '
              '(min median p90 p99 max)',
              f'Simulated {len(result.rows)} runs x {result.duration_s:g} s in {result.wall_s:.1f} s wall '
              f'({result.cpu_s:.1f} s CPU in {result.shards} shard(s), {result.workers} worker(s))']
    return '\n'.join(lines)


#: The controller-model k_t factor (controller / plant) that splits the end-stop count: the
#: backstepping laws divide by the modelled input gain, so an under-estimated k_t over-cancels
#: the hydraulic stiffness and runs the vane onto a stop (docs/model_sensitivity.md).
KT_STOP_BOUNDARY = 0.993
KT_FACTOR_COLUMN = 'model_factor.valve_gain_m3_s_V_sqrtPa'


def end_stops_by_input_gain(result: SweepResult, controllers) -> list[str]:
    """Per controller: runs on an end stop / runs, with the controller's k_t below and at or above
    KT_STOP_BOUNDARY of the plant's, and the fault-free runs of the latter."""
    if not result.rows or KT_FACTOR_COLUMN not in result.rows[0]:
        return []
    low, high = result.end_stop_rad

    def count(rows) -> str:
        return f"{sum(r['min_angle_rad'] <= low or r['max_angle_rad'] >= high for r in rows)}/{len(rows)}"

    b = KT_STOP_BOUNDARY
    lines = ['', f'End stops against the controller\'s model of k_t (controller / plant): runs on a stop / runs',
             f'{"controller":<12} {f"k_t < {b:g}":>12} {f"k_t >= {b:g}":>13} {"of them fault-free":>19}']
    for c in controllers:
        of_c = [r for r in result.rows if r['controller'] == c]
        under = [r for r in of_c if r[KT_FACTOR_COLUMN] < b]
        over = [r for r in of_c if r[KT_FACTOR_COLUMN] >= b]
        free = [r for r in over if r['fault_free']]
        lines.append(f'{c:<12} {count(under):>12} {count(over):>13} {count(free):>19}')
    return lines


def isolation_summary(result: SweepResult) -> list[str]:
    """Per fault class, for the controllers with an isolating estimator: runs, alarmed, isolated right /
    wrong, detection delay after the onset [s]; runs with no sensor fault count the false alarms."""
    isolating = [c for c in result.controllers if c in ISOLATING_CONTROLLERS]
    if not isolating:
        return []
    lines = ['', f'Sensor isolation ({", ".join(isolating)}, model.isolation): runs with an alarm, first isolation '
             'right / wrong, detection delay after the onset [s]',
             f'{"fault class":<22} {"runs":>6} {"alarmed":>8} {"right":>6} {"wrong":>6} {"min":>8} {"median":>8} '
             f'{"p90":>8} {"p99":>8} {"max":>8}']
    for name in [NO_SENSOR_FAULT] + sorted(SENSOR_FAULT_CLASSES):
        of_class = [r for r in result.rows if r['fault_class'] == name and r['controller'] in isolating]
        if not of_class:
            continue
        expected = expected_sensor(name, {})
        alarmed = [r for r in of_class if r['isolation_alarms']]
        right = sum(expected is not None and r['isolation_first'] == expected for r in of_class)
        wrong = sum(r['isolation_first'] not in (0, expected) for r in of_class)
        delays = np.array([r['isolation_first_alarm_s'] - r['sensor_fault_onset_s'] for r in alarmed
                           if r['sensor_fault_onset_s'] is not None], dtype=float)
        label = 'none (false alarms)' if name == NO_SENSOR_FAULT else name if expected is not None else f'{name} (*)'
        lines.append(f'{label:<22} {len(of_class):6d} {len(alarmed):8d} {right:6d} {wrong:6d} {_quantiles(delays)}')
    lines.append('(*) neither the encoder nor the velocity sensor is at fault: an isolation there is wrong')
    return lines


def _rate(flags: np.ndarray) -> str:
    if flags.size == 0:
        return '-'
    return f'{int(np.sum(flags))}/{flags.size} ({100.0 * np.mean(flags):.1f}%)'


# --------------------------------------------------------------------------- files

def write_results(result: SweepResult, out_dir: str | Path) -> list[Path]:
    """CSV of every lane (Parquet too if pyarrow is importable), summary text and meta JSON."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    columns = list(result.rows[0]) if result.rows else []
    path = out / 'sweep_results.csv'
    with path.open('w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in result.rows:
            writer.writerow({k: ('' if v is None else v) for k, v in row.items()})
    written.append(path)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        table = pa.Table.from_pylist(result.rows)
        pq.write_table(table, out / 'sweep_results.parquet')
        written.append(out / 'sweep_results.parquet')
    (out / 'sweep_summary.txt').write_text(summary_table(result) + '\n')
    written.append(out / 'sweep_summary.txt')
    meta = {k: getattr(result, k) for k in ('seed', 'scenarios', 'duration_s', 'control_period_s', 'threshold_deg',
                                             'wall_s', 'cpu_s', 'workers', 'shards')}
    meta['controllers'] = list(result.controllers)
    (out / 'sweep_meta.json').write_text(json.dumps(meta, indent=1) + '\n')
    written.append(out / 'sweep_meta.json')
    return written
