"""Velocity-sensor fault classes (issue 15): bias, gain error, stuck, noise burst and dropout,
as the injector applies them (one window each), validated like the position classes, and
switched live in the fault_injector's configure."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ehra_ros.model.faults import FaultInjector, noise_generator
from ehra_ros.model.parameters import DEG, ConfigError
from ehra_ros.model.plant import SensorSample
from ehra_ros.model.scenario import (FAULT_SECTIONS, VELOCITY_FAULT_SECTIONS, Scenario, SensorNoiseSpec,
                                     SineReference, VelocityBiasSpec, VelocityDropoutSpec, VelocityNoiseBurstSpec,
                                     VelocityScaleSpec, VelocityStuckSpec, scenario_from_dict)

PERIOD = 1e-3


def raw(k: int) -> SensorSample:
    t = k * PERIOD
    return SensorSample(t, 0.1 * math.sin(t), 0.1 * math.cos(t), 5.0e6 + 1.0e5 * math.sin(3 * t), 5.1e6)


def run_injector(steps, **sections):
    injector = FaultInjector(Scenario(name='test', duration_s=20.0, reference=SineReference(), **sections))
    return {k: injector.step(raw(k)) for k in steps}


def velocity_offsets(out):
    return {k: o.measured.velocity_rad_s - raw(k).velocity_rad_s for k, o in out.items()}


def test_velocity_classes_are_scenario_sections():
    assert set(VELOCITY_FAULT_SECTIONS) <= set(FAULT_SECTIONS)
    loaded = scenario_from_dict({'name': 'v', 'duration_s': 1.0, 'reference': {},
                                 **{name: {} for name in VELOCITY_FAULT_SECTIONS}})
    assert all(getattr(loaded, name) == FAULT_SECTIONS[name]() for name in VELOCITY_FAULT_SECTIONS)
    assert scenario_from_dict(loaded.to_dict()) == loaded


@pytest.mark.parametrize('section, body, field', [
    ('velocity_bias', {'bias_deg_s': 5000.0}, 'bias_deg_s'),
    ('velocity_scale', {'scale_error_percent': -150.0}, 'scale_error_percent'),
    ('velocity_stuck', {'duration_s': -1.0}, 'duration_s'),
    ('velocity_noise_burst', {'seed': 1.5}, 'seed'),
    ('velocity_dropout', {'onset': 1.0}, 'onset'),
])
def test_bad_velocity_fields_are_one_config_error(section, body, field):
    with pytest.raises(ConfigError) as error:
        scenario_from_dict({'name': 'v', 'duration_s': 1.0, 'reference': {}, section: body}, 'file.yaml')
    text = str(error.value)
    assert 'file.yaml' in text and section in text and field in text and '\n' not in text


def test_velocity_bias_adds_its_offset_over_the_window_only():
    out = run_injector(range(990, 1510), velocity_bias=VelocityBiasSpec(onset_s=1.0, duration_s=0.5, bias_deg_s=0.2))
    offsets = velocity_offsets(out)
    assert offsets[999] == 0.0 and offsets[1500] == 0.0
    assert all(offsets[k] == pytest.approx(0.2 * DEG, abs=1e-17) for k in (1000, 1250, 1499))
    assert all(out[k].measured[:2] == raw(k)[:2] and out[k].measured[3:] == raw(k)[3:] for k in (1000, 1499))
    assert out[1000].truth.sensor_fault_rad == 0.0          # not a position-sensor fault


def test_velocity_scale_multiplies_the_true_velocity_by_its_gain():
    spec = VelocityScaleSpec(onset_s=1.0, duration_s=0.5, scale_error_percent=-5.0)
    assert spec.gain() == 0.95
    out = run_injector((999, 1000, 1499, 1500), velocity_scale=spec)
    assert out[999].measured == raw(999) and out[1500].measured == raw(1500)
    for k in (1000, 1499):
        assert out[k].measured.velocity_rad_s == raw(k).velocity_rad_s * 0.95


def test_velocity_stuck_repeats_the_first_window_reading_with_its_noise():
    noise = SensorNoiseSpec(seed=4)
    out = run_injector(range(995, 1310), velocity_stuck=VelocityStuckSpec(onset_s=1.0, duration_s=0.3),
                       sensor_noise=noise)
    held = out[1000].measured.velocity_rad_s
    assert held != raw(1000).velocity_rad_s                  # with the noise of its first sample
    assert all(out[k].measured.velocity_rad_s == held for k in (1001, 1150, 1299))
    assert out[1300].measured.velocity_rad_s != held
    assert out[1150].measured.angle_rad != out[1149].measured.angle_rad   # the angle reads on


def test_velocity_noise_burst_has_its_own_stream_and_std():
    spec = VelocityNoiseBurstSpec(onset_s=1.0, duration_s=4.0, std_deg_s=5.0, seed=11)
    out = run_injector(range(6000), velocity_noise_burst=spec)
    by_step = velocity_offsets(out)
    offsets = np.array([by_step[k] for k in range(6000)])
    normals = noise_generator('velocity_noise_burst', 11).standard_normal(6000)
    assert np.all(offsets[:1000] == 0.0) and np.all(offsets[5000:] == 0.0)
    assert np.allclose(offsets[1000:5000], 5.0 * DEG * normals[1000:5000], rtol=0, atol=1e-15)
    assert np.std(offsets[1000:5000] / DEG) == pytest.approx(5.0, rel=0.05)
    assert not np.allclose(normals[:100], noise_generator('position_noise_burst', 11).standard_normal(100))


def test_velocity_dropout_makes_only_the_velocity_nan():
    out = run_injector(range(995, 1110), velocity_dropout=VelocityDropoutSpec(onset_s=1.0, duration_s=0.1))
    missing = [k for k, o in out.items() if math.isnan(o.measured.velocity_rad_s)]
    assert missing == list(range(1000, 1100))
    assert all(math.isfinite(v) for k in missing for v in (out[k].measured.angle_rad,
                                                           out[k].measured.chamber_1_pressure_Pa))


def test_velocity_faults_are_switched_and_retuned_live():
    injector = FaultInjector(Scenario(name='t', duration_s=20.0, reference=SineReference()))
    sections = {name: None for name in FAULT_SECTIONS}
    assert injector.step(raw(1000)).measured == raw(1000)
    injector.configure(**dict(sections, velocity_bias=VelocityBiasSpec(onset_s=0.5, bias_deg_s=1.0)))
    assert injector.step(raw(1001)).measured.velocity_rad_s == raw(1001).velocity_rad_s + 1.0 * DEG
    injector.configure(**dict(sections, velocity_bias=VelocityBiasSpec(onset_s=0.5, bias_deg_s=-2.0)))
    assert injector.step(raw(1002)).measured.velocity_rad_s == raw(1002).velocity_rad_s - 2.0 * DEG
    injector.configure(**sections)
    assert injector.step(raw(1003)).measured == raw(1003)
