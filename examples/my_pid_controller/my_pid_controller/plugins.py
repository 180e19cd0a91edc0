"""A controller plugin and an FDI plugin for the ehra_ros rig (docs/your_algorithm.md).

No ROS here: the rig builds these classes itself, in `ehra sim`, `ehra sweep`, `ehra robustness`
and in its controller and FDI nodes (scripts/run_rig.sh), from the names this package registers
(setup.py: entry points ``ff_pid`` and ``residual``) or from ``my_pid_controller.plugins:Class``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehra_ros.model.observer import FdiOutput
from ehra_ros.model.protocols import ControllerBase, FdiBase


@dataclass(frozen=True)
class FeedForwardPidParameters:
    """controller.yaml, section ``plugin``."""

    kp: float = 50.0                 # [V/rad]
    ki: float = 10.0                 # [V/(rad s)]
    kd: float = 1.3                  # [V s/rad], on dq_d - measured velocity
    velocity_feedforward: float = 0.0   # [V s/rad], on dq_d

    def __post_init__(self):
        if min(self.kp, self.ki, self.kd, self.velocity_feedforward) < 0.0:
            raise ValueError('the gains kp, ki, kd, velocity_feedforward must be >= 0')


class FeedForwardPid(ControllerBase):
    """u = kp e + ki int(e) dt + kd (dq_d - dq) + kff dq_d, e = q_d - x_bar_1 (the FDI's angle).

    Written with numpy operations only, so one instance also runs all lanes of a sweep at once.
    """

    Parameters = FeedForwardPidParameters
    accepts_arrays = True

    def __init__(self, parameters: FeedForwardPidParameters, model, period_s: float):
        self.gains, self.period_s = parameters, period_s
        self.limit = model.valve_saturation_V
        self.integral = 0.0

    def compute(self, sample, fdi, reference):
        g = self.gains
        error = reference[0] - fdi.selected_angle_rad
        self.integral = self.integral + self.period_s * error
        u = (g.kp * error + g.ki * self.integral + g.kd * (reference[1] - sample.velocity_rad_s)
             + g.velocity_feedforward * reference[1])
        return np.clip(u, -self.limit, self.limit)


class ScalarFeedForwardPid(FeedForwardPid):
    """The same law, run one instance per lane in a sweep (to compare the two ways' cost)."""

    accepts_arrays = False


@dataclass(frozen=True)
class ResidualParameters:
    """fdi.yaml, section ``plugin``."""

    threshold_deg: float = 5.0       # |r| at and above which the fault flag latches [deg]

    def __post_init__(self):
        if not self.threshold_deg > 0.0:
            raise ValueError('threshold_deg must be > 0')


class ResidualFdi(FdiBase):
    """Residual r = y1 - q_hat of the angle reading against the dead-reckoned angle
    q_hat_k = q_hat_{k-1} + T (y2_k + y2_{k-1}) / 2 (trapezoid), started at the first reading.
    The flag latches at |r| >= threshold; the selected angle is then q_hat, else the reading.
    A NaN velocity holds q_hat and the output; a NaN angle holds r and the flag."""

    Parameters = ResidualParameters

    def __init__(self, parameters: ResidualParameters, model, period_s: float):
        self.threshold_rad = math.radians(parameters.threshold_deg)
        self.period_s = period_s
        self.angle = math.nan
        self.velocity = math.nan
        self.residual = 0.0
        self.flag = False
        self.flag_rises = 0

    def update(self, sample):
        y1, y2 = sample.angle_rad, sample.velocity_rad_s
        if not math.isfinite(y2):
            return FdiOutput(sample.time_s, self.angle, self.residual, self.flag,
                             self.angle if self.flag else y1, False)
        if math.isnan(self.angle):
            if not math.isfinite(y1):
                return FdiOutput(sample.time_s, math.nan, 0.0, False, math.nan, False)
            self.angle, self.velocity = y1, y2
        else:
            self.angle += 0.5 * self.period_s * (y2 + self.velocity)
            self.velocity = y2
        valid = math.isfinite(y1) and math.isfinite(sample.chamber_1_pressure_Pa) \
            and math.isfinite(sample.chamber_2_pressure_Pa)
        if math.isfinite(y1):
            self.residual = y1 - self.angle
            if abs(self.residual) >= self.threshold_rad and not self.flag:
                self.flag, self.flag_rises = True, self.flag_rises + 1
        return FdiOutput(sample.time_s, self.angle, self.residual, self.flag, self.angle if self.flag else y1, valid)

    def reset_flag(self) -> None:
        self.flag = False
