"""EHRA plant (paper eqs 1-6, 9): flow directions, equilibria, volumes, integrator."""
import math

import numpy as np
import pytest

from ehra_ros.model.parameters import ConfigError, PlantParameters
from ehra_ros.model.plant import (NO_FAULTS, RK4_STABILITY_LIMIT, ActuatorFaults, EhraPlant, check_step,
                                  regularized_sqrt, stiffness_bound_per_s)

P = PlantParameters()
MID = 0.5 * (P.supply_pressure_Pa + P.return_pressure_Pa)
REST = (0.0, 0.0, MID, MID)


def hydraulic_frequency(p: PlantParameters, q: float = 0.0) -> float:
    """omega_h = sqrt(beta_e A^2 (1/V1 + 1/V2) / J) at angle q [rad/s]."""
    area = p.displacement_m3_rad
    v1 = p.chamber_1_initial_volume_m3 + area * q
    v2 = p.chamber_2_initial_volume_m3 - area * q
    return math.sqrt(p.bulk_modulus_Pa * area ** 2 * (1.0 / v1 + 1.0 / v2) / p.inertia_kg_m2)


# --- valve flow direction and rest ---------------------------------------------------------------

def test_zero_command_at_rest_gives_exactly_zero_derivative():
    plant = EhraPlant()
    assert plant.state == REST
    assert plant.derivative(plant.state, 0.0) == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize('u', [0.5, 3.0, 10.0])
def test_positive_command_fills_chamber_1_and_drains_chamber_2(u):
    plant = EhraPlant()
    _, accel, p1_dot, p2_dot = plant.derivative(REST, u)
    assert accel == 0.0          # pressures still equal at the very first instant
    assert p1_dot > 0.0 and p2_dot < 0.0
    # At q = 0, V1 = V2 and the chamber drops Ps - P1 = P2 - Pr: symmetric flows.
    assert p1_dot == pytest.approx(-p2_dot, rel=1e-12)
    # Q1 = k_t u sqrt(Ps - P1) above the laminar transition (eq 4).
    expected = P.bulk_modulus_Pa / P.chamber_1_initial_volume_m3 * P.valve_gain_m3_s_V_sqrtPa * u * math.sqrt(
        P.supply_pressure_Pa - MID)
    assert p1_dot == pytest.approx(expected, rel=1e-12)
    plant.advance(u)  # one control period
    q, w, p1, p2 = plant.state
    assert p1 > MID > p2
    assert w > 0.0 and q > 0.0   # positive load pressure accelerates q positive


def test_valve_flow_is_laminar_below_the_documented_0_1_MPa_drop():
    """Inside the laminar band (docs/modelling.md: 0.1 MPa) the orifice flow is the C1 cubic
    k_t u x (5 - x^2/xt^2) / (4 sqrt(xt)), written out here with xt = 0.1 MPa, not read from
    the parameters: a change of the transition moves this value (the paper table does not
    see it at its printed digits: the operating drops are MPa)."""
    transition_Pa, drop_Pa, u = 1.0e5, 0.4e5, 2.0
    p1 = P.supply_pressure_Pa - drop_Pa
    _, _, p1_dot, _ = EhraPlant().derivative((0.0, 0.0, p1, p1), u)   # equal pressures: no leakage
    laminar_flow = P.valve_gain_m3_s_V_sqrtPa * u * drop_Pa * (5.0 - drop_Pa ** 2 / transition_Pa ** 2) / (
        4.0 * math.sqrt(transition_Pa))
    assert p1_dot == pytest.approx(P.bulk_modulus_Pa / P.chamber_1_initial_volume_m3 * laminar_flow, rel=1e-12)
    # ... and below the plain square root there (the laminar cubic is smaller inside the band).
    assert laminar_flow < P.valve_gain_m3_s_V_sqrtPa * u * math.sqrt(drop_Pa)


def test_negative_command_is_the_mirror_image():
    up, down = EhraPlant(), EhraPlant()
    for _ in range(20):
        up.advance(2.0)
        down.advance(-2.0)
    q, w, p1, p2 = up.state
    qm, wm, p1m, p2m = down.state
    assert qm == pytest.approx(-q, rel=1e-9) and wm == pytest.approx(-w, rel=1e-9)
    assert p1m == pytest.approx(p2, rel=1e-9) and p2m == pytest.approx(p1, rel=1e-9)


def test_hydrostatic_equilibrium_holds_for_one_second():
    plant = EhraPlant()
    for _ in range(round(1.0 / plant.control_period_s)):
        plant.advance(0.0, NO_FAULTS)
    assert plant.state == REST
    assert plant.time_s == pytest.approx(1.0)


# --- chamber volumes ----------------------------------------------------------------------------

def test_volume_2_decreases_with_angle():
    """With only motion flow (u = 0, P1 = P2), P_i' = +-beta_e A q_dot / V_i: the ratio of the
    pressure rates at q and -q exposes V1 = V01 + A q and V2 = V02 - A q (paper prints + A q)."""
    plant = EhraPlant()
    q, w = 0.3, 0.1
    _, _, p1_pos, p2_pos = plant.derivative((q, w, MID, MID), 0.0)
    _, _, p1_neg, p2_neg = plant.derivative((-q, w, MID, MID), 0.0)
    area = P.displacement_m3_rad
    v1 = P.chamber_1_initial_volume_m3 + area * q
    v2 = P.chamber_2_initial_volume_m3 - area * q
    # Moving positive compresses chamber 2 and expands chamber 1.
    assert p2_pos > 0.0 and p1_pos < 0.0
    assert p2_pos == pytest.approx(P.bulk_modulus_Pa * area * w / v2, rel=1e-12)
    assert p1_pos == pytest.approx(-P.bulk_modulus_Pa * area * w / v1, rel=1e-12)
    # Stiffness beta/V2 is larger at q > 0 (V2 smaller) than at q < 0.
    assert abs(p2_pos) > abs(p2_neg)
    assert abs(p2_pos) / abs(p2_neg) == pytest.approx(
        (P.chamber_2_initial_volume_m3 + area * q) / (P.chamber_2_initial_volume_m3 - area * q), rel=1e-12)
    assert abs(p1_pos) < abs(p1_neg)


# --- regularized sqrt ---------------------------------------------------------------------------

@pytest.mark.parametrize('xt', [1.0e3, 1.0e5])
def test_regularized_sqrt_is_odd_continuous_and_c1(xt):
    eps = xt * 1e-9
    for x in (xt, -xt):
        left, right = regularized_sqrt(x - eps, xt), regularized_sqrt(x + eps, xt)
        assert abs(right - left) < 1e-6 * math.sqrt(xt)
        assert regularized_sqrt(x, xt) == pytest.approx(math.copysign(math.sqrt(abs(x)), x), rel=1e-14)
        # One-sided slopes agree (C1); both equal d sqrt(x)/dx = 1 / (2 sqrt(xt)).
        d = xt * 1e-6
        slope_left = (regularized_sqrt(x, xt) - regularized_sqrt(x - d, xt)) / d
        slope_right = (regularized_sqrt(x + d, xt) - regularized_sqrt(x, xt)) / d
        assert slope_left == pytest.approx(0.5 / math.sqrt(xt), rel=1e-5)
        assert slope_right == pytest.approx(0.5 / math.sqrt(xt), rel=1e-5)
    for x in np.linspace(-3 * xt, 3 * xt, 61):
        assert regularized_sqrt(-x, xt) == -regularized_sqrt(x, xt)
    assert regularized_sqrt(0.0, xt) == 0.0
    # Bounded slope 1.25 / sqrt(xt) at 0 (the reason for the regularisation).
    d = xt * 1e-7
    assert regularized_sqrt(d, xt) / d == pytest.approx(1.25 / math.sqrt(xt), rel=1e-6)
    # Monotone: flow never reverses while the pressure drop keeps its sign.
    values = [regularized_sqrt(x, xt) for x in np.linspace(-3 * xt, 3 * xt, 601)]
    assert all(b > a for a, b in zip(values, values[1:]))


# --- linearisation and step checks ----------------------------------------------------------------

def test_linearised_eigenvalues_at_rest_show_the_hydraulic_mode():
    eig = EhraPlant().linearised_eigenvalues(REST)
    omega_h = hydraulic_frequency(P)
    assert 900 < omega_h < 1100  # sanity: the documented ~986 rad/s
    pair = eig[np.abs(eig.imag) > 1.0]
    assert len(pair) == 2 and pair[0] == pytest.approx(np.conj(pair[1]))
    # Second-order mode: damping from B/J and the nominal leakage beta C0 (1/V1 + 1/V2).
    inv_v = 1.0 / P.chamber_1_initial_volume_m3 + 1.0 / P.chamber_2_initial_volume_m3
    b_over_j = P.viscous_friction_N_m_s_rad / P.inertia_kg_m2
    leak = P.bulk_modulus_Pa * P.nominal_leakage_m5_N_s * inv_v
    expected_real = -0.5 * (b_over_j + leak)
    assert pair[0].real == pytest.approx(expected_real, rel=1e-3)          # ~ -83 1/s
    modulus_sq = omega_h ** 2 + b_over_j * leak
    assert abs(pair[0].imag) == pytest.approx(math.sqrt(modulus_sq - expected_real ** 2), rel=1e-3)  # ~986
    assert abs(pair[0].imag) == pytest.approx(omega_h, rel=0.01)
    # The remaining two: the angle integrator (0) and the mean-pressure mode (~0).
    others = eig[np.abs(eig.imag) <= 1.0]
    assert np.all(np.abs(others) < 1e-6)
    assert np.abs(eig).max() * P.integration_step_s < RK4_STABILITY_LIMIT


def test_stiffness_bound_covers_the_jacobian_over_the_operating_range():
    plant = EhraPlant()
    bound = stiffness_bound_per_s(P)
    assert bound * P.integration_step_s <= RK4_STABILITY_LIMIT
    worst = 0.0
    ps, pr = P.supply_pressure_Pa, P.return_pressure_Pa
    for q in (-0.5, 0.0, 0.5):
        for p1 in (pr, pr + 1e3, MID, ps - 1e3, ps):          # including the laminar regions
            for p2 in (pr, pr + 1e3, MID, ps - 1e3, ps):
                for u in (-10.0, -1.0, 0.0, 1.0, 10.0):
                    eig = plant.linearised_eigenvalues((q, 0.1, p1, p2), u)
                    worst = max(worst, float(np.abs(eig).max()))
    assert worst <= bound
    assert worst * P.integration_step_s < RK4_STABILITY_LIMIT


def test_check_step_rejects_a_period_that_is_not_a_multiple_of_the_step():
    assert check_step(P, 1e-3) == 10
    assert check_step(P, 1e-4) == 1
    for period in (1.5e-4, 2.55e-3, 5e-5, 0.0, -1e-3):
        with pytest.raises(ConfigError, match='control period') as err:
            check_step(P, period)
        assert 'integration step' in str(err.value)
    with pytest.raises(ConfigError, match='control period'):
        EhraPlant(P, 1.5e-4)


def test_check_step_rejects_a_step_above_the_stability_bound():
    fast = PlantParameters(integration_step_s=5e-4)
    assert fast.integration_step_s * stiffness_bound_per_s(fast) > RK4_STABILITY_LIMIT
    with pytest.raises(ConfigError, match='integration_step_s') as err:
        check_step(fast, 1e-3)
    assert 'stability' in str(err.value)
    with pytest.raises(ConfigError, match='integration_step_s'):
        EhraPlant(fast, 1e-3)


def test_a_large_leakage_fault_re_triggers_the_stability_check():
    plant = EhraPlant()
    plant.advance(0.0, ActuatorFaults(leakage_coefficient=4.5e-10))   # case 3's Ct0 is admissible
    with pytest.raises(ConfigError, match='integration_step_s'):
        plant.advance(0.0, ActuatorFaults(leakage_coefficient=1e-8))  # Ct * 1.25/sqrt(dP) too stiff


# --- integrator accuracy and physical bounds ----------------------------------------------------

def _state_after(step_s: float, command_V: float, duration_s: float = 0.1):
    plant = EhraPlant(PlantParameters(integration_step_s=step_s), duration_s)
    plant.advance(command_V)
    return np.array(plant.state)


@pytest.mark.parametrize('u', [1.0, -2.5])
def test_rk4_converges_with_fourth_order(u):
    scale = np.array([1.0, 1.0, 1e-6, 1e-6])   # rad, rad/s, MPa
    reference = _state_after(1.25e-5, u)         # h / 8
    err_h = np.linalg.norm((_state_after(1e-4, u) - reference) * scale)
    err_half = np.linalg.norm((_state_after(5e-5, u) - reference) * scale)
    assert 0 < err_half < err_h
    assert 12.0 < err_h / err_half < 20.0        # 2^4 = 16 for a fourth-order method
    # The default step is accurate in absolute terms: < 1e-9 rad and < 100 Pa after 0.1 s.
    diff = np.abs(_state_after(1e-4, u) - reference)
    assert diff[0] < 1e-9 and diff[2] < 100 and diff[3] < 100
    assert abs(reference[0]) > 1e-2               # and the motion was not trivial


@pytest.mark.parametrize('u', [10.0, -10.0, 25.0])
def test_pressures_stay_physical_under_a_saturated_command(u):
    plant = EhraPlant()
    margin = 1e3  # Pa
    for _ in range(500):  # 0.5 s
        plant.advance(u)
        q, w, p1, p2 = plant.state
        assert all(math.isfinite(v) for v in plant.state)
        assert -margin <= p1 <= P.supply_pressure_Pa + margin
        assert -margin <= p2 <= P.supply_pressure_Pa + margin
    # 0.5 s at full opening drives the vane onto the end stop on the command's side (~0.15 s).
    assert plant.at_end_stop == math.copysign(1.0, u) and plant.end_stop_contacts == 1
    assert abs(plant.state[0]) == P.end_stop_angle_rad and plant.state[1] == 0.0


def test_saturation_clips_the_command():
    a, b = EhraPlant(), EhraPlant()
    a.advance(25.0)
    b.advance(P.valve_saturation_V)
    assert a.state == b.state


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_command_raises(bad):
    plant = EhraPlant()
    with pytest.raises(ValueError, match='not finite'):
        plant.advance(bad)
    assert plant.state == REST and plant.time_s == 0.0


def test_leakage_fault_flows_from_high_to_low_pressure():
    plant = EhraPlant()
    load = 2.0e6
    state = (0.0, 0.0, MID + 0.5 * load, MID - 0.5 * load)
    ct = 4.5e-10
    _, _, p1_nominal, p2_nominal = plant.derivative(state, 0.0, NO_FAULTS)
    _, _, p1_fault, p2_fault = plant.derivative(state, 0.0, ActuatorFaults(leakage_coefficient=ct))
    # Both leakage paths drain the high-pressure chamber into the low-pressure one.
    assert p1_nominal < 0.0 < p2_nominal
    assert p1_fault < p1_nominal and p2_fault > p2_nominal
    # Eq 6: the fault adds Ct sqrt|P1 - P2| sign(P1 - P2) above the laminar transition.
    assert p1_fault - p1_nominal == pytest.approx(
        -P.bulk_modulus_Pa / P.chamber_1_initial_volume_m3 * ct * math.sqrt(load), rel=1e-12)
    assert p2_fault - p2_nominal == pytest.approx(
        P.bulk_modulus_Pa / P.chamber_2_initial_volume_m3 * ct * math.sqrt(load), rel=1e-12)
    # Reversed load: flow reverses.
    reverse = (0.0, 0.0, state[3], state[2])
    _, _, p1_rev, p2_rev = plant.derivative(reverse, 0.0, ActuatorFaults(leakage_coefficient=ct))
    assert p1_rev == pytest.approx(-p1_fault) and p2_rev == pytest.approx(-p2_fault)


def test_disturbance_enters_the_acceleration():
    plant = EhraPlant()
    faults = ActuatorFaults(disturbance_viscous_gain=5.0, disturbance_coulomb=1.5)
    for w in (0.2, -0.2):
        base = plant.derivative((0.0, w, MID, MID), 0.0)[1]
        disturbed = plant.derivative((0.0, w, MID, MID), 0.0, faults)[1]
        assert disturbed - base == pytest.approx(5.0 * w + 1.5 * math.copysign(1.0, w), rel=1e-12)
    # sign(0) = 0: no Coulomb kick at rest.
    assert plant.derivative(REST, 0.0, faults) == (0.0, 0.0, 0.0, 0.0)


def test_the_hydraulic_laws_give_floats_and_arrays_the_same_bits():
    """model.hydraulics is written once for the scalar model and the sweep's lanes: an array in
    gives, element by element, the bits of the float form (and floats stay Python floats)."""
    from ehra_ros.model import hydraulics as h

    lam, ps, pr = P.valve_laminar_pressure_Pa, P.supply_pressure_Pa, P.return_pressure_Pa
    x = np.concatenate([np.linspace(-3 * lam, 3 * lam, 2001), [0.0, lam, -lam, ps]])
    p1, p2 = np.linspace(0.0, ps, x.size), np.linspace(ps, 0.0, x.size)
    v1, v2 = h.chamber_volumes(np.linspace(-0.3, 0.3, x.size), P.chamber_1_initial_volume_m3,
                               P.chamber_2_initial_volume_m3, P.displacement_m3_rad)
    opening = np.arange(x.size) % 3 == 0

    def bits(values):
        return np.asarray(values, dtype=float).view(np.int64)

    def each(law, *arrays):
        return [law(*(a[i] if isinstance(a, np.ndarray) else a for a in arrays)) for i in range(x.size)]

    floats = [h.regularized_sqrt(value, lam) for value in x.tolist()]
    assert all(type(value) is float for value in floats)
    assert np.array_equal(bits(h.regularized_sqrt(x, lam)), bits(floats))
    for array_form, float_form in zip(h.valve_pressure_drops(opening, p1, p2, ps, pr),
                                      zip(*each(lambda *a: h.valve_pressure_drops(bool(a[0]), *a[1:]),
                                                opening, p1, p2, ps, pr))):
        assert np.array_equal(bits(array_form), bits(float_form))
    (s1, s2), (o1, o2) = h.valve_drop_fold(opening, ps, pr)
    drop_1, drop_2 = h.valve_pressure_drops(opening, p1, p2, ps, pr)
    assert np.array_equal(bits(s1 * p1 + o1), bits(drop_1)) and np.array_equal(bits(s2 * p2 + o2), bits(drop_2))
    root_sum = each(lambda *a: h.valve_root_sum(bool(a[0]), *a[1:]), opening, p1, p2, v1, v2, ps, pr, lam)
    assert np.array_equal(bits(h.valve_root_sum(opening, p1, p2, v1, v2, ps, pr, lam)), bits(root_sum))
