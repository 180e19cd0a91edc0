"""Physical and design parameters with SI units, and their YAML files.

Every default here equals Table 1 of the paper (or is a documented choice where the
paper is silent).  The shipped ``config/<node>.yaml`` files use the ROS 2 parameter
file layout (``/**: ros__parameters: {...}``) so that the nodes load them with
``--ros-args --params-file`` and the in-process runner reads the very same files;
``test_config_files_match_defaults`` keeps the two in step.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping


DEG = math.pi / 180.0  # one degree in radians
MPA = 1.0e6            # one megapascal in pascals


class ConfigError(ValueError):
    """A parameter or scenario file is malformed or holds an invalid value."""


@dataclass(frozen=True)
class ParameterInfo:
    """Description and allowed closed range [minimum, maximum] of one parameter."""

    description: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False  # True: value must be > minimum


def info(default, description: str, minimum=None, maximum=None, exclusive_minimum=False):
    """A dataclass field with a default, a description and an allowed range."""
    return dataclasses.field(default=default, metadata={
        'info': ParameterInfo(description, minimum, maximum, exclusive_minimum)})


def parameter_infos(cls) -> dict[str, ParameterInfo]:
    return {f.name: f.metadata['info'] for f in fields(cls) if 'info' in f.metadata}


def validate(obj) -> None:
    """Raise ConfigError naming the first parameter outside its allowed range."""
    for name, pinfo in parameter_infos(type(obj)).items():
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value):
            raise ConfigError(f'{type(obj).__name__}.{name} = {value!r} is not finite')
        low, high = pinfo.minimum, pinfo.maximum
        too_low = low is not None and (value <= low if pinfo.exclusive_minimum else value < low)
        too_high = high is not None and value > high
        if too_low or too_high:
            lo = '-inf' if low is None else f'{low:g}'
            hi = 'inf' if high is None else f'{high:g}'
            bracket = '(' if pinfo.exclusive_minimum else '['
            raise ConfigError(f'parameter {name} = {value!r} is out of range; allowed {bracket}{lo}, {hi}]'
                              f' ({pinfo.description})')


def from_mapping(cls, values: Mapping[str, Any], source: str = ''):
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and bad types."""
    known = {f.name: f for f in fields(cls)}
    where = f' in {source}' if source else ''
    unknown = [key for key in values if key not in known]
    if unknown:
        from .input_files import describe_keys

        raise ConfigError(f'unknown parameter(s) {describe_keys(unknown, "parameter")}{where}; '
                          f'known: {", ".join(sorted(known))}')
    defaults = cls()
    kwargs = {}
    for name, value in values.items():
        default = getattr(defaults, name)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(default, tuple) and isinstance(value, list):
            value = tuple(value)
        if type(value) is not type(default):
            raise ConfigError(f'parameter {name}{where} must be {type(default).__name__}, got {_shown(value)}')
        kwargs[name] = value
    try:
        obj = cls(**kwargs)
        validate(obj)  # dataclasses without __post_init__ are validated here
    except ConfigError as exc:
        raise ConfigError(f'{exc}{where}') from None
    return obj


def _shown(value) -> str:
    """A value for an error line: numbers, booleans and identifier-like strings as they are,
    anything else only by its type (a file's content is not echoed)."""
    from .input_files import quotable

    if isinstance(value, (bool, int, float)) or quotable(value):
        return repr(value)
    return f'a {type(value).__name__}'


def dataclass_subset(cls, values: Mapping[str, Any], source: str = ''):
    """Build ``cls`` from the keys of ``values`` that belong to it (others ignored)."""
    names = {f.name for f in fields(cls)}
    return from_mapping(cls, {k: v for k, v in values.items() if k in names}, source)


def reject_unknown(values: Mapping[str, Any], known: set[str], source: str) -> None:
    """ConfigError naming any key of ``values`` outside ``known`` (catches typos in files)."""
    unknown = [key for key in values if key not in known]
    if unknown:
        from .input_files import describe_keys

        raise ConfigError(f'{source}: unknown parameter(s) {describe_keys(unknown, "parameter")}')



#: Controller-model parameters mistuned against the true plant (the robustness study's
#: corners and the sweep's random mismatch): J, B, beta_e, k_t, C0.
MISMATCHED_MODEL_FIELDS = ('inertia_kg_m2', 'viscous_friction_N_m_s_rad', 'bulk_modulus_Pa',
                           'valve_gain_m3_s_V_sqrtPa', 'nominal_leakage_m5_N_s')


def mistuned_model(model, factors):
    """``model`` (a PlantParameters) with each named field multiplied by its factor
    (``factors``: (field name, factor) pairs)."""
    return dataclasses.replace(model, **{name: getattr(model, name) * factor for name, factor in factors})

@dataclass(frozen=True)
class PlantParameters:
    """EHRA and servo-valve (paper Table 1, SI units), plus integrator settings.

    The paper gives no trapped volumes V01, V02.  We take V01 = V02 = 1.2e-4 m^3: a
    vane actuator with A = 1.2e-4 m^3/rad and a +-1 rad (+-57 deg) stroke holds
    A * 1 rad = 1.2e-4 m^3 in each chamber at mid stroke.  This puts the hydraulic
    natural frequency at sqrt(beta_e A^2 (1/V1 + 1/V2) / J) = 986 rad/s (157 Hz), a
    typical value for such rigs, well above the 1 rad/s reference.
    """

    inertia_kg_m2: float = info(0.37, 'moment of inertia J [kg m^2]', 0.0, exclusive_minimum=True)
    displacement_m3_rad: float = info(1.2e-4, 'actuator displacement A [m^3/rad]', 0.0, exclusive_minimum=True)
    viscous_friction_N_m_s_rad: float = info(45.0, 'viscous friction B [N m s/rad]', 0.0)
    supply_pressure_Pa: float = info(10.0e6, 'supply pressure Ps [Pa]', 0.0, exclusive_minimum=True)
    return_pressure_Pa: float = info(0.1e6, 'return pressure Pr [Pa]', 0.0)
    bulk_modulus_Pa: float = info(1.5e9, 'effective bulk modulus beta_e [Pa]', 0.0, exclusive_minimum=True)
    valve_gain_m3_s_V_sqrtPa: float = info(2.0e-8, 'servo-valve flow gain k_t [m^3/s/V/Pa^0.5]', 0.0,
                                           exclusive_minimum=True)
    nominal_leakage_m5_N_s: float = info(1.8e-12, 'nominal internal leakage coefficient C0 [m^5/(N s)]', 0.0)
    chamber_1_initial_volume_m3: float = info(1.2e-4, 'trapped volume V01 of chamber 1 at q = 0 [m^3]', 0.0,
                                              exclusive_minimum=True)
    chamber_2_initial_volume_m3: float = info(1.2e-4, 'trapped volume V02 of chamber 2 at q = 0 [m^3]', 0.0,
                                              exclusive_minimum=True)
    valve_saturation_V: float = info(10.0, 'valve command saturation |u| <= u_max [V]', 0.0, exclusive_minimum=True)
    valve_laminar_pressure_Pa: float = info(1.0e5, 'valve pressure drop below which orifice flow is laminar [Pa]',
                                            0.0, exclusive_minimum=True)
    leakage_laminar_pressure_Pa: float = info(1.0e3, 'load pressure below which fault leakage is laminar [Pa]',
                                              0.0, exclusive_minimum=True)
    integration_step_s: float = info(1.0e-4, 'fixed RK4 sub-step of the plant [s]', 0.0, 1.0e-3,
                                     exclusive_minimum=True)
    initial_angle_rad: float = info(0.0, 'initial angle q(0) [rad]', -0.5, 0.5)
    # A runaway (a foreign command, a failed controller) must hit a stop as on a real
    # actuator, not turn the vane through 900 deg: 45 deg is beyond the paper's +-30 deg
    # working range and inside the chambers' +-1 rad (57 deg) stroke.
    end_stop_angle_rad: float = info(math.radians(45.0), 'vane end stops at +-this angle [rad] (inelastic: the '
                                     'vane stops there; default 45 deg, beyond the paper\'s +-30 deg working range)',
                                     0.0, 1.0, exclusive_minimum=True)

    def __post_init__(self):
        validate(self)
        if self.return_pressure_Pa >= self.supply_pressure_Pa:
            raise ConfigError('return_pressure_Pa must be below supply_pressure_Pa')
        if abs(self.initial_angle_rad) > self.end_stop_angle_rad:
            raise ConfigError('initial_angle_rad must lie between the end stops (+-end_stop_angle_rad)')
