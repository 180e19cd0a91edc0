"""Fault models (eqs 7, 45, 46), the sensor-fault classes, and the injector that applies a scenario.

The injector sits in the sensor path: ``step(raw)`` turns the plant's true sample at t_k
into the measured sample and returns the actuator-side faults that the plant holds over
[t_k, t_k + T), plus the true fault values for the record.  The same object runs inside
the ``fault_injector`` node and the in-process runner, so both produce identical numbers.

Per sample, in this order (windows are [onset_s, onset_s + duration_s)):
  1. angle offset: eq-7 fault f_s + drift (rate * time since onset, held after the
     window) + bias step + noise burst (std * one standard normal of its own generator);
  2. pressure bias on one chamber [MPa in the file, Pa here];
  3. velocity: gain error (the true velocity times VelocityScaleSpec.gain()), then + bias
     step + noise burst (std * one standard normal of its own generator);
  4. run-wide white noise (``sensor_noise``) on all four channels;
  5. stuck: over its window the angle (``position_stuck``) or the velocity
     (``velocity_stuck``) repeats the reading of the window's first sample;
  6. NaN read-out of one channel (``sensor_nan``), NaN velocity (``velocity_dropout``);
  7. dropout: the whole sample is replaced by the 'no new sample' marker (see below).
Random numbers: each noise source owns a numpy Generator seeded from its section's
``seed`` (stream 0 = sensor_noise, 1 = the position burst, 2 = the velocity burst, via
SeedSequence(seed, spawn_key)) and draws a fixed count on EVERY step, whether or not its
window or any other fault is active (sensor_noise 4, each burst 1).  So the measured samples depend only on the scenario
and the step index: the node graph (one injector per run, one step per sample) and the
in-process runner give bit-identical samples.  Retuning live keeps a generator's stream
unless its seed changes (or the section is switched off and on again: restarts it).

Dropout: a step in the dropout window yields ``missing_sample(t)``, the sample time with
all four channels NaN: "no new sample this period".  The consumers then apply their
existing invalid-input rules: the Nuio neither updates nor predicts, it repeats its last
output (estimates frozen, ``sensor_valid`` False); the SafeController holds its last
command for ``invalid_input_hold_s``, then centres the valve (0 V), with
``input_valid`` False.  The graph publishes the marker on /ehra/sensors/measured like any
sample, so lockstep keeps its one message per topic and step and stays bit-identical.

Truth (``TrueFaults.sensor_fault_rad``): the position-sensor fault, i.e. measured minus
true angle without the run-wide noise (eq 7 + drift + bias + burst; while stuck, the held
reading minus the true angle), also during NaN read-outs and dropouts.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .numerics import exp
from .parameters import DEG, MPA
from .plant import ActuatorFaults, SensorSample
from .scenario import (FAULT_SECTIONS, DisturbanceSpec, LeakageSpec, PositionBiasSpec, PositionDriftSpec,
                       PositionNoiseBurstSpec, PositionStuckSpec, PressureBiasSpec, Scenario, SensorDropoutSpec,
                       SensorFaultSpec, SensorNanSpec, SensorNoiseSpec, VelocityBiasSpec, VelocityDropoutSpec,
                       VelocityNoiseBurstSpec, VelocityScaleSpec, VelocityStuckSpec)

#: Generator stream of each noise source (spawn key of its SeedSequence).
NOISE_STREAMS = {'sensor_noise': 0, 'position_noise_burst': 1, 'velocity_noise_burst': 2}
#: Standard normals each noise source draws per step: (angle, velocity, chamber 1, chamber 2) and each burst.
NOISE_DRAWS_PER_STEP = {'sensor_noise': 4, 'position_noise_burst': 1, 'velocity_noise_burst': 1}


def noise_generator(source: str, seed: int) -> np.random.Generator:
    """The numpy Generator of noise source ``source`` (a key of NOISE_STREAMS)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(NOISE_STREAMS[source],))))


def missing_sample(time_s: float) -> SensorSample:
    """The 'no new sample' marker of a dropout: the sample time, every channel NaN."""
    return SensorSample(time_s, math.nan, math.nan, math.nan, math.nan)


def is_missing(sample: SensorSample) -> bool:
    """True for the dropout marker (all four channels NaN)."""
    return all(math.isnan(v) for v in sample[1:])


def in_window(spec, t: float) -> bool:
    """onset_s <= t < onset_s + duration_s for a windowed fault spec (False for None)."""
    return spec is not None and spec.onset_s <= t < spec.onset_s + spec.duration_s


def drift_offset_rad(spec: PositionDriftSpec | None, t: float) -> float:
    """Drift of the angle reading [rad]: rate (t - onset) in the window, then held at rate * duration."""
    if spec is None or t < spec.onset_s:
        return 0.0
    return spec.rate_deg_s * DEG * (min(t, spec.onset_s + spec.duration_s) - spec.onset_s)


class SensorFault:
    """f_s' = -k_s f_s + zeta(t), zeta = offset + amplitude sin(2 pi f t + phase) [rad/s], from onset.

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
        return (s.zeta_offset_deg_s + s.zeta_amplitude_deg_s
                * math.sin(2.0 * math.pi * s.zeta_frequency_hz * t + s.zeta_phase_deg * DEG)) * DEG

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
    return (1.0 - exp(-spec.growth_rate_per_s * (t - spec.onset_s))) * spec.coefficient_m4_sqrtN_s  # numpy's, as the lanes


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


class _NoiseSource:
    """A seeded Generator that draws ``count`` standard normals per step."""

    def __init__(self, source: str, seed: int):
        self.seed = seed
        self.count = NOISE_DRAWS_PER_STEP[source]
        self.generator = noise_generator(source, seed)

    def draw(self) -> list[float]:
        return self.generator.standard_normal(self.count).tolist()


class FaultInjector:
    """Applies a scenario's faults; settings can be replaced live with ``configure``."""

    def __init__(self, scenario: Scenario):
        self._noise = {}
        self.configure(**{name: getattr(scenario, name) for name in FAULT_SECTIONS})

    def configure(self, sensor_fault: SensorFaultSpec | None, disturbance: DisturbanceSpec | None,
                  leakage: LeakageSpec | None, sensor_nan: SensorNanSpec | None = None, *,
                  position_stuck: PositionStuckSpec | None = None, position_drift: PositionDriftSpec | None = None,
                  position_bias: PositionBiasSpec | None = None,
                  position_noise_burst: PositionNoiseBurstSpec | None = None,
                  sensor_dropout: SensorDropoutSpec | None = None, pressure_bias: PressureBiasSpec | None = None,
                  sensor_noise: SensorNoiseSpec | None = None, velocity_bias: VelocityBiasSpec | None = None,
                  velocity_scale: VelocityScaleSpec | None = None, velocity_stuck: VelocityStuckSpec | None = None,
                  velocity_noise_burst: VelocityNoiseBurstSpec | None = None,
                  velocity_dropout: VelocityDropoutSpec | None = None) -> None:
        """Switch or retune faults (None = off).  The eq-7 state restarts only if its spec
        changed, a noise stream only if its seed changed or it was off; a stuck sensor in
        its window keeps its held reading while the window's onset is unchanged."""
        old = getattr(self, '_sensor_fault', None)
        if sensor_fault is None:
            self._sensor_fault = None
        elif old is None or old.spec != sensor_fault:
            self._sensor_fault = SensorFault(sensor_fault)
        self.disturbance = disturbance
        self.leakage = leakage
        self.sensor_nan = sensor_nan
        if not _same_window(getattr(self, 'position_stuck', None), position_stuck):
            self._stuck_reading_rad = None
        self.position_stuck = position_stuck
        if not _same_window(getattr(self, 'velocity_stuck', None), velocity_stuck):
            self._stuck_velocity_rad_s = None
        self.velocity_stuck = velocity_stuck
        self.velocity_bias = velocity_bias
        self.velocity_scale = velocity_scale
        self.velocity_noise_burst = velocity_noise_burst
        self.velocity_dropout = velocity_dropout
        self.position_drift = position_drift
        self.position_bias = position_bias
        self.position_noise_burst = position_noise_burst
        self.sensor_dropout = sensor_dropout
        self.pressure_bias = pressure_bias
        self.sensor_noise = sensor_noise
        for source, spec in (('sensor_noise', sensor_noise), ('position_noise_burst', position_noise_burst),
                             ('velocity_noise_burst', velocity_noise_burst)):
            current = self._noise.get(source)
            if spec is None:
                self._noise.pop(source, None)
            elif current is None or current.seed != spec.seed:
                self._noise[source] = _NoiseSource(source, spec.seed)

    def step(self, raw: SensorSample) -> InjectorOutput:
        t = raw.time_s
        # Fixed draws per step, before anything else, whatever is active (reproducibility).
        noise = self._noise.get('sensor_noise')
        white = noise.draw() if noise is not None else None
        burst_source = self._noise.get('position_noise_burst')
        burst = burst_source.draw()[0] if burst_source is not None else None
        velocity_burst_source = self._noise.get('velocity_noise_burst')
        velocity_burst = velocity_burst_source.draw()[0] if velocity_burst_source is not None else None

        fs = self._sensor_fault.value_at(t) if self._sensor_fault is not None else 0.0
        offset = fs
        if self.position_drift is not None:
            offset += drift_offset_rad(self.position_drift, t)
        if in_window(self.position_bias, t):
            offset += self.position_bias.bias_deg * DEG
        if in_window(self.position_noise_burst, t):
            offset += self.position_noise_burst.std_deg * DEG * burst
        angle = raw.angle_rad + offset
        velocity, p1, p2 = raw.velocity_rad_s, raw.chamber_1_pressure_Pa, raw.chamber_2_pressure_Pa
        bias = self.pressure_bias
        if in_window(bias, t):
            if bias.channel == 'chamber_1':
                p1 += bias.bias_MPa * MPA
            else:
                p2 += bias.bias_MPa * MPA
        if in_window(self.velocity_scale, t):
            velocity = velocity * self.velocity_scale.gain()
        if in_window(self.velocity_bias, t):
            velocity += self.velocity_bias.bias_deg_s * DEG
        if in_window(self.velocity_noise_burst, t):
            velocity += self.velocity_noise_burst.std_deg_s * DEG * velocity_burst
        if white is not None:
            spec = self.sensor_noise
            angle += spec.position_std_deg * DEG * white[0]
            velocity += spec.velocity_std_deg_s * DEG * white[1]
            p1 += spec.chamber_1_pressure_std_MPa * MPA * white[2]
            p2 += spec.chamber_2_pressure_std_MPa * MPA * white[3]
        if in_window(self.position_stuck, t):
            if self._stuck_reading_rad is None:
                self._stuck_reading_rad = angle
            angle = self._stuck_reading_rad
            offset = angle - raw.angle_rad
        else:
            self._stuck_reading_rad = None
        if in_window(self.velocity_stuck, t):
            if self._stuck_velocity_rad_s is None:
                self._stuck_velocity_rad_s = velocity
            velocity = self._stuck_velocity_rad_s
        else:
            self._stuck_velocity_rad_s = None
        measured = SensorSample(t, angle, velocity, p1, p2)
        nan = self.sensor_nan
        if in_window(nan, t):
            measured = measured._replace(**{f'{nan.channel}_{_UNITS[nan.channel]}': math.nan})
        if in_window(self.velocity_dropout, t):
            measured = measured._replace(velocity_rad_s=math.nan)
        if in_window(self.sensor_dropout, t):
            measured = missing_sample(t)
        ct = leakage_coefficient(self.leakage, t)
        a, b = disturbance_gains(self.disturbance, t)
        actuator = ActuatorFaults(ct, a, b)
        truth = TrueFaults(t, offset, ct, actuator.disturbance(raw.velocity_rad_s))
        return InjectorOutput(measured, actuator, truth)


def _same_window(old, new) -> bool:
    """A retuned stuck fault keeps its held reading while both are on with the same onset."""
    return old is not None and new is not None and old.onset_s == new.onset_s


_UNITS = {'angle': 'rad', 'velocity': 'rad_s', 'chamber_1_pressure': 'Pa', 'chamber_2_pressure': 'Pa'}
