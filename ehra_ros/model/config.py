"""Locating and reading the shipped config/ files (the same ones the nodes load).

Layout (ROS 2 parameter files, nested keys become dotted parameter names):
  config/rig.yaml         run-wide: RIG_PARAMETERS (all nodes read it)
  config/plant.yaml       PlantParameters
  config/fdi.yaml         threshold, LMI design parameters, model.* (the observer's model)
  config/controller.yaml  controller_type, backstepping.*, pid.*, model.* (controller's model)
  config/scenarios/*.yaml scenario files (plain YAML)
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from .controllers import BacksteppingParameters, ControllerConfig, FlowFtcParameters, PidParameters
from .isolation import IsolationParameters
from .nuio_design import NuioDesignParameters
from .observer import FdiParameters
from .plugins import NUIO, PLUGIN_SECTION
from .parameters import ConfigError, PlantParameters, dataclass_subset, reject_unknown
from .rig import RIG_PARAMETERS
from .scenario import Scenario, load_scenario
from .yaml_files import read_parameter_file


def config_dir() -> Path:
    """$EHRA_CONFIG_DIR, else the source tree's config/, else the installed share dir."""
    env = os.environ.get('EHRA_CONFIG_DIR')
    if env:
        return Path(env)
    source = Path(__file__).resolve().parents[2] / 'config'
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory('ehra_ros')) / 'config'
    except Exception:  # noqa: BLE001 - no ament index: fall through to a clear error
        raise ConfigError('cannot find the ehra_ros config directory; set EHRA_CONFIG_DIR') from None


def resolve_scenario(name_or_path: str) -> Path:
    """'case3' -> config/scenarios/case3.yaml; anything with a suffix or slash is a path."""
    if name_or_path.endswith(('.yaml', '.yml')) or os.sep in name_or_path:
        return Path(name_or_path)
    return config_dir() / 'scenarios' / f'{name_or_path}.yaml'


def flatten(values: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}, the way ROS 2 names nested parameters."""
    flat = {}
    for key, value in values.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def section(flat: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The entries of ``flat`` under 'prefix.' with the prefix removed."""
    start = prefix + '.'
    return {k[len(start):]: v for k, v in flat.items() if k.startswith(start)}


def controller_config_from(flat: Mapping[str, Any], source: str = '') -> ControllerConfig:
    return ControllerConfig(
        controller_type=str(flat.get('controller_type', 'abtsmc')),
        invalid_input_hold_s=float(flat.get('invalid_input_hold_s', ControllerConfig.invalid_input_hold_s)),
        computation_delay_steps=flat.get('computation_delay_steps', ControllerConfig.computation_delay_steps),
        backstepping=dataclass_subset(BacksteppingParameters, section(flat, 'backstepping'), source),
        pid=dataclass_subset(PidParameters, section(flat, 'pid'), source),
        flow_ftc=dataclass_subset(FlowFtcParameters, section(flat, 'flow_ftc'), source),
        isolation=dataclass_subset(IsolationParameters, section(flat, 'isolation'), source),
        model=dataclass_subset(PlantParameters, section(flat, 'model'), source),
        plugin=plugin_section(flat))


def plugin_section(flat: Mapping[str, Any]) -> tuple:
    """The (key, value) pairs of a file's plugin section (model.plugins), in key order."""
    return tuple(sorted(section(flat, PLUGIN_SECTION).items()))


@dataclass(frozen=True)
class RigConfig:
    control_period_s: float
    scenario: Scenario
    plant: PlantParameters
    fdi: FdiParameters
    nuio_design: NuioDesignParameters
    fdi_model: PlantParameters
    controller: ControllerConfig
    #: The FDI: 'nuio' (ours) or a plugin (model.plugins), with its plugin section of fdi.yaml.
    fdi_type: str = NUIO
    fdi_plugin: tuple = ()


#: The paper's seven RBF centres per axis (eqs 30-33), used on the diagonal c_j = (c, c).
PAPER_RBF_CENTRES_DEG = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)


def literal_paper_choices(config: RigConfig) -> RigConfig:
    """``config`` with the paper's open choices taken literally, as this project took them before
    issue 13 (docs/paper_vs_ours.md): the f_a_hat projection bound from |P_L| <= Ps - Pr, the
    paper's diagonal RBF centres with lambda_1 = 0.1, d_hat in the virtual controls' derivatives, the PID derivative as the backward
    difference of the error, and eq 23 evaluated every sample."""
    backstepping = dataclasses.replace(
        config.controller.backstepping, max_load_pressure_Pa=config.plant.supply_pressure_Pa - config.plant.return_pressure_Pa,
        rbf_centre_layout='diagonal', rbf_weight_decay=0.1, rbf_centres_deg=PAPER_RBF_CENTRES_DEG,
        rbf_velocity_centres_deg_s=PAPER_RBF_CENTRES_DEG, virtual_control_derivative='with_disturbance_estimate')
    pid = dataclasses.replace(config.controller.pid, derivative_source='error_difference')
    controller = dataclasses.replace(config.controller, backstepping=backstepping, pid=pid)
    return dataclasses.replace(config, controller=controller, fdi=dataclasses.replace(config.fdi, flag_policy='literal'))


#: The graph nodes that read each parameter file (scripts/run_rig.sh passes it to them): its
#: node-name key must match every one of them, or rcl would hand some of them nothing.
PARAMETER_FILE_READERS = {
    'rig': ('plant', 'fault_injector', 'fdi', 'controller', 'recorder'),
    'plant': ('plant', 'fault_injector'),
    'fdi': ('fdi',),
    'controller': ('controller',),
}


def read_flat(name: str, directory: Path | None = None) -> dict[str, Any]:
    """The flattened ros__parameters of config/<name>.yaml, as rcl hands them to its nodes."""
    return flatten(read_parameter_file((directory or config_dir()) / f'{name}.yaml', PARAMETER_FILE_READERS[name]))


def load_rig_config(scenario: str | None = None, controller_type: str | None = None,
                    control_period_s: float | None = None, directory: Path | None = None,
                    fdi_type: str | None = None) -> RigConfig:
    """The full configuration of a run from config/ files, with optional overrides."""
    rig = read_flat('rig', directory)
    plant = read_flat('plant', directory)
    fdi = read_flat('fdi', directory)
    controller = read_flat('controller', directory)
    reject_unknown(rig, {'use_sim_time', *(p.name for p in RIG_PARAMETERS)}, 'rig.yaml')
    reject_unknown(plant, field_names(PlantParameters), 'plant.yaml')
    model_names = field_names(PlantParameters, 'model.')
    reject_unknown(without_plugin_section(fdi), {'fdi_type'} | field_names(FdiParameters)
                   | field_names(NuioDesignParameters) | model_names, 'fdi.yaml')
    reject_unknown(without_plugin_section(controller), flat_field_names(ControllerConfig) - {'plugin'},
                   'controller.yaml')
    if controller_type is not None:
        controller['controller_type'] = controller_type
    period = float(control_period_s if control_period_s is not None else rig['control_period_s'])
    run_scenario = load_scenario(resolve_scenario(scenario or str(rig['scenario'])))
    if float(rig.get('duration_s', 0.0)) > 0.0:
        run_scenario = dataclasses.replace(run_scenario, duration_s=float(rig['duration_s']))
    return RigConfig(
        control_period_s=period,
        scenario=run_scenario,
        plant=dataclass_subset(PlantParameters, plant, 'plant.yaml'),
        fdi=dataclass_subset(FdiParameters, fdi, 'fdi.yaml'),
        nuio_design=dataclass_subset(NuioDesignParameters, fdi, 'fdi.yaml'),
        fdi_model=dataclass_subset(PlantParameters, section(fdi, 'model'), 'fdi.yaml'),
        controller=controller_config_from(controller, 'controller.yaml'),
        fdi_type=str(fdi_type if fdi_type is not None else fdi.get('fdi_type', NUIO)),
        fdi_plugin=plugin_section(fdi))


def without_plugin_section(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``flat`` without its plugin section (which the plugin's own dataclass checks)."""
    start = PLUGIN_SECTION + '.'
    return {k: v for k, v in flat.items() if not k.startswith(start)}


def field_names(cls, prefix: str = '') -> set[str]:
    """'<prefix><field>' for every field of a parameter dataclass (the keys a file may hold)."""
    return {prefix + f.name for f in fields(cls)}


def flat_field_names(cls) -> set[str]:
    """The keys a flat file may hold for ``cls``: its plain fields, and '<section>.<field>' for
    each nested parameter section (a field with a default_factory)."""
    names = set()
    for f in fields(cls):
        names |= {f.name} if f.default_factory is MISSING else field_names(f.default_factory, f.name + '.')
    return names


def dataclass_defaults(cls) -> dict[str, Any]:
    obj = cls()
    return {f.name: getattr(obj, f.name) for f in fields(cls)}
