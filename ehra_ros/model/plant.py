"""EHRA and servo-valve plant, paper eqs 1-6 and 8-9 (SI units throughout).

State: angle q [rad], angular velocity q_dot [rad/s], chamber pressures P1, P2 [Pa].

    J q_ddot = (P1 - P2) A - B q_dot + J d                       (1), (2); d = d_m / J [rad/s^2]
    P1_dot = beta_e / V1 (-A q_dot - q_L + Q1)                     (3)
    P2_dot = beta_e / V2 ( A q_dot + q_L - Q2)
    Q1 = k_t u sqrt(Ps - P1) (u >= 0),  k_t u sqrt(P1 - Pr) (u < 0)  (4), (5)
    Q2 = k_t u sqrt(P2 - Pr) (u >= 0),  k_t u sqrt(Ps - P2) (u < 0)
    q_L = C0 (P1 - P2) + Ct sqrt|P1 - P2| sign(P1 - P2)            (6)
    V1 = V01 + A q,  V2 = V02 - A q

The paper prints V2 = V02 + A q; the chambers oppose each other, so V2 shrinks when V1
grows (test_volume_2_decreases_with_angle).

Numerical integration: the pressure dynamics are stiff (beta_e / V ~ 1e13 Pa/m^3) and
sqrt(|dP|) has an infinite slope at dP = 0, so the Jacobian is unbounded there.  We
replace sqrt by a laminar, C1-continuous odd cubic below a transition pressure
(``model.hydraulics.regularized_sqrt``), which bounds the slope at 1.25 / sqrt(dP_t) and keeps the signed
flow physical (flow reverses when the pressure drop does, instead of a complex root).
Fixed-step classical RK4 then integrates each control period in ``integration_step_s``
sub-steps (default 1e-4 s, the paper's sample time); ``stiffness_bound_per_s`` gives a
Gershgorin-type upper bound on the spectral radius of the Jacobian, and the step is
rejected unless h * bound <= 2.5 (RK4 is stable on the real axis up to 2.785).  With
Table 1 values the bound is ~2e4 1/s at the volume limits (h * bound ~ 2), while at the
operating point the eigenvalues are 0 (angle), ~0 (mean pressure) and -83 +- 986j (test_linearised_eigenvalues).
Pressures are clipped at 0 Pa (absolute; a crude cavitation limit) after each
sub-step; volumes are kept above 5 % of their initial value (end stop).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .hydraulics import laminar_root, regularized_sqrt, valve_drop_fold  # regularized_sqrt: also imported from here
from .parameters import ConfigError, PlantParameters

RK4_STABILITY_LIMIT = 2.5  # h * |lambda| allowed, below RK4's real-axis limit 2.785
MIN_VOLUME_FRACTION = 0.05


class SensorSample(NamedTuple):
    """One sample of the rig's sensors (measured or raw)."""

    time_s: float
    angle_rad: float
    velocity_rad_s: float
    chamber_1_pressure_Pa: float
    chamber_2_pressure_Pa: float


class ActuatorFaults(NamedTuple):
    """Actuator-side fault inputs held constant over one control period."""

    leakage_coefficient: float = 0.0        # Ct [m^4/(N^0.5 s)] (eq 6, 46)
    disturbance_viscous_gain: float = 0.0   # d = a q_dot + b sign(q_dot): a [1/s] (eq 45)
    disturbance_coulomb: float = 0.0        # b [rad/s^2]

    def disturbance(self, velocity_rad_s: float) -> float:
        """Mismatched disturbance d [rad/s^2] at the given true velocity."""
        sign = (velocity_rad_s > 0.0) - (velocity_rad_s < 0.0)
        return self.disturbance_viscous_gain * velocity_rad_s + self.disturbance_coulomb * sign


NO_FAULTS = ActuatorFaults()


def stiffness_bound_per_s(p: PlantParameters, leakage_coefficient: float = 0.0,
                          max_abs_angle_rad: float = 0.5) -> float:
    """Upper bound on the Jacobian's spectral radius [1/s] over |q| <= max_abs_angle_rad.

    Sum of the hydraulic natural frequency at the smallest volumes, the largest pressure
    self-coupling beta_e / V_min * (k_t u_max * 1.25 / sqrt(dP_valve) + C0 + Ct * 1.25 /
    sqrt(dP_leak)) and B / J.
    """
    area = p.displacement_m3_rad
    v_min = min(p.chamber_1_initial_volume_m3, p.chamber_2_initial_volume_m3) - area * max_abs_angle_rad
    v_min = max(v_min, MIN_VOLUME_FRACTION * min(p.chamber_1_initial_volume_m3, p.chamber_2_initial_volume_m3))
    inverse_volumes = 2.0 / v_min
    hydraulic = math.sqrt(p.bulk_modulus_Pa * area * area * inverse_volumes / p.inertia_kg_m2)
    self_coupling = p.bulk_modulus_Pa / v_min * (
        p.valve_gain_m3_s_V_sqrtPa * p.valve_saturation_V * 1.25 / math.sqrt(p.valve_laminar_pressure_Pa)
        + p.nominal_leakage_m5_N_s
        + leakage_coefficient * 1.25 / math.sqrt(p.leakage_laminar_pressure_Pa))
    return hydraulic + self_coupling + p.viscous_friction_N_m_s_rad / p.inertia_kg_m2


def check_step(p: PlantParameters, control_period_s: float, leakage_coefficient: float = 0.0) -> int:
    """Validate the control period and RK4 step; return the sub-steps per period."""
    substeps = round(control_period_s / p.integration_step_s)
    if control_period_s <= 0 or substeps < 1 or abs(substeps * p.integration_step_s - control_period_s) > 1e-9 * control_period_s:
        raise ConfigError(f'control period {control_period_s!r} s is not a positive whole multiple of the '
                          f'plant integration step {p.integration_step_s!r} s')
    bound = stiffness_bound_per_s(p, leakage_coefficient)
    if p.integration_step_s * bound > RK4_STABILITY_LIMIT:
        raise ConfigError(f'integration_step_s = {p.integration_step_s!r} s is above the RK4 stability bound '
                          f'{RK4_STABILITY_LIMIT / bound:.3g} s (stiffness bound {bound:.3g} 1/s)')
    return substeps


class EhraPlant:
    """The rotary actuator with its servo-valve; advances with the valve command held.

    ``sample(t)`` returns the true sensor values; ``advance(u, faults, period)`` integrates
    one control period with the command u [V] (saturated) and actuator faults held.
    """

    def __init__(self, params: PlantParameters = PlantParameters(), control_period_s: float = 1e-3):
        self.params = params
        self.control_period_s = control_period_s
        self.substeps = check_step(params, control_period_s)
        self._checked_leakage = 0.0
        mid = 0.5 * (params.supply_pressure_Pa + params.return_pressure_Pa)
        # Hydrostatic equilibrium at rest: u = 0, both chambers at the mean pressure.
        self.state = (params.initial_angle_rad, 0.0, mid, mid)
        self.step_index = 0  # time is step_index * period: no accumulated rounding
        self.end_stop_contacts = 0   # periods in which the vane ran onto an end stop
        self.at_end_stop = 0         # +1 / -1: resting on the upper / lower stop at the last sample

    @property
    def time_s(self) -> float:
        return self.step_index * self.control_period_s

    def sample(self) -> SensorSample:
        q, w, p1, p2 = self.state
        return SensorSample(self.time_s, q, w, p1, p2)

    def saturate(self, command_V: float) -> float:
        limit = self.params.valve_saturation_V
        return min(max(command_V, -limit), limit)

    def derivative(self, state, command_V: float, faults: ActuatorFaults = NO_FAULTS):
        """Time derivative of (q, q_dot, P1, P2) at the given state (numpy-free)."""
        p = self.params
        return _derivative(state, command_V, faults, p)

    def advance(self, command_V: float, faults: ActuatorFaults = NO_FAULTS) -> None:
        """Integrate one control period with the saturated command and faults held."""
        if not math.isfinite(command_V):
            raise ValueError(f'valve command {command_V!r} V is not finite')
        if faults.leakage_coefficient > self._checked_leakage:
            check_step(self.params, self.control_period_s, faults.leakage_coefficient)
            self._checked_leakage = faults.leakage_coefficient
        u = self.saturate(command_V)
        q, w, p1, p2, stop = _rk4_period(self.state, u, faults, self.params, self.substeps)
        self.state = (q, w, p1, p2)
        if stop and stop != self.at_end_stop:
            self.end_stop_contacts += 1
        self.at_end_stop = stop
        self.step_index += 1

    def linearised_eigenvalues(self, state=None, command_V: float = 0.0, faults: ActuatorFaults = NO_FAULTS):
        """Eigenvalues [1/s] of the finite-difference Jacobian at ``state``."""
        x0 = [float(v) for v in (self.state if state is None else state)]
        scale = (1e-6, 1e-6, 1.0, 1.0)
        f0 = np.array(self.derivative(tuple(x0), command_V, faults))
        jac = np.empty((4, 4))
        for i in range(4):
            shifted = tuple(x0[j] + (scale[i] if j == i else 0.0) for j in range(4))
            jac[:, i] = (np.array(self.derivative(shifted, command_V, faults)) - f0) / scale[i]
        return np.linalg.eigvals(jac)


def _derivative(state, u, faults, p):
    return _make_derivative(p, u, faults)(*state)


def _make_derivative(p: PlantParameters, u: float, faults: ActuatorFaults):
    """The right-hand side for fixed (u, faults), with every constant bound as a local.

    This is the hot loop of every simulation: plain floats and math.sqrt only.
    """
    area = p.displacement_m3_rad
    v01, v02 = p.chamber_1_initial_volume_m3, p.chamber_2_initial_volume_m3
    v1_min, v2_min = MIN_VOLUME_FRACTION * v01, MIN_VOLUME_FRACTION * v02
    beta = p.bulk_modulus_Pa
    valve_flow_gain = p.valve_gain_m3_s_V_sqrtPa * u
    lam = p.valve_laminar_pressure_Pa
    lam_leak = p.leakage_laminar_pressure_Pa
    c0 = p.nominal_leakage_m5_N_s
    ct = faults.leakage_coefficient
    inv_j = 1.0 / p.inertia_kg_m2
    b_over_j = p.viscous_friction_N_m_s_rad * inv_j
    dist_a, dist_b = faults.disturbance_viscous_gain, faults.disturbance_coulomb
    sqrt = math.sqrt
    rsqrt, cubic = regularized_sqrt, laminar_root
    # The valve direction is fixed over the period: drop_i = sign_i P_i + offset_i (model.hydraulics).
    (sign_1, sign_2), (offset_1, offset_2) = valve_drop_fold(u >= 0.0, p.supply_pressure_Pa, p.return_pressure_Pa)

    def derivative(q, w, p1, p2):
        v1 = v01 + area * q   # hydraulics.chamber_volumes inline: a call here costs ~10 % of the plant
        v2 = v02 - area * q
        if v1 < v1_min:
            v1 = v1_min
        if v2 < v2_min:
            v2 = v2_min
        load = p1 - p2
        # Valve pressure drops sit far above the laminar band in normal operation: take the
        # plain sqrt there and call the regularised form only near zero drop.
        drop_1 = sign_1 * p1 + offset_1
        drop_2 = sign_2 * p2 + offset_2
        q1 = valve_flow_gain * (sqrt(drop_1) if drop_1 >= lam else rsqrt(drop_1, lam))
        q2 = valve_flow_gain * (sqrt(drop_2) if drop_2 >= lam else rsqrt(drop_2, lam))
        leakage = c0 * load
        if ct:  # regularized_sqrt with its turbulent branches inline (a call here costs ~10 % of the plant)
            if load >= lam_leak:
                leakage += ct * sqrt(load)
            elif load <= -lam_leak:
                leakage -= ct * sqrt(-load)
            else:
                leakage += ct * cubic(load, lam_leak)
        accel = load * area * inv_j - b_over_j * w
        if w > 0.0:
            accel += dist_a * w + dist_b
        elif w < 0.0:
            accel += dist_a * w - dist_b
        motion_flow = area * w
        return (w, accel, beta / v1 * (q1 - motion_flow - leakage), beta / v2 * (motion_flow + leakage - q2))

    return derivative


def _rk4_period(state, u, faults, p, substeps):
    """(q, q_dot, P1, P2, end stop) after one control period: end stop +1 / -1 when the vane
    rests on the upper / lower stop at its end, else 0.  The stops are inelastic: past a stop
    the angle is put back on it and a velocity into it is zeroed (the pressures go on)."""
    f = _make_derivative(p, u, faults)
    h = p.integration_step_s
    half = 0.5 * h
    sixth = h / 6.0
    stop = p.end_stop_angle_rad
    q, w, p1, p2 = state
    for _ in range(substeps):
        a0, a1, a2, a3 = f(q, w, p1, p2)
        b0, b1, b2, b3 = f(q + half * a0, w + half * a1, p1 + half * a2, p2 + half * a3)
        c0, c1, c2, c3 = f(q + half * b0, w + half * b1, p1 + half * b2, p2 + half * b3)
        d0, d1, d2, d3 = f(q + h * c0, w + h * c1, p1 + h * c2, p2 + h * c3)
        q += sixth * (a0 + 2.0 * (b0 + c0) + d0)
        w += sixth * (a1 + 2.0 * (b1 + c1) + d1)
        p1 += sixth * (a2 + 2.0 * (b2 + c2) + d2)
        p2 += sixth * (a3 + 2.0 * (b3 + c3) + d3)
        if p1 < 0.0:
            p1 = 0.0
        if p2 < 0.0:
            p2 = 0.0
        if q >= stop:
            q = stop
            if w > 0.0:
                w = 0.0
        elif q <= -stop:
            q = -stop
            if w < 0.0:
                w = 0.0
    return (q, w, p1, p2, 1 if q >= stop else -1 if q <= -stop else 0)
