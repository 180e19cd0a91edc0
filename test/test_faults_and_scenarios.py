"""Fault models (eqs 7, 45, 46), the fault injector and scenario files."""
import math
from dataclasses import replace

import pytest

from ehra_ros.model.config import config_dir, resolve_scenario
from ehra_ros.model.faults import FaultInjector, SensorFault, disturbance_gains, leakage_coefficient
from ehra_ros.model.parameters import DEG, ConfigError
from ehra_ros.model.plant import ActuatorFaults, SensorSample
from ehra_ros.model.scenario import (DisturbanceSpec, LeakageSpec, Scenario, SensorFaultSpec, SensorNanSpec,
                                     SineReference, load_scenario, scenario_from_dict)
from helpers import closed_form_sensor_fault  # noqa: E402

PERIOD = 1e-3


def sample(t, angle=0.1, velocity=0.2, p1=6e6, p2=4e6):
    return SensorSample(t, angle, velocity, p1, p2)


def scenario(**sections) -> Scenario:
    return Scenario(name='test', duration_s=20.0, reference=SineReference(), **sections)


# --- sensor fault, eq 7 -------------------------------------------------------------------------

@pytest.mark.parametrize('spec', [
    SensorFaultSpec(),                                                # the paper: k = 1, 10 + sin(pi t) deg/s
    SensorFaultSpec(onset_s=2.5, decay_rate_per_s=3.0, zeta_offset_deg_s=-4.0, zeta_amplitude_deg_s=20.0,
                    zeta_frequency_hz=2.0),
    SensorFaultSpec(onset_s=1.0, decay_rate_per_s=0.0),               # pure integrator
])
def test_sensor_fault_follows_the_closed_form(spec):
    fault = SensorFault(spec)
    checks = {round(spec.onset_s + dt, 6) for dt in (0.001, 0.1, 0.6, 2.0, 5.0)}
    worst = 0.0
    k = 0
    while True:
        t = k * PERIOD
        if t > spec.onset_s + 5.0 + 1e-9:
            break
        value = fault.value_at(t)
        if t <= spec.onset_s:
            assert value == 0.0
        if round(t, 6) in checks:
            worst = max(worst, abs(value - closed_form_sensor_fault(spec, t)))
            checks.discard(round(t, 6))
        k += 1
    assert not checks
    assert worst < 1e-9
    # The paper's fault settles near zeta_offset / k_s = 10 deg (plus the sine ripple).
    if spec == SensorFaultSpec():
        assert fault.value_at(spec.onset_s + 6.0) / DEG == pytest.approx(10.0, abs=0.4)


def test_paper_sensor_fault_crosses_the_threshold_about_0_63_s_after_onset():
    spec = SensorFaultSpec()
    crossing = next(k * PERIOD for k in range(4000, 7000)
                    if closed_form_sensor_fault(spec, k * PERIOD) >= 5.0 * DEG)
    assert 4.55 < crossing < 4.7   # ln 2 = 0.69 s for the constant part alone, the sine speeds it up


# --- leakage eq 46, disturbance eq 45 -----------------------------------------------------------

def test_leakage_coefficient_eq46():
    spec = LeakageSpec()   # onset 8 s, Ct0 4.5e-10, alpha 10
    assert leakage_coefficient(spec, 0.0) == 0.0
    assert leakage_coefficient(spec, 7.999) == 0.0
    assert leakage_coefficient(spec, 8.0) == 0.0       # (1 - e^0) Ct0
    assert leakage_coefficient(spec, 8.1) == pytest.approx((1.0 - math.exp(-1.0)) * 4.5e-10, rel=1e-12)
    assert leakage_coefficient(spec, 8.5) == pytest.approx((1.0 - math.exp(-5.0)) * 4.5e-10, rel=1e-12)
    assert leakage_coefficient(spec, 20.0) == pytest.approx(4.5e-10, rel=1e-12)
    values = [leakage_coefficient(spec, 8.0 + 0.01 * i) for i in range(200)]
    assert all(b >= a for a, b in zip(values, values[1:]))   # grows monotonically
    assert leakage_coefficient(None, 10.0) == 0.0


def test_disturbance_eq45_is_zero_up_to_onset():
    spec = DisturbanceSpec()   # onset 2 s, d = 5 q_dot + 1.5 sign(q_dot)
    assert disturbance_gains(spec, 0.0) == (0.0, 0.0)
    assert disturbance_gains(spec, 2.0) == (0.0, 0.0)   # eq 45: zero "if t <= 2 s"
    assert disturbance_gains(spec, 2.001) == (5.0, 1.5)
    assert disturbance_gains(None, 5.0) == (0.0, 0.0)
    injector = FaultInjector(scenario(disturbance=spec))
    for t, w in ((1.0, 0.3), (2.0, 0.3), (2.001, 0.3), (3.0, -0.2), (4.0, 0.0)):
        out = injector.step(sample(t, velocity=w))
        sign = (w > 0) - (w < 0)
        expected = 0.0 if t <= 2.0 else 5.0 * w + 1.5 * sign
        assert out.truth.disturbance_rad_s2 == pytest.approx(expected, abs=1e-15)
        assert out.actuator.disturbance(w) == pytest.approx(expected, abs=1e-15)
        assert out.measured == sample(t, velocity=w)    # the disturbance never touches the sensors


def test_injector_adds_the_sensor_fault_to_the_angle_only():
    spec = SensorFaultSpec()
    injector = FaultInjector(scenario(sensor_fault=spec))
    for k in range(6001):
        t = k * PERIOD
        raw = sample(t, angle=0.05 * math.sin(t))
        out = injector.step(raw)
        assert out.measured.angle_rad == raw.angle_rad + out.truth.sensor_fault_rad
        assert out.measured[2:] == raw[2:] and out.measured.time_s == t
        assert out.actuator == ActuatorFaults()
    assert out.truth.sensor_fault_rad == pytest.approx(closed_form_sensor_fault(spec, 6.0), abs=1e-9)


# --- shipped scenarios --------------------------------------------------------------------------

def test_the_three_shipped_scenarios_load_with_the_paper_values():
    cases = {n: load_scenario(resolve_scenario(f'case{n}')) for n in (1, 2, 3)}
    paper_reference = SineReference(amplitude_deg=10.0, frequency_hz=1.0 / (2.0 * math.pi))
    for n, case in cases.items():
        assert case.name == f'case{n}' and case.duration_s == 20.0
        assert case.reference == paper_reference
        assert case.sensor_fault == SensorFaultSpec(onset_s=4.0, decay_rate_per_s=1.0, zeta_offset_deg_s=10.0,
                                                    zeta_amplitude_deg_s=1.0, zeta_frequency_hz=0.5)
        assert case.sensor_nan is None
        assert scenario_from_dict(case.to_dict()) == case        # round trip through the bag's run info
    assert cases[1].disturbance is None and cases[1].leakage is None
    assert cases[2].disturbance == DisturbanceSpec(onset_s=2.0, viscous_gain_per_s=5.0, coulomb_rad_s2=1.5)
    assert cases[2].leakage is None
    assert cases[3].disturbance == cases[2].disturbance
    assert cases[3].leakage == LeakageSpec(onset_s=8.0, coefficient_m4_sqrtN_s=4.5e-10, growth_rate_per_s=10.0)
    q, q_dot, _, _ = cases[1].reference(math.pi / 2)
    assert q == pytest.approx(10.0 * DEG) and q_dot == pytest.approx(0.0, abs=1e-15)
    assert {p.stem for p in (config_dir() / 'scenarios').glob('*.yaml')} >= {'case1', 'case2', 'case3'}


GOOD = """\
name: custom
duration_s: 5.0
reference: {amplitude_deg: 5.0, frequency_hz: 0.5}
sensor_fault: {onset_s: 1.0}
"""


@pytest.mark.parametrize('text, field', [
    (GOOD + 'colour: red\n', 'colour'),                                               # unknown top-level key
    (GOOD.replace('duration_s: 5.0\n', ''), 'duration_s'),                            # missing duration
    (GOOD.replace('duration_s: 5.0', 'duration_s: five'), 'duration_s'),              # wrong type
    (GOOD.replace('duration_s: 5.0', 'duration_s: -1.0'), 'duration_s'),              # out of range
    (GOOD.replace('{onset_s: 1.0}', '{onset_s: "1 s"}'), 'onset_s'),                  # wrong type in a section
    (GOOD.replace('{onset_s: 1.0}', '{onset_s: -1.0}'), 'onset_s'),                   # negative onset
    (GOOD.replace('{onset_s: 1.0}', '{onset: 1.0}'), 'onset'),                        # unknown field in section
    (GOOD.replace('{onset_s: 1.0}', '7'), 'sensor_fault'),                            # section not a mapping
    (GOOD + 'sensor_nan: {channel: torque}\n', 'channel'),                            # unknown NaN channel
    (GOOD.replace('name: custom\n', ''), 'name'),                                     # missing name
    (GOOD.replace('amplitude_deg: 5.0', 'amplitude_deg: 90.0'), 'amplitude_deg'),     # above 45 deg
    ('- just\n- a list\n', 'mapping'),
    ('name: [unclosed\n', 'YAML'),                                                    # bad YAML
])
def test_malformed_scenario_names_the_field_and_the_file(tmp_path, text, field):
    path = tmp_path / 'bad_scenario.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    message = str(err.value)
    assert field in message
    assert str(path) in message


def test_good_scenario_file_loads(tmp_path):
    path = tmp_path / 'good.yaml'
    path.write_text(GOOD + 'sensor_nan: {onset_s: 2.0, duration_s: 0.1, channel: velocity}\n')
    loaded = load_scenario(path)
    assert loaded.duration_s == 5.0 and loaded.reference.offset_deg == 0.0
    assert loaded.sensor_fault == SensorFaultSpec(onset_s=1.0)
    assert loaded.sensor_nan == SensorNanSpec(onset_s=2.0, duration_s=0.1, channel='velocity')
    assert loaded.disturbance is None and loaded.leakage is None


def test_missing_scenario_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match='does not exist'):
        load_scenario(tmp_path / 'nope.yaml')


# --- live reconfiguration and NaN read-outs -----------------------------------------------------

def test_configure_retunes_the_faults():
    base = scenario(sensor_fault=SensorFaultSpec(), disturbance=DisturbanceSpec())
    steady, retuned = FaultInjector(base), FaultInjector(base)
    k = 0
    for k in range(5000):   # up to 5 s: sensor fault running
        steady.step(sample(k * PERIOD))
        retuned.step(sample(k * PERIOD))
    # Same sensor-fault spec: its state carries on; disturbance and leakage change at once.
    retuned.configure(SensorFaultSpec(), DisturbanceSpec(onset_s=0.0, viscous_gain_per_s=2.0, coulomb_rad_s2=0.0),
                      LeakageSpec(onset_s=0.0))
    t = 5.001
    a, b = steady.step(sample(t)), retuned.step(sample(t))
    assert b.truth.sensor_fault_rad == a.truth.sensor_fault_rad
    assert b.actuator.disturbance_viscous_gain == 2.0 and b.actuator.disturbance_coulomb == 0.0
    assert b.actuator.leakage_coefficient == pytest.approx(
        (1.0 - math.exp(-10.0 * t)) * LeakageSpec().coefficient_m4_sqrtN_s)
    assert a.actuator.leakage_coefficient == 0.0
    # A new sensor-fault spec restarts the fault from its own onset.
    new = replace(SensorFaultSpec(), onset_s=6.0, zeta_offset_deg_s=-20.0)
    retuned.configure(new, None, None)
    for k in range(5002, 8001):
        t = k * PERIOD
        out = retuned.step(sample(t))
        if t <= 6.0:
            assert out.truth.sensor_fault_rad == 0.0
    assert out.truth.sensor_fault_rad == pytest.approx(closed_form_sensor_fault(new, 8.0), abs=1e-9)
    assert out.truth.sensor_fault_rad < 0.0
    assert out.actuator == ActuatorFaults()
    # Switching the sensor fault off removes it from the measurement.
    retuned.configure(None, None, None)
    out = retuned.step(sample(8.001))
    assert out.measured == sample(8.001) and out.truth.sensor_fault_rad == 0.0


@pytest.mark.parametrize('channel, index', [('angle', 1), ('velocity', 2), ('chamber_1_pressure', 3),
                                            ('chamber_2_pressure', 4)])
def test_sensor_nan_only_in_its_window_and_channel(channel, index):
    injector = FaultInjector(scenario(sensor_nan=SensorNanSpec(onset_s=5.0, duration_s=0.05, channel=channel)))
    nan_times = []
    for k in range(4900, 5200):
        t = k * PERIOD
        measured = injector.step(sample(t)).measured
        for i in range(1, 5):
            if i != index:
                assert math.isfinite(measured[i])
        if math.isnan(measured[index]):
            nan_times.append(k)
        else:
            assert measured[index] == sample(t)[index]
    assert nan_times == list(range(5000, 5050))   # [5.00, 5.05) s: 50 samples of 1 ms


def test_sensor_fault_first_queried_long_after_onset_matches_the_closed_form():
    # A fault switched on live with a past onset is integrated over the whole gap at once:
    # it must be split into stable steps, not one RK4 step of several seconds.
    spec = SensorFaultSpec()
    fault = SensorFault(spec)
    assert fault.value_at(10.0) == pytest.approx(closed_form_sensor_fault(spec, 10.0), abs=1e-9)
    assert fault.value_at(10.001) == pytest.approx(closed_form_sensor_fault(spec, 10.001), abs=1e-9)


def test_faults_whose_onset_is_after_the_run_are_named():
    from ehra_ros.model.scenario import FAULT_SECTIONS, faults_after_the_run

    case3 = load_scenario(resolve_scenario('case3'))  # sensor fault 4 s, disturbance 2 s, leakage 8 s
    specs = {name: getattr(case3, name) for name in FAULT_SECTIONS}
    assert faults_after_the_run(specs, 20.0) == []
    assert faults_after_the_run(specs, 5.0) == ['leakage (onset 8 s)']
    assert faults_after_the_run(specs, 4.0) == ['sensor_fault (onset 4 s)', 'leakage (onset 8 s)']
    assert faults_after_the_run({**specs, 'leakage': None}, 3.0) == ['sensor_fault (onset 4 s)']


def test_signed_quantities_may_be_negative_and_periodic_terms_take_a_phase():
    from ehra_ros.model.scenario import SineReference

    reference = SineReference(amplitude_deg=-10.0, offset_deg=-5.0, phase_deg=90.0, frequency_hz=0.5)
    q, q_dot, q_ddot, q_dddot = reference(0.0)
    omega = math.pi
    assert q == pytest.approx((-5.0 - 10.0) * DEG)                # sin(90 deg) = 1
    assert q_dot == pytest.approx(0.0, abs=1e-15)
    assert q_ddot == pytest.approx(10.0 * DEG * omega ** 2)
    assert SineReference()(1.3) == SineReference(phase_deg=0.0)(1.3)
    spec = SensorFaultSpec(zeta_offset_deg_s=-10.0, zeta_amplitude_deg_s=-1.0, zeta_phase_deg=-90.0)
    fault = SensorFault(spec)
    assert fault.zeta(0.0) == pytest.approx((-10.0 + 1.0) * DEG)   # -1 * sin(-90 deg) = +1
