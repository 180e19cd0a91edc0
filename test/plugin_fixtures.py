"""Plugins for test_plugins: well-behaved ones and every kind of bad one (model.plugins)."""
import math
from dataclasses import dataclass

from ehra_ros.model.observer import FdiOutput
from ehra_ros.model.protocols import ControllerBase, FdiBase


@dataclass(frozen=True)
class ConstantParameters:
    command_V: float = 1.0
    fail_after_s: float = math.inf     # from this time on, compute fails (each subclass its own way)

    def __post_init__(self):
        if not math.isfinite(self.command_V):
            raise ValueError('command_V must be finite')


class Constant(ControllerBase):
    """u = command_V until fail_after_s, then ``failure``."""

    Parameters = ConstantParameters
    builds = 0      # instances built so far (SafeController rebuilds a controller after a fault)

    def __init__(self, parameters, model, period_s):
        self.parameters = parameters
        Constant.builds += 1

    def compute(self, sample, fdi, reference):
        if sample.time_s >= self.parameters.fail_after_s:
            return self.failure()
        return self.parameters.command_V

    def failure(self):
        return self.parameters.command_V


class RaisesLater(Constant):
    def failure(self):
        raise RuntimeError('the law broke')


class NanLater(Constant):
    def failure(self):
        return math.nan


class WrongTypeLater(Constant):
    def failure(self):
        return 'volts'


class Untyped(ControllerBase):
    """No Parameters dataclass: its section arrives as a dict."""

    def __init__(self, parameters, model, period_s):
        self.parameters = parameters

    def compute(self, sample, fdi, reference):
        return float(self.parameters.get('command_V', 0.0))


class NoCompute(ControllerBase):
    def __init__(self, parameters, model, period_s):
        pass


class NotSubclassing:
    """compute only: the protocol's other members are missing."""

    def __init__(self, parameters, model, period_s):
        pass

    def compute(self, sample, fdi, reference):
        return 0.0


class FailsToBuild(ControllerBase):
    def __init__(self, parameters, model, period_s):
        raise KeyError('calibration table')

    def compute(self, sample, fdi, reference):
        return 0.0


NOT_A_CLASS = 3


class PassThroughFdi(FdiBase):
    """x_hat_1 = the reading; never flags; raises from fail_after_s on."""

    def __init__(self, parameters, model, period_s):
        self.fail_after_s = float(parameters.get('fail_after_s', math.inf))

    def update(self, sample):
        if sample.time_s >= self.fail_after_s:
            raise ZeroDivisionError('residual of nothing')
        valid = all(math.isfinite(v) for v in sample[1:])
        return FdiOutput(sample.time_s, sample.angle_rad, 0.0, False, sample.angle_rad, valid)


class ArrayRaises(Constant):
    """Says it accepts arrays, and raises from fail_after_s on."""

    accepts_arrays = True

    def compute(self, sample, fdi, reference):
        if float(sample.time_s[0]) >= self.parameters.fail_after_s:
            raise RuntimeError('singular matrix')
        return sample.angle_rad * 0.0 + self.parameters.command_V
