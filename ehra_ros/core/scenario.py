"""Scenario files: reference trajectory and fault schedule of one run (YAML).

A scenario is plain YAML (see config/scenarios/case*.yaml); every key is checked, so a
typo or a missing field gives one error line naming the file and the field.  Angles in
the file are in degrees (as in the paper), everything else in SI units.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .parameters import DEG, ConfigError, from_mapping, info


@dataclass(frozen=True)
class SineReference:
    """q_d(t) = offset + amplitude sin(2 pi f t) [deg in the file, rad in code]."""

    amplitude_deg: float = info(10.0, 'reference amplitude [deg]', 0.0, 45.0)
    frequency_hz: float = info(1.0 / (2.0 * math.pi), 'reference frequency [Hz] (1 rad/s = 0.159 Hz)', 0.0, 50.0)
    offset_deg: float = info(0.0, 'reference offset [deg]', -45.0, 45.0)

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        """q_d and its first three time derivatives at t [rad, rad/s, rad/s^2, rad/s^3]."""
        omega = 2.0 * math.pi * self.frequency_hz
        a = self.amplitude_deg * DEG
        s, c = math.sin(omega * t), math.cos(omega * t)
        return (self.offset_deg * DEG + a * s, a * omega * c, -a * omega * omega * s, -a * omega ** 3 * c)


@dataclass(frozen=True)
class SensorFaultSpec:
    """Position-sensor fault, eq 7: f_s' = -k_s f_s + zeta(t) for t >= onset, f_s(onset) = 0.

    zeta(t) = offset + amplitude sin(2 pi f t)  [deg/s]; the paper: 10 + sin(pi t).
    """

    onset_s: float = info(4.0, 'fault onset time [s]', 0.0)
    decay_rate_per_s: float = info(1.0, 'k_s [1/s]', 0.0)
    zeta_offset_deg_s: float = info(10.0, 'constant part of zeta [deg/s]', -1000.0, 1000.0)
    zeta_amplitude_deg_s: float = info(1.0, 'sine amplitude of zeta [deg/s]', 0.0, 1000.0)
    zeta_frequency_hz: float = info(0.5, 'sine frequency of zeta [Hz] (pi rad/s = 0.5 Hz)', 0.0, 1000.0)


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

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping that ``scenario_from_dict`` reads back (used in bags' run info)."""
        return {k: v for k, v in asdict(self).items() if v is not None}


_SECTIONS = {'reference': SineReference, 'sensor_fault': SensorFaultSpec, 'disturbance': DisturbanceSpec,
             'leakage': LeakageSpec, 'sensor_nan': SensorNanSpec}


def scenario_from_dict(data: Any, source: str = '<scenario>') -> Scenario:
    if not isinstance(data, Mapping):
        raise ConfigError(f'{source}: a scenario must be a mapping, got {type(data).__name__}')
    allowed = {'name', 'description', 'duration_s', *_SECTIONS}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f'{source}: unknown key(s) {", ".join(unknown)}; allowed: {", ".join(sorted(allowed))}')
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
    nan = sections.get('sensor_nan')
    if nan is not None and nan.channel not in SENSOR_CHANNELS:
        raise ConfigError(f'{source}: sensor_nan: channel must be one of {", ".join(SENSOR_CHANNELS)}, '
                          f'got {nan.channel!r}')
    return Scenario(name=str(data['name']), description=str(data.get('description', '')),
                    duration_s=float(duration), **sections)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f'scenario file {path} does not exist') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None
    return scenario_from_dict(data, str(path))
