"""Scenario files: reference trajectory and fault schedule of one run (YAML).

A scenario is plain YAML (see config/scenarios/case*.yaml); every key is checked, so a
typo or a missing field gives one error line naming the file and the field.  Angles in
the file are in degrees (as in the paper), pressures of the sensor-fault classes in MPa
(the unit is in every field name), everything else in SI units.

Fault sections (each optional; absent = fault not injected): the paper's sensor_fault
(eq 7), disturbance (eq 45) and leakage (eq 46); the read-out failure sensor_nan; the
sensor-fault classes position_stuck, position_drift, position_bias,
position_noise_burst, sensor_dropout, pressure_bias and the velocity-sensor classes
velocity_bias, velocity_scale, velocity_stuck, velocity_noise_burst, velocity_dropout, each
active over the window [onset_s, onset_s + duration_s); and the run-wide white noise
sensor_noise.  How the
injector applies them: ehra_ros.model.faults.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

from .parameters import DEG, ConfigError, from_mapping, info
from .input_files import describe_keys
from .yaml_files import load_yaml_file


@dataclass(frozen=True)
class SineReference:
    """q_d(t) = offset + amplitude sin(2 pi f t + phase) [deg in the file, rad in code]."""

    amplitude_deg: float = info(10.0, 'reference amplitude (negative: mirrored) [deg]', -45.0, 45.0)
    frequency_hz: float = info(1.0 / (2.0 * math.pi), 'reference frequency [Hz] (1 rad/s = 0.159 Hz)', 0.0, 50.0)
    offset_deg: float = info(0.0, 'reference offset [deg]', -45.0, 45.0)
    phase_deg: float = info(0.0, 'phase of the sine at t = 0 [deg]', -360.0, 360.0)

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        """q_d and its first three time derivatives at t [rad, rad/s, rad/s^2, rad/s^3]."""
        omega = 2.0 * math.pi * self.frequency_hz
        a = self.amplitude_deg * DEG
        angle = omega * t + self.phase_deg * DEG
        s, c = math.sin(angle), math.cos(angle)
        return (self.offset_deg * DEG + a * s, a * omega * c, -a * omega * omega * s, -a * omega ** 3 * c)


@dataclass(frozen=True)
class SensorFaultSpec:
    """Position-sensor fault, eq 7: f_s' = -k_s f_s + zeta(t) for t >= onset, f_s(onset) = 0.

    zeta(t) = offset + amplitude sin(2 pi f t + phase)  [deg/s]; the paper: 10 + sin(pi t).
    """

    onset_s: float = info(4.0, 'fault onset time [s]', 0.0)
    decay_rate_per_s: float = info(1.0, 'k_s [1/s]', 0.0)
    zeta_offset_deg_s: float = info(10.0, 'constant part of zeta [deg/s]', -1000.0, 1000.0)
    zeta_amplitude_deg_s: float = info(1.0, 'sine amplitude of zeta [deg/s]', -1000.0, 1000.0)
    zeta_frequency_hz: float = info(0.5, 'sine frequency of zeta [Hz] (pi rad/s = 0.5 Hz)', 0.0, 1000.0)
    zeta_phase_deg: float = info(0.0, 'phase of the sine of zeta at t = 0 [deg]', -360.0, 360.0)


@dataclass(frozen=True)
class DisturbanceSpec:
    """Mismatched disturbance, eq 45: d = a q_dot + b sign(q_dot) [rad/s^2] for t > onset."""

    onset_s: float = info(2.0, 'disturbance onset time [s]', 0.0)
    viscous_gain_per_s: float = info(5.0, 'a [1/s]', -100.0, 100.0)
    coulomb_rad_s2: float = info(1.5, 'b [rad/s^2]', -100.0, 100.0)


@dataclass(frozen=True)
class LeakageSpec:
    """Internal leakage fault, eq 46: Ct = (1 - exp(-alpha (t - onset))) Ct0 for t >= onset."""

    onset_s: float = info(8.0, 'leakage onset time [s]', 0.0)
    coefficient_m4_sqrtN_s: float = info(4.5e-10, 'Ct0 [m^4/(N^0.5 s)]', 0.0, 1.0e-8)
    growth_rate_per_s: float = info(10.0, 'alpha [1/s]', 0.0, exclusive_minimum=True)


@dataclass(frozen=True)
class SensorNanSpec:
    """Sensor read-out failure: the chosen channel reads NaN over [onset, onset + duration)."""

    onset_s: float = info(5.0, 'start of the NaN read-outs [s]', 0.0)
    duration_s: float = info(0.05, 'how long the channel reads NaN [s]', 0.0)
    channel: str = 'angle'


SENSOR_CHANNELS = ('angle', 'velocity', 'chamber_1_pressure', 'chamber_2_pressure')
PRESSURE_CHANNELS = ('chamber_1', 'chamber_2')
SEED_MAX = 2 ** 63 - 1   # seeds are ROS 2 integer parameters (int64) in the fault_injector node


@dataclass(frozen=True)
class PositionStuckSpec:
    """Position sensor stuck: over the window it reads the value it read at the first sample of
    the window (with every other fault and the noise of that sample), then reads normally again."""

    onset_s: float = info(4.0, 'start of the stuck window [s]', 0.0)
    duration_s: float = info(2.0, 'how long the sensor stays stuck [s]', 0.0, 3600.0)


@dataclass(frozen=True)
class PositionDriftSpec:
    """Position sensor drift: an offset rate_deg_s (t - onset) over the window; after the window
    the offset HOLDS its final value rate_deg_s * duration_s (the sensor stays out of calibration)."""

    onset_s: float = info(4.0, 'start of the drift [s]', 0.0)
    duration_s: float = info(10.0, 'how long the offset grows; it holds its last value afterwards [s]', 0.0, 3600.0)
    rate_deg_s: float = info(1.0, 'drift rate of the angle reading [deg/s]', -100.0, 100.0)


@dataclass(frozen=True)
class PositionBiasSpec:
    """Position sensor bias step: the angle reads bias_deg too high over the window, then correctly."""

    onset_s: float = info(4.0, 'start of the bias [s]', 0.0)
    duration_s: float = info(8.0, 'how long the bias lasts [s]', 0.0, 3600.0)
    bias_deg: float = info(8.0, 'offset added to the angle reading [deg]', -90.0, 90.0)


@dataclass(frozen=True)
class PositionNoiseBurstSpec:
    """Position sensor noise burst: white Gaussian noise of std_deg on the angle over the window.

    Drawn from its own generator (seed, stream 1): one standard normal per sample, in and
    out of the window, so a run's burst samples depend only on the seed and the step.
    """

    onset_s: float = info(4.0, 'start of the burst [s]', 0.0)
    duration_s: float = info(1.0, 'how long the burst lasts [s]', 0.0, 3600.0)
    std_deg: float = info(2.0, 'standard deviation of the burst noise on the angle [deg]', 0.0, 90.0)
    seed: int = info(0, 'seed of the burst noise generator', 0, SEED_MAX)


@dataclass(frozen=True)
class SensorDropoutSpec:
    """Sensor dropout: no new sample reaches the FDI and the controller over the window.

    The measured sample of such a step is the 'no new sample' marker: its time is kept,
    all four channels are NaN (see ehra_ros.model.faults.is_missing).
    """

    onset_s: float = info(4.0, 'start of the dropout [s]', 0.0)
    duration_s: float = info(0.1, 'how long no sample arrives [s]', 0.0, 3600.0)


@dataclass(frozen=True)
class PressureBiasSpec:
    """Pressure sensor bias: one chamber's pressure reads bias_MPa too high over the window."""

    onset_s: float = info(4.0, 'start of the bias [s]', 0.0)
    duration_s: float = info(8.0, 'how long the bias lasts [s]', 0.0, 3600.0)
    channel: str = 'chamber_1'
    bias_MPa: float = info(0.1, 'offset added to the pressure reading [MPa]', -100.0, 100.0)


@dataclass(frozen=True)
class VelocityBiasSpec:
    """Velocity sensor bias step: the velocity reads bias_deg_s too high over the window."""

    onset_s: float = info(5.0, 'start of the bias [s]', 0.0)
    duration_s: float = info(15.0, 'how long the bias lasts [s]', 0.0, 3600.0)
    bias_deg_s: float = info(0.2, 'offset added to the velocity reading [deg/s]', -1000.0, 1000.0)


@dataclass(frozen=True)
class VelocityScaleSpec:
    """Velocity sensor gain error: over the window it reads (1 + scale_error_percent / 100) times
    the true velocity (the noise and the other velocity faults are added after the gain)."""

    onset_s: float = info(5.0, 'start of the gain error [s]', 0.0)
    duration_s: float = info(15.0, 'how long the gain error lasts [s]', 0.0, 3600.0)
    scale_error_percent: float = info(-5.0, 'relative gain error of the velocity reading [%]', -100.0, 100.0)

    def gain(self) -> float:
        """The sensor's gain over the window, 1 + scale_error_percent / 100 (one home for the formula)."""
        return 1.0 + self.scale_error_percent / 100.0


@dataclass(frozen=True)
class VelocityStuckSpec:
    """Velocity sensor stuck: over the window it repeats the velocity read at the window's first
    sample (with every other fault and the noise of that sample)."""

    onset_s: float = info(5.0, 'start of the stuck window [s]', 0.0)
    duration_s: float = info(2.0, 'how long the sensor stays stuck [s]', 0.0, 3600.0)


@dataclass(frozen=True)
class VelocityNoiseBurstSpec:
    """Velocity sensor noise burst: white Gaussian noise of std_deg_s on the velocity over the window.

    Own generator (seed, stream 2): one standard normal per sample, in and out of the window.
    """

    onset_s: float = info(5.0, 'start of the burst [s]', 0.0)
    duration_s: float = info(1.0, 'how long the burst lasts [s]', 0.0, 3600.0)
    std_deg_s: float = info(5.0, 'standard deviation of the burst noise on the velocity [deg/s]', 0.0, 1000.0)
    seed: int = info(0, 'seed of the burst noise generator', 0, SEED_MAX)


@dataclass(frozen=True)
class VelocityDropoutSpec:
    """Velocity sensor dropout: only the velocity reads NaN over the window (the angle and the
    pressures keep arriving; sensor_dropout is the whole sample missing)."""

    onset_s: float = info(5.0, 'start of the dropout [s]', 0.0)
    duration_s: float = info(0.5, 'how long the velocity is missing [s]', 0.0, 3600.0)


@dataclass(frozen=True)
class SensorNoiseSpec:
    """Run-wide white Gaussian sensor noise, per channel, on every sample of the run.

    One generator (seed, stream 0) draws four standard normals per sample (angle,
    velocity, chamber 1, chamber 2, in that order) whatever faults are active, so the
    same scenario gives the same measured samples in every runner.
    """

    position_std_deg: float = info(0.01, 'standard deviation of the angle noise [deg]', 0.0, 90.0)
    velocity_std_deg_s: float = info(0.1, 'standard deviation of the velocity noise [deg/s]', 0.0, 1000.0)
    chamber_1_pressure_std_MPa: float = info(0.05, 'standard deviation of the chamber 1 pressure noise [MPa]',
                                             0.0, 100.0)
    chamber_2_pressure_std_MPa: float = info(0.05, 'standard deviation of the chamber 2 pressure noise [MPa]',
                                             0.0, 100.0)
    seed: int = info(0, 'seed of the noise generator', 0, SEED_MAX)


@dataclass(frozen=True)
class Scenario:
    """A run: duration, reference, and the faults that are present (None = absent)."""

    name: str
    duration_s: float
    reference: SineReference
    description: str = ''
    sensor_fault: SensorFaultSpec | None = None
    disturbance: DisturbanceSpec | None = None
    leakage: LeakageSpec | None = None
    sensor_nan: SensorNanSpec | None = None
    position_stuck: PositionStuckSpec | None = None
    position_drift: PositionDriftSpec | None = None
    position_bias: PositionBiasSpec | None = None
    position_noise_burst: PositionNoiseBurstSpec | None = None
    sensor_dropout: SensorDropoutSpec | None = None
    pressure_bias: PressureBiasSpec | None = None
    velocity_bias: VelocityBiasSpec | None = None
    velocity_scale: VelocityScaleSpec | None = None
    velocity_stuck: VelocityStuckSpec | None = None
    velocity_noise_burst: VelocityNoiseBurstSpec | None = None
    velocity_dropout: VelocityDropoutSpec | None = None
    sensor_noise: SensorNoiseSpec | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping that ``scenario_from_dict`` reads back (used in bags' run info)."""
        return {k: v for k, v in asdict(self).items() if v is not None}


#: The fault sections of a scenario (name -> spec class), in the order the injector applies them.
FAULT_SECTIONS = {'sensor_fault': SensorFaultSpec, 'disturbance': DisturbanceSpec, 'leakage': LeakageSpec,
                  'sensor_nan': SensorNanSpec, 'position_stuck': PositionStuckSpec,
                  'position_drift': PositionDriftSpec, 'position_bias': PositionBiasSpec,
                  'position_noise_burst': PositionNoiseBurstSpec, 'sensor_dropout': SensorDropoutSpec,
                  'pressure_bias': PressureBiasSpec, 'velocity_bias': VelocityBiasSpec,
                  'velocity_scale': VelocityScaleSpec, 'velocity_stuck': VelocityStuckSpec,
                  'velocity_noise_burst': VelocityNoiseBurstSpec, 'velocity_dropout': VelocityDropoutSpec,
                  'sensor_noise': SensorNoiseSpec}
#: The velocity-sensor fault classes (issue 15), in FAULT_SECTIONS order.
VELOCITY_FAULT_SECTIONS = ('velocity_bias', 'velocity_scale', 'velocity_stuck', 'velocity_noise_burst',
                           'velocity_dropout')
#: Allowed values of the string fields of fault sections.
CHANNEL_CHOICES = {('sensor_nan', 'channel'): SENSOR_CHANNELS, ('pressure_bias', 'channel'): PRESSURE_CHANNELS}
_SECTIONS = {'reference': SineReference, **FAULT_SECTIONS}


def check_fault_spec(name: str, spec, source: str) -> None:
    """ConfigError naming ``source``, the section and the field if a string field has no allowed value."""
    for (section, field_name), choices in CHANNEL_CHOICES.items():
        if section == name and spec is not None and getattr(spec, field_name) not in choices:
            raise ConfigError(f'{source}: {name}: {field_name} must be one of {", ".join(choices)}, '
                              f'got {getattr(spec, field_name)!r}')


def faults_after_the_run(specs: Mapping[str, Any], duration_s: float) -> list[str]:
    """'name (onset X s)' of each present fault (spec not None) whose onset is at or after the
    end of a ``duration_s`` run: it never acts.  Allowed (a shortened run of a paper case cuts
    off its late faults), but worth a warning."""
    return [f'{name} (onset {spec.onset_s:g} s)' for name, spec in specs.items()
            if spec is not None and getattr(spec, 'onset_s', None) is not None and spec.onset_s >= duration_s]


def scenario_from_dict(data: Any, source: str = '<scenario>') -> Scenario:
    if not isinstance(data, Mapping):
        raise ConfigError(f'{source}: a scenario must be a mapping, got {type(data).__name__}')
    allowed = {'name', 'description', 'duration_s', *_SECTIONS}
    unknown = [key for key in data if key not in allowed]
    if unknown and len(unknown) == len(data):
        # Not one key of a scenario: no scenario at all, whose content is not ours to echo.
        raise ConfigError(f'{source}: not a scenario file (none of its {len(data)} top-level key(s) is a scenario '
                          f'key; allowed: {", ".join(sorted(allowed))})')
    if unknown:
        raise ConfigError(f'{source}: unknown key(s) {describe_keys(unknown)}; allowed: {", ".join(sorted(allowed))}')
    for required in ('name', 'duration_s', 'reference'):
        if required not in data:
            raise ConfigError(f'{source}: missing required key {required!r}')
    duration = data['duration_s']
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not 0 < duration <= 3600:
        raise ConfigError(f'{source}: duration_s must be a number in (0, 3600] s, got {duration!r}')
    sections = {}
    for key, cls in _SECTIONS.items():
        value = data.get(key)
        if value is None:
            continue
        if not isinstance(value, Mapping):
            raise ConfigError(f'{source}: {key} must be a mapping of its fields, got {value!r}')
        sections[key] = from_mapping(cls, value, f'{source}: {key}')
    for key, spec in sections.items():
        check_fault_spec(key, spec, source)
    return Scenario(name=str(data['name']), description=str(data.get('description', '')),
                    duration_s=float(duration), **sections)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file."""
    path = Path(path)
    return scenario_from_dict(load_yaml_file(path, 'scenario file'), str(path))
