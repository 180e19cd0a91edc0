"""The paper's Figs. 3-7 from recorded bags, as PNG files (matplotlib, Agg backend).

* Fig. 3 (per bag): NUIO sensor-fault estimate vs the true fault with the threshold chi,
  the fault flag, and the estimated vs true vs measured angle.
* Figs. 4-6 (per case, 2+ controllers): tracking, tracking error (full scale and a zoom
  without the PID) and valve command of the controllers overlaid.
* Fig. 7 (runs with controller estimates, i.e. ABTSMC): mismatched disturbance d vs its
  RBF-network estimate d_hat, and the leakage fault f_a of eq 9 vs f_a_hat.

Every axis carries its unit; fault onsets (dashed) and the detection (dotted) are marked.
matplotlib is imported only when a figure is made.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .bag_analysis import (BagError, RecordedRun, detection_threshold_deg, fault_onsets_s,
                           run_metrics, step_series)
from ..model.leakage_truth import plant_parameters_from_run_info, true_leakage_fault_rad_s3
from ..model.metrics import controller_rank
from ..model.parameters import DEG

CONTROLLER_LABELS = {'pid': 'PID', 'pidc': 'PIDC', 'tsmc': 'TSMC', 'abtsmc': 'ABTSMC (proposed)'}
CONTROLLER_COLOURS = {'pid': 'tab:orange', 'pidc': 'tab:green', 'tsmc': 'tab:purple', 'abtsmc': 'tab:blue',
                      'flow_ftc': 'tab:red', 'isolating_ftc': 'tab:olive'}
#: Colours of the runs labelled by a user's node (``run_rig.sh --external``), in turn.
EXTERNAL_COLOURS = ('tab:cyan', 'tab:brown', 'tab:pink', 'tab:gray', 'gold')
ONSET_STYLES = {'sensor_fault': dict(color='0.25', linestyle='--', linewidth=1.1),
                'disturbance': dict(color='tab:brown', linestyle='--', linewidth=1.1),
                'leakage': dict(color='tab:pink', linestyle='-.', linewidth=1.3)}
OTHER_ONSET_STYLE = dict(color='0.5', linestyle='--', linewidth=1.0)
DETECTION_STYLE = dict(color='tab:red', linestyle=':', linewidth=1.6)
FIGURE_DPI = 120
PAPER_FIGURE_OF_CASE = {1: 4, 2: 5, 3: 6}
COMMAND_MEAN_WINDOW_S = 0.02


def moving_mean(values: np.ndarray, window_s: float, sample_period_s: float) -> np.ndarray:
    """Centred moving mean over ``window_s`` (same length; shorter windows at the ends)."""
    n = max(1, int(round(window_s / sample_period_s)))
    kernel = np.ones(n)
    return np.convolve(values, kernel, mode='same') / np.convolve(np.ones_like(values), kernel, mode='same')


def pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _mark_events(fig, axes, onsets: dict[str, float], detection_s: float | None) -> None:
    """Vertical lines at the fault onsets and the detection on each of ``axes``, explained in
    one legend under the figure (keeps the axes' own legends for the signals)."""
    from matplotlib.lines import Line2D

    handles = []
    for name, onset in sorted(onsets.items(), key=lambda item: item[1]):
        style = ONSET_STYLES.get(name, OTHER_ONSET_STYLE)
        for ax in axes:
            ax.axvline(onset, **style)
        handles.append(Line2D([], [], **style, label=f'{name.replace("_", " ")} onset ({onset:g} s)'))
    if detection_s is not None:
        for ax in axes:
            ax.axvline(detection_s, **DETECTION_STYLE)
        handles.append(Line2D([], [], **DETECTION_STYLE, label=f'sensor fault detected ({detection_s:.3f} s)'))
    if handles:
        fig.legend(handles=handles, loc='outside lower center', ncol=len(handles), fontsize=9, frameon=False)


def _finish(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=FIGURE_DPI)
    pyplot().close(fig)
    return path


class _Derived:
    """Each run's step series and metrics, computed once for all the figures of one call."""

    def __init__(self):
        self._series, self._metrics = {}, {}

    def series(self, run: RecordedRun):
        if id(run) not in self._series:
            self._series[id(run)] = (run, step_series(run))      # the run kept: its id stays unique
        return self._series[id(run)][1]

    def metrics(self, run: RecordedRun):
        if id(run) not in self._metrics:
            self._metrics[id(run)] = (run, run_metrics(run))
        return self._metrics[id(run)][1]


def _title_of(run: RecordedRun) -> str:
    return f'{run.scenario.get("name", "?")}, {CONTROLLER_LABELS.get(run.controller_type, run.controller_type)}'


def figure_3(run: RecordedRun, path: Path, derived: _Derived | None = None) -> Path:
    """Fig. 3: fault estimation (a), fault flag (b), estimated vs true vs measured angle (c)."""
    derived = derived or _Derived()
    s = derived.series(run)
    if s.fault_estimate_rad is None or s.fault_flag is None or s.estimated_angle_rad is None:
        raise BagError(f'bag {run.path} lacks the fdi topics needed for Fig. 3')
    metrics = derived.metrics(run)
    onsets = {k: v for k, v in fault_onsets_s(run).items() if k == 'sensor_fault'}
    threshold = detection_threshold_deg(run)
    plt = pyplot()
    fig, (ax_a, ax_b, ax_c) = plt.subplots(3, 1, figsize=(9, 8.5), sharex=True,
                                           gridspec_kw={'height_ratios': [3, 1.2, 3]}, layout='constrained')
    t = s.time_s
    if s.true_sensor_fault_rad is not None:
        ax_a.plot(t, s.true_sensor_fault_rad / DEG, color='k', linewidth=2.2, label='true fault $f_s$')
    ax_a.plot(t, s.fault_estimate_rad / DEG, color='tab:red', linewidth=1.3, label=r'NUIO estimate $\hat f_s$')
    if threshold is not None:
        ax_a.axhline(threshold, color='tab:gray', linewidth=0.9, linestyle='-.', label=rf'threshold $\chi$ = {threshold:g} deg')
        ax_a.axhline(-threshold, color='tab:gray', linewidth=0.9, linestyle='-.')
    ax_a.set_ylabel('position-sensor fault [deg]')
    ax_a.set_title('(a) sensor-fault estimation')
    ax_b.step(t, s.fault_flag.astype(float), where='post', color='tab:red', linewidth=1.5, label='fault flag')
    ax_b.set_ylim(-0.15, 1.15)
    ax_b.set_yticks([0, 1], ['0 healthy', '1 faulty'])
    ax_b.set_ylabel('flag [-]')
    ax_b.set_title(r'(b) fault flag ($|\hat f_s| \geq \chi$)')
    if s.measured_angle_rad is not None:
        ax_c.plot(t, s.measured_angle_rad / DEG, color='tab:orange', linewidth=1.3, label='measured angle $y_1 = q + f_s$')
    ax_c.plot(t, s.true_angle_rad / DEG, color='k', linewidth=2.2, label='true angle $q$')
    ax_c.plot(t, s.estimated_angle_rad / DEG, color='tab:cyan', linewidth=1.2, linestyle='--',
              label=r'estimated angle $\hat x_1$')
    ax_c.set_ylabel('angle [deg]')
    ax_c.set_xlabel('time [s]')
    ax_c.set_title('(c) angular position')
    _mark_events(fig, (ax_a, ax_b, ax_c), onsets, metrics.detection_time_s)
    for ax in (ax_a, ax_b, ax_c):
        ax.grid(True, alpha=0.3)
    ax_a.legend(loc='upper left', fontsize=9)
    ax_b.legend(loc='center left', fontsize=9)
    ax_c.legend(loc='upper left', fontsize=9)
    ax_c.set_xlim(t[0], t[-1])
    fig.suptitle(f'Fig. 3 equivalent: fault estimation, fault flag and position ({_title_of(run)})')
    return _finish(fig, path)


def figure_tracking(runs: list[RecordedRun], path: Path, derived: _Derived | None = None) -> Path:
    """Figs. 4-6: tracking (a), error (b, c = zoom without PID) and valve command (d) overlaid."""
    derived = derived or _Derived()
    runs = sorted(runs, key=lambda r: controller_rank(r.controller_type))
    cases = {r.scenario.get('name') for r in runs}
    if len(cases) != 1:
        raise BagError(f'a tracking figure needs runs of one case, got {sorted(map(str, cases))}')
    case = runs[0].scenario.get('name', '?')
    plt = pyplot()
    fig, (ax_a, ax_b, ax_c, ax_d) = plt.subplots(4, 1, figsize=(9, 11), sharex=True, layout='constrained')
    zoom_limit_deg = 0.0
    time_range_s = (np.inf, -np.inf)
    reference_drawn = False
    others = iter(EXTERNAL_COLOURS * len(runs))
    for run in runs:
        s = derived.series(run)
        metrics = derived.metrics(run)
        kind = run.controller_type
        colour = CONTROLLER_COLOURS.get(kind) or next(others)  # an external node's label: one colour in all panels
        label = f'{CONTROLLER_LABELS.get(kind, kind)} (L2 = {metrics.l2_error_deg:.2f} deg)'
        t = s.time_s
        time_range_s = (min(time_range_s[0], t[0]), max(time_range_s[1], t[-1]))
        if not reference_drawn:
            ax_a.plot(t, s.reference_rad / DEG, color='k', linewidth=2.4, label='reference $x_{1d}$')
            reference_drawn = True
        error_deg = (s.true_angle_rad - s.reference_rad) / DEG
        width, alpha, order = (0.6, 0.6, 2) if kind == 'pidc' else (1.2, 1.0, 3 if kind == 'abtsmc' else 2)
        ax_a.plot(t, s.true_angle_rad / DEG, color=colour, linewidth=width, alpha=alpha, zorder=order, label=label)
        ax_b.plot(t, error_deg, color=colour, linewidth=width, alpha=alpha, zorder=order, label=label)
        if kind != 'pid':
            ax_c.plot(t, error_deg, color=colour, linewidth=width, alpha=alpha, zorder=order, label=label)
            zoom_limit_deg = max(zoom_limit_deg, float(np.max(np.abs(error_deg))))
        if s.command_V is not None:  # PID and PIDC chatter at the control rate: raw faint, mean bold
            ax_d.plot(t, s.command_V, color=colour, linewidth=0.4, alpha=0.25, zorder=1)
            ax_d.plot(t, moving_mean(s.command_V, COMMAND_MEAN_WINDOW_S, run.control_period_s), color=colour,
                      linewidth=1.3, zorder=3 if kind == 'abtsmc' else 2, label=CONTROLLER_LABELS.get(kind, kind))
    onsets = fault_onsets_s(runs[0])
    detections = [derived.metrics(r).detection_time_s for r in runs if r.controller_type != 'pid']
    detection = min((d for d in detections if d is not None), default=None)
    _mark_events(fig, (ax_a, ax_b, ax_c, ax_d), onsets, detection)
    if zoom_limit_deg > 0:
        ax_c.set_ylim(-1.15 * zoom_limit_deg, 1.15 * zoom_limit_deg)
    ax_a.set_ylabel('true angle [deg]')
    ax_a.set_title('(a) position tracking')
    ax_b.set_ylabel('error $q - x_{1d}$ [deg]')
    ax_b.set_title('(b) tracking error of the true angle')
    ax_c.set_ylabel('error [deg]')
    ax_c.set_title('(c) tracking error, zoom (without PID)')
    ax_d.set_ylabel('valve command $u$ [V]')
    ax_d.set_title(f'(d) control input (faint: every sample; bold: {COMMAND_MEAN_WINDOW_S * 1e3:g} ms moving mean)')
    ax_d.set_xlabel('time [s]')
    for ax in (ax_a, ax_b, ax_c, ax_d):
        ax.grid(True, alpha=0.3)
    ax_a.legend(loc='lower left', fontsize=8, ncol=3)
    ax_b.legend(loc='lower left', fontsize=8, ncol=2)
    ax_c.legend(loc='upper right', fontsize=8, ncol=2)
    ax_d.legend(loc='upper right', fontsize=8, ncol=4)
    ax_d.set_xlim(time_range_s)
    number = PAPER_FIGURE_OF_CASE.get(metrics.case)
    fig.suptitle(f'Fig. {number if number else "4-6"} equivalent: controllers in {case}')
    return _finish(fig, path)


def figure_7(run: RecordedRun, path: Path, derived: _Derived | None = None) -> Path:
    """Fig. 7: disturbance d vs d_hat (a) and leakage fault f_a (eq 9) vs f_a_hat (b)."""
    derived = derived or _Derived()
    s = derived.series(run)
    if s.disturbance_estimate_rad_s2 is None or s.true_disturbance_rad_s2 is None:
        raise BagError(f'bag {run.path} lacks the controller state or the truth faults needed for Fig. 7')
    plant_info = run.run_info.get('plant', {}).get('plant')
    if plant_info is None:
        raise BagError(f'bag {run.path} holds no plant parameters (run info of node plant) for f_a of eq 9')
    true_fa = true_leakage_fault_rad_s3(plant_parameters_from_run_info(plant_info), s.true_angle_rad,
                                        s.chamber_1_pressure_Pa, s.chamber_2_pressure_Pa,
                                        s.leakage_coefficient_m4_sqrtN_s)
    onsets = fault_onsets_s(run)
    plt = pyplot()
    fig, (ax_a, ax_b) = plt.subplots(2, 1, figsize=(9, 7), sharex=True, layout='constrained')
    t = s.time_s
    ax_a.plot(t, s.true_disturbance_rad_s2, color='k', linewidth=2.2, label='true disturbance $d$')
    ax_a.plot(t, s.disturbance_estimate_rad_s2, color='tab:blue', linewidth=1.2, label=r'RBFNN estimate $\hat d$')
    ax_a.set_ylabel(r'disturbance [rad/s$^2$]')
    ax_a.set_title('(a) mismatched disturbance estimation')
    ax_b.plot(t, true_fa, color='k', linewidth=2.2, label='true leakage fault $f_a$ (eq 9)')
    ax_b.plot(t, s.leakage_estimate_rad_s3, color='tab:blue', linewidth=1.2, label=r'projection estimate $\hat f_a$')
    ax_b.set_ylabel(r'leakage fault [rad/s$^3$]')
    ax_b.set_xlabel('time [s]')
    ax_b.set_title('(b) internal leakage fault estimation')
    _mark_events(fig, (ax_a, ax_b), onsets, _detection_or_none(run, derived))
    for ax in (ax_a, ax_b):
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper left', fontsize=9)
    ax_b.set_xlim(t[0], t[-1])
    fig.suptitle(f'Fig. 7 equivalent: disturbance and leakage estimation ({_title_of(run)})')
    return _finish(fig, path)


def _detection_or_none(run: RecordedRun, derived: _Derived) -> float | None:
    try:
        return derived.metrics(run).detection_time_s
    except BagError:
        return None


def write_figures(runs: list[RecordedRun], directory: str | Path) -> list[Path]:
    """Every figure the runs allow, into ``directory``; returns the files written.

    Per run: Fig. 3 (if it has the fdi topics) and Fig. 7 (if it has the controller state
    and an ABTSMC controller or any non-zero estimate).  Per case with 2+ controllers:
    the Figs. 4-6 overlay.
    """
    directory = Path(directory)
    derived = _Derived()
    written, stems = [], set()
    for run in runs:
        stem = f'{run.scenario.get("name", "run")}_{run.controller_type}'
        if stem in stems:  # two bags of the same case and controller: keep both
            stem = f'{stem}_{run.path.name}'
        stems.add(stem)
        written.append(figure_3(run, directory / f'fig3_{stem}.png', derived))
        if _has_controller_estimates(run):
            written.append(figure_7(run, directory / f'fig7_{stem}.png', derived))
    by_case: dict[str, list[RecordedRun]] = {}
    for run in runs:
        by_case.setdefault(str(run.scenario.get('name', '?')), []).append(run)
    for case, group in sorted(by_case.items()):
        if len({r.controller_type for r in group}) >= 2:
            number = PAPER_FIGURE_OF_CASE.get(derived.metrics(group[0]).case, '4-6')
            written.append(figure_tracking(group, directory / f'fig{number}_{case}_controllers.png', derived))
    return written


def _has_controller_estimates(run: RecordedRun) -> bool:
    from .bag_analysis import CONTROLLER_STATE, TRUTH_FAULTS

    state = run.series.get(CONTROLLER_STATE)
    if state is None or TRUTH_FAULTS not in run.series:
        return False
    return run.controller_type == 'abtsmc' or bool(np.any(state[:, 3:5] != 0.0))


def long_run_error_figure(runs: dict, path) -> Path:
    """Angle error over a long run per controller: ``runs`` = {controller: (time [s], true-angle
    error [deg], L2 [deg])} (`ehra isolation --figure`)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.2), layout='constrained')
    for controller, (time_s, error_deg, l2_deg) in sorted(runs.items(), key=lambda item: controller_rank(item[0])):
        ax.plot(time_s, error_deg, color=CONTROLLER_COLOURS.get(controller), linewidth=0.8,
                label=f'{controller} (L2 {l2_deg:.4f} deg)')
    ax.axhline(0.0, color='0.3', linewidth=0.6)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('true angle error q - q_d [deg]')
    duration = max((float(t[-1]) for t, _, _ in runs.values()), default=0.0)
    ax.set_xlim(0.0, duration)
    ax.set_title(f'{duration:g} s fault-free, realistic (sensor noise, one-period delay, nominal model)')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='upper left', fontsize=9)
    return _finish(fig, Path(path))


def sweep_figures(result, out_dir: str | Path) -> list[Path]:
    """The sweep's PNGs (``ehra sweep --plots``): the CDF of the L2 error per controller and the
    histogram of the NUIO detection delays; ``result`` is a ``sim.sweep.study.SweepResult``."""
    from ..sim.sweep.scenarios import POSITION_FAULT_CLASSES

    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    controllers = sorted(result.controllers, key=controller_rank)
    colours = {c: CONTROLLER_COLOURS.get(c) for c in controllers}      # one per controller type, as every figure
    written = []
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for c in controllers:
        l2 = np.sort(result.column('l2_error_deg', c))
        l2 = l2[np.isfinite(l2)]
        if l2.size:
            ax.step(l2, np.arange(1, l2.size + 1) / l2.size, where='post', label=CONTROLLER_LABELS.get(c, c),
                    color=colours[c])
    ax.set_xscale('log')
    ax.set_xlabel('L2 of the true angle error over the run [deg]')
    ax.set_ylabel('fraction of scenarios')
    ax.set_title(f'Tracking error CDF, {result.scenarios} scenarios, seed {result.seed}')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend()
    path = out / 'sweep_error_cdf.png'
    fig.tight_layout()
    fig.savefig(path, dpi=FIGURE_DPI)
    plt.close(fig)
    written.append(path)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    faulty = lambda r: r['fault_class'] in POSITION_FAULT_CLASSES  # noqa: E731
    every = [result.column('detection_delay_s', c, faulty) for c in controllers]
    finite = np.concatenate([d[np.isfinite(d)] for d in every]) if every else np.array([])
    if finite.size:
        bins = np.linspace(0.0, float(finite.max()), 40)
        for c, d in zip(controllers, every):
            d = d[np.isfinite(d)]
            if d.size:
                ax.hist(d, bins=bins, histtype='step', label=CONTROLLER_LABELS.get(c, c), color=colours[c])
        ax.legend()
    ax.set_xlabel('detection delay after the position-sensor fault onset [s]')
    ax.set_ylabel('scenarios')
    ax.set_title(f'NUIO detection delay (chi = {result.threshold_deg:g} deg)')
    ax.grid(True, alpha=0.3)
    path = out / 'sweep_detection_delay.png'
    fig.tight_layout()
    fig.savefig(path, dpi=FIGURE_DPI)
    plt.close(fig)
    written.append(path)
    return written


def sensitivity_axes(rows) -> tuple:
    """The figure of `ehra sensitivity`: L2 [deg] against the controller-model factor, one panel
    per parameter (columns) and per (case, condition) (rows), one line per controller; a point
    whose run reached an end stop is a cross.  ``rows``: sim.sensitivity.SensitivityRow.
    Returns (figure, {(case, condition, parameter): axes})."""
    plt = pyplot()
    groups = list(dict.fromkeys((r.case, r.condition) for r in rows))
    parameters = list(dict.fromkeys(r.parameter for r in rows))
    fig, grid = plt.subplots(len(groups), len(parameters), figsize=(3.2 * len(parameters), 2.8 * len(groups) + 0.8),
                             sharex=True, sharey=True, squeeze=False, layout='constrained')
    panels = {}
    controllers = sorted({r.controller for r in rows}, key=controller_rank)
    for i, (case, condition) in enumerate(groups):
        for j, parameter in enumerate(parameters):
            ax = grid[i][j]
            panels[(case, condition, parameter)] = ax
            for controller in controllers:
                line = sorted((r for r in rows if (r.case, r.condition, r.parameter, r.controller)
                               == (case, condition, parameter, controller)), key=lambda r: r.factor)
                factors = np.array([r.factor for r in line])
                l2 = np.array([r.l2_error_deg for r in line])
                # A study variant of a controller type (sim.sensitivity.VARIANTS): dashed, a colour of its own.
                colour = CONTROLLER_COLOURS.get(controller, 'tab:brown')
                style = '-' if controller in CONTROLLER_COLOURS else '--'
                ax.plot(factors, l2, color=colour, linestyle=style, linewidth=1.2, marker='o', markersize=3,
                        label=controller)
                stops = np.array([r.end_stop for r in line], dtype=bool)
                if stops.any():
                    ax.plot(factors[stops], l2[stops], linestyle='none', marker='x', markersize=7, color=colour,
                            label='_stop')
            ax.set_yscale('log')
            ax.axvline(1.0, color='0.5', linewidth=0.6)
            ax.grid(True, which='both', alpha=0.25)
            if i == 0:
                ax.set_title(f'{parameter} (controller / plant)')
            if j == 0:
                ax.set_ylabel(f'{case}, {condition}\nL2 [deg]')
            if i == len(groups) - 1:
                ax.set_xlabel('factor')
    handles, labels = grid[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc='outside lower center', ncol=min(len(controllers), 7), fontsize=9,
               title='x: the vane reached an end stop')
    return fig, panels


def sensitivity_figure(rows, path) -> Path:
    """`ehra sensitivity --figure PNG` (sensitivity_axes) as a PNG file."""
    fig, _ = sensitivity_axes(rows)
    return _finish(fig, Path(path))
