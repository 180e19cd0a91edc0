"""Naming a controller or an FDI: one of ours, ``package.module:Class``, or an entry point.

A name is looked up in this order:
  1. ours: a key of model.controllers.CONTROLLER_FACTORIES, or 'nuio' for the FDI;
  2. ``package.module:Class`` (a colon): the class imported from that module;
  3. any other name: the entry point of that name in the group ``ehra_ros.controllers`` or
     ``ehra_ros.fdis`` of an installed package (importlib.metadata).

A plugin class implements model.protocols.Controller or Fdi (subclassing ControllerBase /
FdiBase gives the optional members their defaults) and is built as

    cls(parameters, model, period_s)

``model`` is the PlantParameters of its own model (controller.yaml's or fdi.yaml's ``model``
section), ``period_s`` the control period [s], and ``parameters`` the ``plugin`` section of
controller.yaml / fdi.yaml: an instance of the class's ``Parameters`` dataclass when it
declares one (unknown keys, bad types and its own ``__post_init__`` checks are refused with
one line), else a plain dict.  ``accepts_arrays = True`` tells the sweep that one instance
may run all its lanes at once: the model's fields, the sample's and the FDI output's fields
are then arrays with one element per lane, and ``compute`` returns an array of commands
(``update`` an FdiOutput of arrays).

Every failure to name, import or build a plugin is a ConfigError with one line naming it.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import math
from dataclasses import dataclass, is_dataclass
from typing import Any, Mapping

from .observer import FdiOutput
from .parameters import ConfigError, from_mapping
from .plant import SensorSample
from .protocols import CONTROLLER_MEMBERS, FDI_MEMBERS, Controller, Fdi, FdiBase, Members

CONTROLLER_GROUP = 'ehra_ros.controllers'
FDI_GROUP = 'ehra_ros.fdis'
#: Our FDI, the default fdi_type.
NUIO = 'nuio'
#: The section of controller.yaml / fdi.yaml that holds a plugin's parameters.
PLUGIN_SECTION = 'plugin'


@dataclass(frozen=True)
class PluginKind:
    role: str            # 'controller' or 'FDI', in messages
    key: str             # its parameter: controller_type or fdi_type
    group: str           # the entry-point group
    protocol: type
    members: Members


#: What a plugin class declares for its construction (model.protocols).
CLASS_ATTRIBUTES = ('Parameters', 'accepts_arrays')
CONTROLLER = PluginKind('controller', 'controller_type', CONTROLLER_GROUP, Controller, CONTROLLER_MEMBERS)
FDI = PluginKind('FDI', 'fdi_type', FDI_GROUP, Fdi, FDI_MEMBERS)


def run_label(controller_type: str, fdi_type: str = NUIO) -> str:
    """The name a run is reported under: its controller, and its FDI when that is not our NUIO."""
    return controller_type if fdi_type == NUIO else f'{controller_type}+{fdi_type}'


def _one_line(exc: BaseException) -> str:
    return f'{type(exc).__name__}: {" ".join(str(exc).split())}'


def load_class(name: str, kind: PluginKind, ours: tuple = ()) -> type:
    """The class a plugin name stands for (module doc), checked for the protocol's methods."""
    if ':' in name:
        module_name, _, attribute = name.partition(':')
        if not module_name or not attribute:
            raise ConfigError(f'{kind.role} {name!r}: a plugin is named package.module:Class')
        try:
            obj = importlib.import_module(module_name)
        except Exception as exc:   # noqa: BLE001 - any import failure of user code is one line
            raise ConfigError(f'{kind.role} {name!r}: cannot import module {module_name!r} ({_one_line(exc)})') \
                from None
        for part in attribute.split('.'):
            try:
                obj = getattr(obj, part)
            except AttributeError:
                raise ConfigError(f'{kind.role} {name!r}: module {module_name!r} has no {attribute!r}') from None
    else:
        obj = _entry_point_object(name, kind, ours)
    if not isinstance(obj, type):
        raise ConfigError(f'{kind.role} {name!r} is {type(obj).__name__}, not a class')
    # The protocol's methods and its class attributes (Parameters, accepts_arrays) are checked
    # here, once, so the rig never has to probe for them.
    missing = [m for m in kind.members.methods if not callable(getattr(obj, m, None))]
    missing += [a for a in CLASS_ATTRIBUTES if not hasattr(obj, a)]
    if missing:
        raise ConfigError(f'{kind.role} {name!r} ({obj.__module__}.{obj.__qualname__}) lacks '
                          f'{", ".join(missing)} of ehra_ros.model.protocols.{kind.protocol.__name__} (subclass '
                          f'{kind.protocol.__name__}Base for the defaults of the optional ones)')
    return obj


#: Entry points loaded so far, (group, name) -> object: a sweep builds a plugin once per lane, and
#: scanning the installed distributions for a group takes milliseconds.
_LOADED_ENTRY_POINTS: dict[tuple[str, str], Any] = {}


def _entry_point_object(name: str, kind: PluginKind, ours: tuple):
    key = (kind.group, name)
    if key in _LOADED_ENTRY_POINTS:
        return _LOADED_ENTRY_POINTS[key]
    points = [point for point in importlib.metadata.entry_points(group=kind.group) if point.name == name]
    if not points:
        raise ConfigError(f'unknown {kind.key} {name!r}: choose one of {", ".join(ours)}, a '
                          f'package.module:Class, or an entry point of an installed package in the group '
                          f'{kind.group}')
    try:
        obj = points[0].load()
    except Exception as exc:   # noqa: BLE001
        raise ConfigError(f'{kind.role} {name!r}: entry point {points[0].value!r} cannot be loaded '
                          f'({_one_line(exc)})') from None
    _LOADED_ENTRY_POINTS[key] = obj
    return obj


def plugin_parameters(cls: type, values: Mapping[str, Any], name: str, source: str):
    """The plugin's parameters from its section: its ``Parameters`` dataclass, else a dict."""
    declared = cls.Parameters
    if declared is None:
        return dict(values)
    if not (isinstance(declared, type) and is_dataclass(declared)):
        raise ConfigError(f'plugin {name!r}: its Parameters is not a dataclass')
    try:
        return from_mapping(declared, dict(values), f'{source} section {PLUGIN_SECTION}')
    except ConfigError as exc:
        raise ConfigError(f'plugin {name!r}: {exc}') from None
    except Exception as exc:   # noqa: BLE001 - its own __post_init__ refusing the values
        raise ConfigError(f'plugin {name!r} refuses its parameters in {source} ({_one_line(exc)})') from None


def build(name: str, kind: PluginKind, values: Mapping[str, Any], model, period_s: float, source: str,
          ours: tuple = ()):
    """An instance of the plugin ``name`` (module doc), checked against the protocol."""
    cls = load_class(name, kind, ours)
    parameters = plugin_parameters(cls, values, name, source)
    try:
        instance = cls(parameters, model, period_s)
    except Exception as exc:   # noqa: BLE001
        raise ConfigError(f'{kind.role} {name!r} cannot be built ({_one_line(exc)})') from None
    missing = [a for a in kind.members.attributes if not hasattr(instance, a)]
    if missing:
        raise ConfigError(f'{kind.role} {name!r} lacks the attribute(s) {", ".join(missing)} of '
                          f'ehra_ros.model.protocols.{kind.protocol.__name__} (subclass '
                          f'{kind.protocol.__name__}Base for the defaults)')
    return instance


def accepts_arrays(name: str, kind: PluginKind) -> bool:
    """Whether the plugin says one instance may run all lanes of the sweep at once."""
    return bool(load_class(name, kind).accepts_arrays)


class SafeFdi(FdiBase):
    """Guards a plugin FDI: an exception in ``update`` or an output that is not an FdiOutput of
    this sample is an invalid sample (NaN estimates, flag held, ``sensor_valid`` False), which a
    controller reading the estimate meets with SafeController's held command, then 0 V.
    ``faults`` counts such samples, ``first_fault`` says what the first one was."""

    def __init__(self, inner: Fdi, name: str):
        self.inner, self.name = inner, name
        self.faults = 0
        self.first_fault = ''
        self._flag = False

    @property
    def flag_rises(self) -> int:
        return self.inner.flag_rises

    def reset_flag(self) -> None:
        self.inner.reset_flag()

    def update(self, sample: SensorSample) -> FdiOutput:
        try:
            out = self.inner.update(sample)
            if not isinstance(out, tuple) or len(out) != len(FdiOutput._fields):
                raise TypeError(f'update returned {type(out).__name__}, not an FdiOutput')
            out = FdiOutput(float(out[0]), float(out[1]), float(out[2]), bool(out[3]), float(out[4]), bool(out[5]))
        except Exception as exc:   # noqa: BLE001 - the plugin's own failure is an invalid sample
            self.faults += 1
            if not self.first_fault:
                self.first_fault = f't = {sample.time_s:g} s: {_one_line(exc)}'
            return FdiOutput(sample.time_s, math.nan, math.nan, self._flag, math.nan, False)
        self._flag = out.fault_detected
        return out


def make_fdi(config) -> Fdi:
    """The FDI of a RigConfig: our NUIO for fdi_type 'nuio', else the plugin in its SafeFdi."""
    if config.fdi_type == NUIO:
        from .nuio_design import cached_design
        from .observer import Nuio

        return Nuio(cached_design(config.nuio_design), config.fdi, config.fdi_model, config.control_period_s)
    inner = build(config.fdi_type, FDI, dict(config.fdi_plugin), config.fdi_model, config.control_period_s,
                  'fdi.yaml', (NUIO,))
    return SafeFdi(inner, config.fdi_type)
