"""A plugin controller or FDI (model.plugins) on the sweep's lanes, beside our vectorised ones.

A plugin that does not say ``accepts_arrays`` runs one instance per lane, each in its own
SafeController (controllers) or SafeFdi (FDIs), built and fed exactly as the in-process runner
builds and feeds it: the lane's model, the lane's sample, the FDI output of the lane.  One that
accepts arrays runs once for all lanes of its column: its model's fields, the sample's and the
FDI output's fields are arrays with one element per lane, and it returns an array of commands.
The plant, the injector, the NUIO and our controllers stay vectorised around them.

Both controller kinds guard themselves (``guards_itself``): the loop leaves their columns'
held commands, computation delay and missed-sample accounting to them.  The array kind keeps
SafeController's rules lane by lane: on a lane with an input it reads invalid, its states are
put back to before the sample (every numpy array of the instance, lane axis last) and the
last good command is held, then 0 V; a non-finite command on a lane is handled the same way
(without a rebuild: one instance serves every lane).  ``applied`` gets the applied commands
and the lanes' validity as arrays; ``missed_sample`` is not called (``applied``'s
``input_valid`` says which lanes missed).  An exception in an array plugin stops the sweep
with one line.
"""
from __future__ import annotations

import collections
import copy
import dataclasses
import math
from types import SimpleNamespace

import numpy as np

from ...model.controllers import ControllerConfig, make_controller
from ...model.observer import FdiOutput
from ...model.parameters import ConfigError, PlantParameters
from ...model.plant import SensorSample
from ...model import plugins
from .vectorised import LaneController


def lane_model(models: list[PlantParameters]) -> SimpleNamespace:
    """The models of the lanes as one object whose every PlantParameters field is an array (S,)."""
    names = [f.name for f in dataclasses.fields(PlantParameters)]
    return SimpleNamespace(**{name: np.array([getattr(m, name) for m in models]) for name in names})


class PluginFdiOutputs:
    """The FDI's outputs the plugin controllers read beyond selected / estimated (set by run_lanes)."""

    def __init__(self, fdi, s_count: int, c_count: int, sensor_valid: np.ndarray | None):
        self.fault_estimate = fdi.x_hat[3].reshape(s_count, c_count)
        self.detected = fdi.detected.reshape(s_count, c_count)
        #: The FDI's sensor_valid (N,); None for the NUIO, whose rule is: every read-out finite.
        self.valid = None if sensor_valid is None else sensor_valid.reshape(s_count, c_count)

    def valid_of(self, column: int, measured_angle, velocity, p1, p2) -> np.ndarray:
        if self.valid is not None:
            return self.valid[:, column]
        return np.isfinite(measured_angle) & np.isfinite(velocity) & np.isfinite(p1) & np.isfinite(p2)


class _PluginColumn(LaneController):
    """What both plugin lane kinds share: the channels the plugin declares it reads, and the
    sweep's FDI outputs of its column (attach)."""

    guards_itself = True

    def _take_channels(self, plugin) -> None:
        self.reads_angle_channel = plugin.reads_angle_channel
        self.reads_velocity_channel = plugin.reads_velocity_channel
        self.reads_fdi_estimate = plugin.reads_fdi_estimate
        self._step = 0
        self.fdi_outputs, self.column = None, 0

    def attach(self, fdi_outputs: PluginFdiOutputs, column: int) -> None:
        self.fdi_outputs, self.column = fdi_outputs, column


class ScalarPluginLanes(_PluginColumn):
    """A plugin controller, one instance per lane, each in its SafeController (make_controller)."""

    def __init__(self, name: str, config: ControllerConfig, models: list[PlantParameters], period_s: float):
        self.period_s = period_s
        self.lanes = [make_controller(dataclasses.replace(config, controller_type=name, model=model), period_s)
                      for model in models]
        self._take_channels(self.lanes[0].inner)

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        t = self._step * self.period_s
        self._step += 1
        c, o = self.column, self.fdi_outputs
        fault, detected = o.fault_estimate[:, c], o.detected[:, c]
        valid = o.valid_of(c, measured_angle, velocity, p1, p2)
        reference = tuple(float(r) for r in reference)
        for i, controller in enumerate(self.lanes):
            sample = SensorSample(t, float(measured_angle[i]), float(velocity[i]), float(p1[i]), float(p2[i]))
            fdi = FdiOutput(t, float(estimated[i]), float(fault[i]), bool(detected[i]), float(selected[i]),
                            bool(valid[i]))
            out[i] = controller.compute(sample, fdi, reference)

    @property
    def disturbance_estimate(self):
        return np.array([c.estimates()[0] for c in self.lanes])

    @property
    def leakage_estimate(self):
        return np.array([c.estimates()[1] for c in self.lanes])

    @property
    def sensor_isolation(self):
        return np.array([c.isolation()[0] for c in self.lanes])


def _restore_lanes(before, after, bad: np.ndarray) -> None:
    """Put every numpy array of ``after`` (lane axis last) back to ``before``'s on the ``bad`` lanes."""
    for name, old in vars(before).items():
        new = vars(after).get(name)
        if isinstance(new, np.ndarray) and new.shape[-1:] == bad.shape:
            vars(after)[name] = np.where(bad, old, new)


class ArrayPluginLanes(_PluginColumn):
    """A plugin controller that accepts arrays: one instance for all lanes of its column."""

    def __init__(self, name: str, config: ControllerConfig, models: list[PlantParameters], period_s: float):
        self.name, self.period_s = name, period_s
        self.inner = plugins.build(name, plugins.CONTROLLER, dict(config.plugin), lane_model(models), period_s,
                                   'controller.yaml')
        self._take_channels(self.inner)
        s = len(models)
        self.hold_steps = round(config.invalid_input_hold_s / period_s)
        self.invalid_steps = np.zeros(s, dtype=np.int64)
        self.last_command = np.zeros(s)
        self._pending = collections.deque(np.zeros(s) for _ in range(config.computation_delay_steps))

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        t = self._step * self.period_s
        self._step += 1
        c, o = self.column, self.fdi_outputs
        finite = np.isfinite
        good = finite(p1) & finite(p2) & all(math.isfinite(r) for r in reference)
        if self.reads_angle_channel:
            good &= finite(measured_angle) & finite(selected)
        if self.reads_velocity_channel:
            good &= finite(velocity)
        if self.reads_fdi_estimate:
            good &= finite(estimated)
        all_good = bool(good.all())
        before = None if all_good else copy.deepcopy(self.inner)
        sample = SensorSample(np.full(len(out), t), measured_angle.copy(), velocity.copy(), p1.copy(), p2.copy())
        fdi = FdiOutput(np.full(len(out), t), estimated.copy(), o.fault_estimate[:, c].copy(),
                        o.detected[:, c].copy(), selected.copy(),
                        o.valid_of(c, measured_angle, velocity, p1, p2).copy())
        try:
            command = np.asarray(self.inner.compute(sample, fdi, reference), dtype=float)
            command = np.broadcast_to(command, out.shape)
        except Exception as exc:   # noqa: BLE001 - a plugin's failure ends the sweep with one line
            raise ConfigError(f'controller {self.name!r} failed at t = {t:g} s: {type(exc).__name__}: '
                              f'{" ".join(str(exc).split())}') from None
        if not all_good:
            _restore_lanes(before, self.inner, ~good)
        good &= finite(command)
        self.invalid_steps[good] = 0
        self.invalid_steps[~good] += 1
        np.copyto(self.last_command, command, where=good)
        u = np.where(good, command, np.where(self.invalid_steps <= self.hold_steps, self.last_command, 0.0))
        if self._pending:
            self._pending.append(u)
            u = self._pending.popleft()
        self.inner.applied(u, good)
        out[...] = u

    @property
    def disturbance_estimate(self):
        return self.inner.estimates()[0]

    @property
    def leakage_estimate(self):
        return self.inner.estimates()[1]

    @property
    def sensor_isolation(self):
        return self.inner.isolation()[0]


def plugin_lane_factory(name: str):
    """The lane factory (ControllerConfig, models, period_s) of a plugin controller."""
    cls = ArrayPluginLanes if plugins.accepts_arrays(name, plugins.CONTROLLER) else ScalarPluginLanes
    return lambda config, models, period: cls(name, config, models, period)


class PluginFdiLanes:
    """A plugin FDI on N lanes: LaneNuio's outputs (x_hat rows 0 and 3, detected, selected), from one
    SafeFdi per lane or one array instance for all."""

    def __init__(self, config, lanes: int):
        self.name, self.period_s = config.fdi_type, config.control_period_s
        self.threshold_rad = config.fdi.threshold_deg * math.pi / 180.0
        self.array = plugins.accepts_arrays(self.name, plugins.FDI)
        if self.array:
            self.instances = [plugins.build(self.name, plugins.FDI, dict(config.fdi_plugin),
                                            lane_model([config.fdi_model] * lanes), self.period_s, 'fdi.yaml')]
        else:
            self.instances = [plugins.make_fdi(config) for _ in range(lanes)]
        self.x_hat = np.zeros((4, lanes))
        self.x_hat[0] = np.nan
        self.detected = np.zeros(lanes, dtype=bool)
        self.selected = np.full(lanes, np.nan)
        self.sensor_valid = np.zeros(lanes, dtype=bool)
        self._step = 0

    def update(self, measured: np.ndarray) -> None:
        t = self._step * self.period_s
        self._step += 1
        if self.array:
            try:
                out = self.instances[0].update(SensorSample(np.full(measured.shape[1], t), *measured.copy()))
            except Exception as exc:   # noqa: BLE001 - a plugin's failure ends the sweep with one line
                raise ConfigError(f'FDI {self.name!r} failed at t = {t:g} s: {type(exc).__name__}: '
                                  f'{" ".join(str(exc).split())}') from None
            self.x_hat[0], self.x_hat[3] = out.estimated_angle_rad, out.fault_estimate_rad
            self.detected[...], self.selected[...] = out.fault_detected, out.selected_angle_rad
            self.sensor_valid[...] = out.sensor_valid
            return
        for i, fdi in enumerate(self.instances):
            out = fdi.update(SensorSample(t, *(float(v) for v in measured[:, i])))
            self.x_hat[0, i], self.x_hat[3, i] = out.estimated_angle_rad, out.fault_estimate_rad
            self.detected[i], self.selected[i], self.sensor_valid[i] = out.fault_detected, out.selected_angle_rad, \
                out.sensor_valid
