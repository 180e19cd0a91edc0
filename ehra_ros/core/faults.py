"""Fault models (eqs 7, 45, 46) and the fault injector that applies a scenario.

The injector sits in the sensor path: ``step(raw)`` turns the plant's true sample at t_k
into the measured sample (position-sensor fault added, NaN read-outs injected) and returns
the actuator-side faults that the plant holds over [t_k, t_k + T), plus the true fault
values for the record.  The same object runs inside the ``fault_injector`` node and the
in-process runner, so both produce identical numbers.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .parameters import DEG
from .plant import ActuatorFaults, SensorSample
from .scenario import DisturbanceSpec, LeakageSpec, Scenario, SensorFaultSpec, SensorNanSpec


class SensorFault:
    """f_s' = -k_s f_s + zeta(t), zeta = offset + amplitude sin(2 pi f t) [rad/s], from onset.

    Integrated with RK4 between successive query times: one step per control period in a
    run (exact to ~1e-15 rad for this smooth linear ODE), split into steps of at most
    ``MAX_STEP_S`` when the gap is longer (a fault switched on live with a past onset).
    """

    MAX_STEP_S = 0.01

    def __init__(self, spec: SensorFaultSpec):
        self.spec = spec
        self._time_s = spec.onset_s
        self._value_rad = 0.0

    def zeta(self, t: float) -> float:
        s = self.spec
        return (s.zeta_offset_deg_s + s.zeta_amplitude_deg_s * math.sin(2.0 * math.pi * s.zeta_frequency_hz * t)) * DEG

    def value_at(self, t: float) -> float:
        """f_s(t) [rad]; t must not decrease between calls."""
        if t <= self.spec.onset_s:
            return 0.0
        gap = t - self._time_s
        if gap > 0.0:
            steps = max(1, math.ceil(gap / self.MAX_STEP_S - 1e-9))
            ks, f = self.spec.decay_rate_per_s, self._value_rad
            for i in range(steps):
                t0 = self._time_s + gap * i / steps
                t1 = t if i == steps - 1 else self._time_s + gap * (i + 1) / steps
                h = t1 - t0
                k1 = -ks * f + self.zeta(t0)
                k2 = -ks * (f + 0.5 * h * k1) + self.zeta(t0 + 0.5 * h)
                k3 = -ks * (f + 0.5 * h * k2) + self.zeta(t0 + 0.5 * h)
                k4 = -ks * (f + h * k3) + self.zeta(t1)
                f += h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
            self._value_rad = f
            self._time_s = t
        return self._value_rad


def leakage_coefficient(spec: LeakageSpec | None, t: float) -> float:
    """Ct(t) of eq 46 [m^4/(N^0.5 s)]."""
    if spec is None or t < spec.onset_s:
        return 0.0
    return (1.0 - math.exp(-spec.growth_rate_per_s * (t - spec.onset_s))) * spec.coefficient_m4_sqrtN_s


def disturbance_gains(spec: DisturbanceSpec | None, t: float) -> tuple[float, float]:
    """(a [1/s], b [rad/s^2]) of eq 45, zero up to and including the onset time."""
    if spec is None or t <= spec.onset_s:
        return 0.0, 0.0
    return spec.viscous_gain_per_s, spec.coulomb_rad_s2


class TrueFaults(NamedTuple):
    """Ground truth of the faults at one sample (for the record and analysis only)."""

    time_s: float
    sensor_fault_rad: float
    leakage_coefficient: float
    disturbance_rad_s2: float


class InjectorOutput(NamedTuple):
    measured: SensorSample
    actuator: ActuatorFaults
    truth: TrueFaults


class FaultInjector:
    """Applies a scenario's faults; settings can be replaced live with ``configure``."""

    def __init__(self, scenario: Scenario):
        self.configure(scenario.sensor_fault, scenario.disturbance, scenario.leakage, scenario.sensor_nan)

    def configure(self, sensor_fault: SensorFaultSpec | None, disturbance: DisturbanceSpec | None,
                  leakage: LeakageSpec | None, sensor_nan: SensorNanSpec | None = None) -> None:
        """Switch or retune faults; the sensor-fault state restarts only if its spec changed."""
        old = getattr(self, '_sensor_fault', None)
        if sensor_fault is None:
            self._sensor_fault = None
        elif old is None or old.spec != sensor_fault:
            self._sensor_fault = SensorFault(sensor_fault)
        self.disturbance = disturbance
        self.leakage = leakage
        self.sensor_nan = sensor_nan

    def step(self, raw: SensorSample) -> InjectorOutput:
        t = raw.time_s
        fs = self._sensor_fault.value_at(t) if self._sensor_fault is not None else 0.0
        measured = SensorSample(t, raw.angle_rad + fs, raw.velocity_rad_s, raw.chamber_1_pressure_Pa,
                                raw.chamber_2_pressure_Pa)
        nan = self.sensor_nan
        if nan is not None and nan.onset_s <= t < nan.onset_s + nan.duration_s:
            measured = measured._replace(**{f'{nan.channel}_{_UNITS[nan.channel]}': math.nan})
        ct = leakage_coefficient(self.leakage, t)
        a, b = disturbance_gains(self.disturbance, t)
        actuator = ActuatorFaults(ct, a, b)
        truth = TrueFaults(t, fs, ct, actuator.disturbance(raw.velocity_rad_s))
        return InjectorOutput(measured, actuator, truth)


_UNITS = {'angle': 'rad', 'velocity': 'rad_s', 'chamber_1_pressure': 'Pa', 'chamber_2_pressure': 'Pa'}
