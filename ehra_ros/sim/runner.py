"""In-process lockstep runner: the same objects the nodes use, wired in one loop.

Per control period k (t_k = k T), in the order the node graph runs them:
  plant.sample -> injector.step -> nuio.update -> controller.compute -> plant.advance(u_k)
so a graph run in lockstep mode reproduces these numbers to the last bit.
"""
from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..model.config import RigConfig, load_rig_config
from ..model.plugins import SafeFdi, make_fdi
from ..model.plugins import run_label as plugin_run_label
from ..model.controllers import make_controller
from ..model.faults import FaultInjector
from ..model.metrics import RunMetrics, compute_metrics
from ..model.nuio_design import cached_design
from ..model.plant import EhraPlant, check_step

TRACE_FIELDS = ('time_s', 'true_angle_rad', 'true_velocity_rad_s', 'chamber_1_pressure_Pa',
                'chamber_2_pressure_Pa', 'reference_rad', 'measured_angle_rad', 'command_V', 'fault_flag',
                'estimated_angle_rad', 'fault_estimate_rad', 'true_sensor_fault_rad', 'leakage_coefficient',
                'true_disturbance_rad_s2', 'disturbance_estimate_rad_s2', 'leakage_estimate_rad_s3', 'sensor_isolation')


@dataclass
class RunResult:
    config: RigConfig
    trace: dict[str, np.ndarray]
    metrics: RunMetrics
    #: What went wrong inside the controller or a plugin FDI ('' if nothing): samples answered with
    #: the safe state instead of their own output (SafeController, model.plugins.SafeFdi).
    faults: str = ''


class Rig:
    """The four model objects of one run (also what each node builds its part from)."""

    def __init__(self, config: RigConfig):
        self.config = config
        period = config.control_period_s
        check_step(config.plant, period)
        self.plant = EhraPlant(config.plant, period)
        self.injector = FaultInjector(config.scenario)
        self.fdi = make_fdi(config)
        self.controller = make_controller(config.controller, period)
        self.steps = round(config.scenario.duration_s / period)


def run(config: RigConfig) -> RunResult:
    rig = Rig(config)
    plant, injector, nuio, controller = rig.plant, rig.injector, rig.fdi, rig.controller
    reference = config.scenario.reference
    rows = []
    append = rows.append
    for k in range(rig.steps):
        raw = plant.sample()
        measured, actuator, truth = injector.step(raw)
        fdi = nuio.update(measured)
        ref = reference(raw.time_s)
        u = controller.compute(measured, fdi, ref)
        append((raw.time_s, raw.angle_rad, raw.velocity_rad_s, raw.chamber_1_pressure_Pa, raw.chamber_2_pressure_Pa,
                ref[0], measured.angle_rad, u, fdi.fault_detected, fdi.estimated_angle_rad, fdi.fault_estimate_rad,
                truth.sensor_fault_rad, truth.leakage_coefficient, truth.disturbance_rad_s2,
                *controller.estimates(), controller.isolation()[0]))
        plant.advance(u, actuator)
    columns = np.array(rows, dtype=float).T if rows else np.zeros((len(TRACE_FIELDS), 0))
    trace = dict(zip(TRACE_FIELDS, columns))
    trace['fault_flag'] = trace['fault_flag'].astype(bool)
    return RunResult(config, trace, metrics_of(config, trace), fault_report(controller, nuio))


def fault_report(controller, fdi) -> str:
    """One line on the samples the controller or a plugin FDI failed ('' if none)."""
    parts = []
    if controller.output_faults:
        first = f' (first at {controller.first_fault})' if controller.first_fault else ''
        parts.append(f'{controller.output_faults} sample(s) without a finite float command{first}: held, then 0 V, '
                     'the controller rebuilt')
    if isinstance(fdi, SafeFdi) and fdi.faults:
        parts.append(f'{fdi.faults} sample(s) where the FDI failed (first at {fdi.first_fault}): invalid samples')
    return '; '.join(parts)


_SENSOR_FAULT_ONSET = object()


def metrics_of(config: RigConfig, trace, sensor_fault_onset_s=_SENSOR_FAULT_ONSET) -> RunMetrics:
    """The run's metrics; false alarms and detection count from ``sensor_fault_onset_s`` [s]
    (default: the scenario's sensor_fault onset, None without one)."""
    if sensor_fault_onset_s is _SENSOR_FAULT_ONSET:
        fault = config.scenario.sensor_fault
        sensor_fault_onset_s = None if fault is None else fault.onset_s
    return compute_metrics(
        time_s=trace['time_s'], true_angle_rad=trace['true_angle_rad'], reference_rad=trace['reference_rad'],
        command_V=trace['command_V'], fault_flag=trace['fault_flag'], fault_estimate_rad=trace['fault_estimate_rad'],
        true_sensor_fault_rad=trace['true_sensor_fault_rad'], sample_period_s=config.control_period_s,
        sensor_fault_onset_s=sensor_fault_onset_s, scenario_name=config.scenario.name,
        controller=run_label(config))


def run_label(config: RigConfig) -> str:
    """The name a run is reported under: its controller, and its FDI when that is not our NUIO."""
    return plugin_run_label(config.controller.controller_type, config.fdi_type)


def run_case(scenario: str, controller_type: str, control_period_s: float | None = None) -> RunResult:
    return run(load_rig_config(scenario, controller_type, control_period_s))


def map_runs(function, jobs, workers: int | None = None, progress=None, start_method: str | None = None) -> list:
    """``[function(job) for job in jobs]``, in order, over worker processes (default: one per
    core; in this process for one worker or one job).  ``function`` must be a top-level
    function (picklable); ``progress(done, total)`` is called after each result.  The NUIO
    design is solved here first, so the workers only read it from the cache.  ``start_method``
    'spawn' keeps a caller that runs other threads (rclpy, a test runner) from forking them."""
    jobs = list(jobs)
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    results = []

    def collect(outcomes):
        for outcome in outcomes:
            results.append(outcome)
            if progress is not None:
                progress(len(results), len(jobs))

    if workers <= 1 or len(jobs) <= 1:
        collect(map(function, jobs))
    else:
        cached_design(load_rig_config().nuio_design)
        context = multiprocessing.get_context(start_method) if start_method else None
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            collect(pool.map(function, jobs))
    return results
