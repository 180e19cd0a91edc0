"""Stability margins of flow_ftc at its control period, from the linearised sampled loop.

The plant is linearised at rest at mid stroke (q = 0, both chambers at (Ps + Pr)/2,
u = 0, no faults: the least damped point, zeta ~ 0.08, since the valve's flow-pressure
coefficient is zero at null), discretised exactly with a zero-order hold over the
control period T, and closed with FlowFtc's linear law (the NUIO dead reckoning
x_hat_1' = x_hat_1 + T q_dot, the trapezoidal correction, the integral, the flow
inversion at the null pressure drop) and ``delay_steps`` periods of computation delay.
``gain_margin`` scales k_p and k_i together until the spectral radius reaches 1.
Pressures are scaled to MPa inside so that the matrix exponential is well conditioned.
At the symmetric point the mean chamber pressure (P1 + P2)/2 is a neutral mode that
neither moves the vane nor is fed back, so the loop is analysed in (q, q_dot, P1 - P2);
and the controller sees the angle only through the dead reckoning x_hat_1, so the true
angle q drops out too (q - x_hat_1 is a neutral, unobservable mode: the dead-reckoning
offset, which never grows or decays in this noise-free model).
"""
from __future__ import annotations

import math

import numpy as np

from .controllers import FlowFtcParameters
from .parameters import PlantParameters
from .plant import EhraPlant

_PRESSURE_SCALE_PA = 1.0e6  # state in (rad, rad/s, MPa, MPa)


def _expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small, dense)."""
    norm = np.linalg.norm(matrix, 1)
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = matrix / 2.0 ** squarings
    result = np.eye(len(matrix))
    term = np.eye(len(matrix))
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def linearised_plant(plant: PlantParameters) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) at rest at mid stroke, state (q [rad], q_dot [rad/s], P1 - P2 [MPa]), u [V]."""
    model = EhraPlant(plant, plant.integration_step_s)
    x0 = np.array(model.state, dtype=float)
    scale = np.array([1.0, 1.0, _PRESSURE_SCALE_PA, _PRESSURE_SCALE_PA])
    steps = np.array([1e-7, 1e-7, 1.0, 1.0])
    f0 = np.array(model.derivative(tuple(x0), 0.0))
    a = np.empty((4, 4))
    for i in range(4):
        shifted = x0.copy()
        shifted[i] += steps[i]
        a[:, i] = (np.array(model.derivative(tuple(shifted), 0.0)) - f0) / steps[i] * scale[i] / scale
    du = 1e-6  # central difference: the valve flow has a kink in its pressure terms at u = 0
    b = (np.array(model.derivative(tuple(x0), du)) - np.array(model.derivative(tuple(x0), -du))) / (2 * du) / scale
    # (q, q_dot, P1, P2) -> (q, q_dot, P_L = P1 - P2) with P1,2 = P_m +- P_L / 2.
    mean_mode = a[:, 2] + a[:, 3]
    if np.max(np.abs(mean_mode[:2])) > 1e-9 * np.max(np.abs(a)) or abs(mean_mode[2] - mean_mode[3]) > 1e-9 * np.max(np.abs(a)):
        raise ValueError('the plant is not symmetric at mid stroke (V01 != V02?): the reduced model does not apply')
    rows = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, -1.0]])
    columns = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0.5], [0, 0, -0.5]])
    return rows @ a @ columns, rows @ b


def closed_loop_matrix(plant: PlantParameters, model: PlantParameters, gains: FlowFtcParameters,
                       period_s: float, delay_steps: int = 0, gain_scale: float = 1.0) -> np.ndarray:
    """The sampled closed loop: state (plant 3, x_hat_1, integral, delayed commands)."""
    a, b = linearised_plant(plant)
    augmented = np.zeros((4, 4))
    augmented[:3, :3], augmented[:3, 3] = a * period_s, b * period_s
    exp = _expm(augmented)
    if np.max(np.abs(exp[1:3, 0])) > 1e-12:
        raise ValueError('the linearised plant feeds the angle back: the reduced loop does not apply')
    phi, gamma = exp[1:3, 1:3], exp[1:3, 3]  # (q_dot, P_L): the angle q drops out
    kp = gains.position_error_gain_per_s * gain_scale
    ki = gains.position_integral_gain_per_s2 * gain_scale
    mid = 0.5 * (model.supply_pressure_Pa + model.return_pressure_Pa)
    root_drop = math.sqrt(model.supply_pressure_Pa - mid)
    to_volts = 1.0 / (model.valve_gain_m3_s_V_sqrtPa * root_drop)  # flow [m^3/s] -> u [V]
    area = model.displacement_m3_rad
    # u = to_volts (A (kp e + ki I) + C0 (P1 - P2)),  e = -(x_hat_1 + T/2 q_dot)
    # state: 0 q_dot, 1 P_L, 2 x_hat_1, 3 integral I, 4... pending commands (oldest last)
    n = 4 + delay_steps
    command = np.zeros(n)  # u_k as a function of the state at k
    command[0] = -to_volts * area * kp * 0.5 * period_s
    command[1] = to_volts * model.nominal_leakage_m5_N_s * _PRESSURE_SCALE_PA
    command[2] = -to_volts * area * kp
    command[3] = to_volts * area * ki
    loop = np.zeros((n, n))
    loop[:2, :2] = phi
    if delay_steps == 0:
        loop[:2, :] += np.outer(gamma, command)
    else:
        loop[:2, n - 1] = gamma                    # the oldest pending command is applied
        loop[4, :] = command                       # the newest enters the queue
        for i in range(5, n):
            loop[i, i - 1] = 1.0
    loop[2, 2], loop[2, 0] = 1.0, period_s         # x_hat_1 += T q_dot
    loop[3, 3] = 1.0                               # I += T e,  e = -(x_hat_1 + T/2 q_dot)
    loop[3, 2], loop[3, 0] = -period_s, -0.5 * period_s * period_s
    return loop


def spectral_radius(*args, **kwargs) -> float:
    return float(max(abs(np.linalg.eigvals(closed_loop_matrix(*args, **kwargs)))))


def delay_margin_steps(plant: PlantParameters, model: PlantParameters, gains: FlowFtcParameters,
                       period_s: float, upper: int = 200) -> int:
    """The largest computation delay [periods] up to which the sampled loop stays stable."""
    for delay in range(upper + 1):
        if spectral_radius(plant, model, gains, period_s, delay) >= 1.0:
            return delay - 1
    return upper


def gain_margin(plant: PlantParameters, model: PlantParameters, gains: FlowFtcParameters, period_s: float,
                delay_steps: int = 0, upper: float = 1000.0) -> float:
    """The factor on (k_p, k_i) at which the sampled loop loses stability (bisection)."""
    def stable(scale):
        return spectral_radius(plant, model, gains, period_s, delay_steps, scale) < 1.0

    if not stable(1.0):
        return 0.0
    low, high = 1.0, 2.0
    while stable(high):
        low, high = high, high * 2.0
        if high > upper:
            return math.inf
    for _ in range(40):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if stable(middle) else (low, middle)
    return low
