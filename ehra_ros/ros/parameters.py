"""A node's parameters: declared with descriptors (description, range) and checked, from a
list of :class:`ParameterSpec` or from a model parameter dataclass, and the rig-wide ones
(config/rig.yaml, ``contract.RIG_PARAMETERS``).  A bad value is one :class:`ParameterError` line."""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, fields
from typing import Any, Iterable, Optional

from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from . import contract
from ..model.config import resolve_scenario
from ..model.parameters import ConfigError, from_mapping, parameter_infos
from ..model.scenario import Scenario, load_scenario


class ParameterError(ValueError):
    """A parameter value is of the wrong type or out of its allowed range."""

    def __init__(self, node_name: str, parameter: str, value: Any, allowed: str):
        self.node_name = node_name
        self.parameter = parameter
        self.value = value
        self.allowed = allowed
        super().__init__(
            f"node '{node_name}': parameter '{parameter}' = {value!r} is invalid; "
            f'allowed: {allowed}')


@dataclass(frozen=True)
class ParameterSpec:
    """One node parameter.

    Attributes:
        name: parameter name.
        default: default value (its Python type is the parameter type unless
            ``type`` is given). ``float`` parameters accept integer overrides
            (``-p x:=5`` means 5.0).
        description: human-readable text incl. unit, shown by ``ros2 param describe``.
        min: inclusive lower bound (numeric parameters only), ``None`` = unbounded.
        max: inclusive upper bound (numeric parameters only), ``None`` = unbounded.
        type: ``float``, ``int``, ``bool``, ``str`` or ``list``; inferred from
            ``default`` when ``None``.
    """

    name: str
    default: Any
    description: str = ''
    min: Optional[float] = None
    max: Optional[float] = None
    type: Optional[type] = None

    @property
    def value_type(self) -> type:
        return self.type if self.type is not None else type(self.default)

    def allowed_text(self) -> str:
        """Describe the allowed values, e.g. ``float in [0.0, 10.0]``."""
        kind = self.value_type.__name__
        if self.min is None and self.max is None:
            return f'any {kind}'
        low = '-inf' if self.min is None else repr(self.value_type(self.min))
        high = 'inf' if self.max is None else repr(self.value_type(self.max))
        return f'{kind} in [{low}, {high}]'


_INT64_MAX = 2**63 - 1


def _descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=spec.name, description=spec.description)
    kind = spec.value_type
    if spec.min is not None or spec.max is not None:
        if kind is float:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-sys.float_info.max if spec.min is None else float(spec.min),
                to_value=sys.float_info.max if spec.max is None else float(spec.max),
                step=0.0)]
        elif kind is int:
            descriptor.integer_range = [IntegerRange(
                from_value=-_INT64_MAX if spec.min is None else int(spec.min),
                to_value=_INT64_MAX if spec.max is None else int(spec.max),
                step=0)]
        else:
            raise ValueError(f'parameter {spec.name!r}: min/max given for non-numeric type {kind}')
    return descriptor


def _value_is_valid(spec: ParameterSpec, value: Any) -> bool:
    kind = spec.value_type
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if math.isnan(value):
            return False
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return False
    elif kind is list:
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            return False  # rclpy returns array parameters as list or array.array
    elif not isinstance(value, kind):
        return False
    if spec.min is not None and value < spec.min:
        return False
    if spec.max is not None and value > spec.max:
        return False
    return True


def _overrides(node: Node) -> dict:
    """The node's parameter overrides (``--ros-args -p``/``--params-file``), name -> Parameter.

    rclpy has no public getter: ``Node._parameter_overrides`` is the (private, but stable since
    Foxy) dict it reads overrides from at declare time.  This is the one place that touches it:
    an integer override of a float parameter must be widened before ``declare_parameter`` sees
    it, and a rejected value must be named in our one-line error.
    """
    overrides = getattr(node, '_parameter_overrides', None)
    return overrides if isinstance(overrides, dict) else {}


def _widen_integer_override(node: Node, spec: ParameterSpec) -> None:
    """Turn an integer override of a float parameter (``-p x:=5``) into 5.0 (rclpy would
    otherwise reject it with InvalidParameterTypeException)."""
    if spec.value_type is not float:
        return
    overrides = _overrides(node)
    override = overrides.get(spec.name)
    if override is not None and override.type_ == Parameter.Type.INTEGER:
        overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE, float(override.value))


def _override_value(node: Node, name: str) -> Any:
    override = _overrides(node).get(name)
    return None if override is None else override.value


def declare_parameters(node: Node, specs: Iterable[ParameterSpec]) -> dict:
    """Declare ``specs`` on ``node`` and return ``{name: value}``.

    Each parameter gets a ``ParameterDescriptor`` with its description and, for
    numeric parameters with ``min``/``max``, a ``FloatingPointRange`` /
    ``IntegerRange`` (so rclpy also enforces the range on later ``set``).

    Raises:
        ParameterError: a value (override from ``--ros-args -p`` or a params
            file) has the wrong type or is out of range. The message names the
            node, the parameter, the value and the allowed range.
    """
    node_name = node.get_name()
    values = {}
    for spec in specs:
        if spec.value_type is float and isinstance(spec.default, int) and not isinstance(
                spec.default, bool):
            spec = ParameterSpec(spec.name, float(spec.default), spec.description, spec.min,
                                 spec.max, float)
        if not _value_is_valid(spec, spec.default):
            raise ValueError(f'{node_name}: default of parameter {spec.name!r} '
                             f'({spec.default!r}) violates its own spec ({spec.allowed_text()})')
        _widen_integer_override(node, spec)
        try:
            # rclpy infers the parameter type from the default (lists -> arrays).
            parameter = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except (InvalidParameterValueException, InvalidParameterTypeException) as error:
            raise ParameterError(node_name, spec.name, _override_value(node, spec.name),
                                 spec.allowed_text()) from error
        value = parameter.value
        if not _value_is_valid(spec, value):
            raise ParameterError(node_name, spec.name, value, spec.allowed_text())
        if spec.value_type is float:
            value = float(value)
        values[spec.name] = value
    return values


@dataclass(frozen=True)
class RigSettings:
    control_period_s: float
    scenario_path: str
    scenario: Scenario
    recording: bool


def declare_rig_parameters(node) -> RigSettings:
    """The rig-wide parameters of config/rig.yaml (ehra_ros.ros.contract.RIG_PARAMETERS)."""
    values = declare_parameters(node, [ParameterSpec(p.name, p.default, p.description, p.minimum, p.maximum)
                                       for p in contract.RIG_PARAMETERS])
    path = resolve_scenario(values['scenario'])
    scenario = load_scenario(path)
    if values['duration_s'] > 0.0:
        scenario = dataclasses.replace(scenario, duration_s=values['duration_s'])
    return RigSettings(values['control_period_s'], str(path), scenario, values['recording'])


def dataclass_specs(cls, prefix: str = '', defaults=None, only=None) -> list[ParameterSpec]:
    """One ParameterSpec per field of a model parameter dataclass (description and range);
    ``only``: just the fields of these names."""
    instance = defaults if defaults is not None else cls()
    infos = parameter_infos(cls)
    specs = []
    for f in fields(cls):
        if only is not None and f.name not in only:
            continue
        value = getattr(instance, f.name)
        if isinstance(value, tuple):
            value = [float(v) for v in value]
        pinfo = infos.get(f.name)
        specs.append(ParameterSpec(prefix + f.name, value, pinfo.description if pinfo else f.name,
                                   pinfo.minimum if pinfo else None, pinfo.maximum if pinfo else None))
    return specs


def declare_dataclass(node, cls, prefix: str = '', defaults=None):
    """Declare the fields of ``cls`` as parameters '<prefix><field>' and build it (validated)."""
    values = declare_parameters(node, dataclass_specs(cls, prefix, defaults))
    return dataclass_from_parameters(cls, values, prefix, node.get_name())


def dataclass_from_parameters(cls, values: dict, prefix: str, source: str):
    mapping = {}
    for f in fields(cls):
        value = values[prefix + f.name]
        mapping[f.name] = tuple(value) if isinstance(getattr(cls(), f.name), tuple) else value
    try:
        return from_mapping(cls, mapping, source)
    except ConfigError as exc:
        raise ConfigError(f'{source}: {exc}' if not str(exc).startswith(source) else str(exc)) from None


def declare_plugin_section(node, parameters_type, prefix: str = 'plugin.') -> tuple:
    """A plugin's parameter section (model.plugins) as (key, value) pairs in key order: declared
    from its ``Parameters`` dataclass (defaults, types), or, for a plugin without one, the
    overrides under ``prefix`` declared as they are."""
    if parameters_type is not None:
        values = declare_parameters(node, dataclass_specs(parameters_type, prefix))
        return tuple(sorted((name[len(prefix):], value) for name, value in values.items()))
    section = {name[len(prefix):]: override.value for name, override in _overrides(node).items()
               if name.startswith(prefix)}
    for name, value in section.items():
        node.declare_parameter(prefix + name, value)
    return tuple(sorted(section.items()))
