"""The Controller / Fdi protocols (model.protocols) and plugins named by the user (model.plugins)."""
import math

import numpy as np
import pytest

from ehra_ros.model.controllers import CONTROLLER_FACTORIES, CONTROLLER_TYPES, ControllerConfig, SafeController
from ehra_ros.model.isolation import HEALTHY
from ehra_ros.model.observer import FdiOutput, Nuio
from ehra_ros.model.parameters import PlantParameters
from ehra_ros.model.plant import SensorSample
from ehra_ros.model.protocols import Controller, ControllerBase, Fdi
from ehra_ros.model.nuio_design import cached_design
from ehra_ros.model.config import load_rig_config
from ehra_ros.sim.sweep import vectorised

PERIOD = 1e-3
REFERENCE = (0.0, 0.0, 0.0, 0.0)


def sample_at(t=0.0, angle=0.0, velocity=0.0):
    return SensorSample(t, angle, velocity, 5.0e6, 5.0e6)


def fdi_of(sample, valid=True):
    return FdiOutput(sample.time_s, sample.angle_rad, 0.0, False, sample.angle_rad, valid)


# --- the protocols ------------------------------------------------------------------------------

@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_our_controllers_implement_the_protocol(kind):
    inner = CONTROLLER_FACTORIES[kind](ControllerConfig(controller_type=kind), PERIOD)
    assert isinstance(inner, Controller)
    assert isinstance(inner.compute(sample_at(), fdi_of(sample_at()), REFERENCE), float)
    code, onset = inner.isolation()
    assert isinstance(code, int) and (math.isnan(onset) or onset >= 0.0)
    assert len(inner.estimates()) == 2


def test_the_nuio_implements_the_fdi_protocol():
    config = load_rig_config()
    nuio = Nuio(cached_design(config.nuio_design), config.fdi, config.fdi_model, PERIOD)
    assert isinstance(nuio, Fdi)
    assert type(nuio.update(sample_at())) is FdiOutput


@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_our_lanes_implement_the_lane_protocol(kind):
    config = load_rig_config()
    lanes = vectorised.LANE_CONTROLLERS[kind](config.controller, [config.controller.model] * 2, PERIOD)
    scalar = CONTROLLER_FACTORIES[kind](config.controller, PERIOD)
    assert isinstance(lanes, vectorised.LaneController)
    for name in ('reads_angle_channel', 'reads_velocity_channel', 'reads_fdi_estimate'):
        assert getattr(lanes, name) == getattr(scalar, name), name


class Recording(ControllerBase):
    """Declares every optional capability and records the calls SafeController makes."""

    reads_velocity_channel = False

    def __init__(self):
        self.calls = []

    def compute(self, sample, fdi, reference):
        self.calls.append('compute')
        return 1.0

    def missed_sample(self, applied_command_V):
        self.calls.append(('missed', applied_command_V))

    def applied(self, applied_command_V, input_valid):
        self.calls.append(('applied', applied_command_V, input_valid))

    def isolation(self):
        return 2, 1.5

    def estimates(self):
        return 3.0, 4.0


def test_safe_controller_reads_only_the_declared_channels():
    inner = Recording()
    safe = SafeController(inner, PERIOD, hold_s=0.01)
    # A NaN velocity is not read by this controller: it computes; a NaN angle it reads: held.
    assert safe.compute(sample_at(velocity=math.nan), fdi_of(sample_at()), REFERENCE) == 1.0
    nan_angle = sample_at(t=PERIOD, angle=math.nan)
    assert safe.compute(nan_angle, fdi_of(nan_angle), REFERENCE) == 1.0
    assert inner.calls == ['compute', ('applied', 1.0, True), ('missed', 1.0), ('applied', 1.0, False)]
    assert safe.isolation() == (2, 1.5) and safe.estimates() == (3.0, 4.0)


def test_the_base_defaults():
    class Minimal(ControllerBase):
        def compute(self, sample, fdi, reference):
            return 0.5

    inner = Minimal()
    assert isinstance(inner, Controller)
    safe = SafeController(inner, PERIOD, hold_s=0.01)
    assert safe.compute(sample_at(), fdi_of(sample_at()), REFERENCE) == 0.5
    code, onset = safe.isolation()
    assert code == HEALTHY and math.isnan(onset) and safe.estimates() == (0.0, 0.0)
