"""The paper's four controllers (eqs 24-44 and the PID baselines) and our flow_ftc.

Every controller sees only what a rig controller sees: the measured sample (angle with
sensor fault, velocity, both pressures), the FDI output and the reference.  ``compute``
returns the saturated valve command u [V] and then updates the controller's own states
(adaptive weights, integrators) by forward Euler over the control period.

Internal units: rad, rad/s, x3 = A (P1 - P2) / J [rad/s^2]; RBF inputs in deg and deg/s
because the paper's centres and width are given in those units.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from .hydraulics import chamber_volumes, valve_root_sum
from .numerics import ordered_sum, power
from .isolation import IsolatingEstimator, IsolationParameters
from .observer import FdiOutput
from .parameters import DEG, ConfigError, PlantParameters, info, validate
from .plant import SensorSample
from .protocols import Controller, ControllerBase
from . import plugins

RBF_CENTRE_LAYOUTS = ('diagonal', 'grid')
#: The model of x2' in the derivatives of the virtual controls (BacksteppingParameters).
VIRTUAL_CONTROL_DERIVATIVES = ('nominal', 'with_disturbance_estimate')


@dataclass(frozen=True)
class BacksteppingParameters:
    """ABTSMC / TSMC gains (paper Sec. IV.A); paper symbols in brackets.

    RBF network (eqs 30-33): the paper's centres c_j = (c, c), c = -30..30 deg(/s) in
    steps of 10, make every Gaussian a function of q + q_dot on its trajectory (q and
    q_dot in deg, deg/s are a quarter period apart with equal amplitude 10), so the
    network cannot represent d = a q_dot + b sign(q_dot); and its sigma-modification
    lambda1 = 0.1 pulls the weights to w = phi z2 / lambda1, making d_hat a proportional
    term in z2 (d_hat / d ~ 0.2).  Ours: a 5 x 5 grid of centres over -20..20 deg x
    -20..20 deg/s (the trajectory visits +-10 deg, +-10 deg/s; one width beyond) and
    lambda1 = 1e-4 (weights forget over 1 / (Gamma1 lambda1) = 20 s, three reference
    periods), so the weights integrate what z2 shows.  Least-squares gain of d_hat on d
    over 12-20 s of case 2: 1.11 (paper's layout: 0.20).  The paper's values stay
    reachable: rbf_centre_layout diagonal, the 7 centres, rbf_weight_decay 0.1.
    """

    position_error_gain_per_s: float = info(15.0, '[k1] virtual-control gain of z1 [1/s]', 0.0, exclusive_minimum=True)
    velocity_error_gain_per_s: float = info(50.0, '[k2] virtual-control gain of z2 [1/s]', 0.0, exclusive_minimum=True)
    surface_gain: float = info(6.0, '[Lambda] gain of z2^alpha in the sliding surface', 0.0, exclusive_minimum=True)
    surface_exponent: float = info(7.0 / 9.0, '[alpha = alpha1/alpha2] surface exponent, in (1/2, 1)', 0.5, 1.0,
                                   exclusive_minimum=True)
    reaching_exponent: float = info(5.0 / 7.0, '[nu] exponent of the fast terminal reaching law, in (0, 1)', 0.0, 1.0,
                                    exclusive_minimum=True)
    reaching_power_gain: float = info(50.0, '[lambda] gain of |s|^nu sign(s) [SI]', 0.0)
    reaching_linear_gain_per_s: float = info(50.0, '[rho] gain of s in the reaching law [1/s]', 0.0)
    singularity_band_rad_s: float = info(1.0e-3, '[Lambda_s] |z2| below which eq 44 uses the polynomial '
                                          '(paper gives no value) [rad/s]', 0.0, 1.0, exclusive_minimum=True)
    rbf_learning_rate: float = info(500.0, '[Gamma1] RBF weight adaptation gain', 0.0)
    rbf_weight_decay: float = info(1.0e-4, '[lambda1] sigma-modification of the RBF weights (paper: 0.1)', 0.0)
    rbf_width_deg: float = info(15.0, '[r_j] width of every Gaussian basis function [deg]', 0.0,
                                exclusive_minimum=True)
    rbf_centres_deg: tuple = (-20.0, -10.0, 0.0, 10.0, 20.0)
    rbf_velocity_centres_deg_s: tuple = (-20.0, -10.0, 0.0, 10.0, 20.0)
    rbf_centre_layout: str = info('grid', 'RBF centres c_j: grid (every angle with every velocity centre) or '
                                  'diagonal (j-th angle with j-th velocity centre; the paper\'s c_j = (c, c))')
    leakage_learning_rate: float = info(1500.0, '[Gamma2] adaptation gain of f_a_hat (eq 39)', 0.0)
    max_leakage_coefficient: float = info(4.5e-10, 'largest fault leakage Ct the projection bounds admit '
                                          '[m^4/(N^0.5 s)]', 0.0)
    max_load_pressure_Pa: float = info(2.0e5, 'largest operating |P_L| the projection bounds admit (the paper\'s '
                                       'literal bound: Ps - Pr = 9.9e6) [Pa]', 0.0, 1.0e9, exclusive_minimum=True)
    input_gain_learning_rate: float = info(0.0, '[gamma_g] adaptation gain of the input-gain factor theta_hat '
                                           '(ours, not in the paper; 0: off, theta_hat = 1)', 0.0)
    min_input_gain_factor: float = info(0.7, 'projection bound: theta_hat >= this', 0.0, 1.0, exclusive_minimum=True)
    max_input_gain_factor: float = info(1.5, 'projection bound: theta_hat <= this', 1.0, 10.0)
    virtual_control_derivative: str = info('nominal', 'the model of x2\' in the derivatives of the virtual controls '
                                           '(eqs 28-38, left open by the paper): nominal (x3 - (B/J) x2) or '
                                           'with_disturbance_estimate (x3 - (B/J) x2 + d_hat)')

    def __post_init__(self):
        validate(self)
        if len(self.rbf_centres_deg) == 0 or len(self.rbf_velocity_centres_deg_s) == 0:
            raise ConfigError('rbf_centres_deg and rbf_velocity_centres_deg_s must hold at least one centre')
        if self.rbf_centre_layout not in RBF_CENTRE_LAYOUTS:
            raise ConfigError(f'parameter rbf_centre_layout = {self.rbf_centre_layout!r}; choose one of '
                              f'{", ".join(RBF_CENTRE_LAYOUTS)}')
        if self.rbf_centre_layout == 'diagonal' and len(self.rbf_centres_deg) != len(self.rbf_velocity_centres_deg_s):
            raise ConfigError('rbf_centre_layout diagonal needs as many rbf_velocity_centres_deg_s as rbf_centres_deg')
        if self.virtual_control_derivative not in VIRTUAL_CONTROL_DERIVATIVES:
            raise ConfigError(f'parameter virtual_control_derivative = {self.virtual_control_derivative!r}; '
                              f'choose one of {", ".join(VIRTUAL_CONTROL_DERIVATIVES)}')

    def surface_polynomial(self) -> tuple[float, float]:
        """(k1s, k2s) of the C1 surface term below the singularity band (BacksteppingTsmc's doc)."""
        ls, alpha = self.singularity_band_rad_s, self.surface_exponent
        return (2.0 - alpha) * ls ** (alpha - 1.0), (alpha - 1.0) * ls ** (alpha - 2.0)

    def leakage_estimate_bound(self, bulk_modulus_Pa, area_m3_rad, inertia_kg_m2, v01_m3, v02_m3):
        """The projection bound on |f_a_hat| (eq 40) [rad/s^3]: Ct_max beta_e A / J (1/V01 + 1/V02)
        sqrt(P_L,max) (BacksteppingTsmc's doc); model floats or per-scenario arrays."""
        return (self.max_leakage_coefficient * bulk_modulus_Pa * area_m3_rad / inertia_kg_m2
                * (1.0 / v01_m3 + 1.0 / v02_m3) * math.sqrt(self.max_load_pressure_Pa))

    def rbf_centre_pairs(self) -> list[tuple[float, float]]:
        """(angle [deg], velocity [deg/s]) of every Gaussian's centre c_j (eq 31)."""
        if self.rbf_centre_layout == 'grid':
            return [(c, v) for c in self.rbf_centres_deg for v in self.rbf_velocity_centres_deg_s]
        return list(zip(self.rbf_centres_deg, self.rbf_velocity_centres_deg_s))


PID_DERIVATIVE_SOURCES = ('velocity', 'error_difference')


@dataclass(frozen=True)
class PidParameters:
    proportional_gain_V_rad: float = info(50.0, '[kp] [V/rad]', 0.0)
    integral_gain_V_rad_s: float = info(10.0, '[ki] [V/(rad s)]', 0.0)
    derivative_gain_V_s_rad: float = info(1.3, '[kd] [V s/rad]', 0.0)
    derivative_source: str = info('velocity', 'de/dt from: velocity (q_dot_d - measured q_dot) or '
                                  'error_difference (backward difference of e over T)')

    def __post_init__(self):
        validate(self)
        if self.derivative_source not in PID_DERIVATIVE_SOURCES:
            raise ConfigError(f'parameter derivative_source = {self.derivative_source!r}; choose one of '
                              f'{", ".join(PID_DERIVATIVE_SOURCES)}')


@dataclass(frozen=True)
class FlowFtcParameters:
    """Gains of the flow_ftc controller (not in the paper; see FlowFtc)."""

    position_error_gain_per_s: float = info(50.0, 'k_p: velocity demand per rad of position error [1/s]', 0.0,
                                            1000.0, exclusive_minimum=True)
    position_integral_gain_per_s2: float = info(400.0, 'k_i: velocity demand per rad s of integrated position '
                                                'error [1/s^2]', 0.0, 1.0e5)

    def __post_init__(self):
        validate(self)


@dataclass(frozen=True)
class BacksteppingTerms:
    """The model quantities of the backstepping law, floats for one controller or per-lane arrays
    (sim.sweep.vectorised.BacksteppingLanes): both call backstepping_law."""

    area: object               # A [m^3/rad]
    inertia: object            # J [kg m^2]
    b_over_j: object           # B / J [1/s]
    v01: object                # V01, V02 [m^3]
    v02: object
    beta_area_area: object     # beta_e A^2 [N m^4 (per rad^2)]
    c0_beta: object            # C0 beta_e [m^3/s]
    input_gain: object         # beta_e k_t A / J: g(x1) of eq 8 per valve root sum
    ps: object                 # supply, return pressure [Pa]
    pr: object
    floor: object              # the valve's laminar transition [Pa], the floor of its pressure drops
    saturation_V: object       # valve saturation [V]
    leakage_bound: object      # |f_a_hat| bound of the projection law (eq 40) [rad/s^3]

    @classmethod
    def of(cls, field_of, gains: BacksteppingParameters) -> 'BacksteppingTerms':
        """From ``field_of(name)``: a PlantParameters field's value (a float, or an array of lanes)."""
        area, inertia, beta = field_of('displacement_m3_rad'), field_of('inertia_kg_m2'), field_of('bulk_modulus_Pa')
        v01, v02 = field_of('chamber_1_initial_volume_m3'), field_of('chamber_2_initial_volume_m3')
        return cls(area, inertia, field_of('viscous_friction_N_m_s_rad') / inertia, v01, v02, beta * area * area,
                   field_of('nominal_leakage_m5_N_s') * beta, beta * field_of('valve_gain_m3_s_V_sqrtPa') * area / inertia,
                   field_of('supply_pressure_Pa'), field_of('return_pressure_Pa'), field_of('valve_laminar_pressure_Pa'),
                   field_of('valve_saturation_V'), gains.leakage_estimate_bound(beta, area, inertia, v01, v02))


def backstepping_law(c, x1, x2, p1, p2, reference):
    """Eqs 24-44 up to the valve command (BacksteppingTsmc's docstring), for one controller
    (floats) or lanes (arrays): (u [V] before saturation, the surface s, the RBF weight rates
    of eq 33 or None, d_hat, the modelled input gain g(x1) R of eq 8).  ``c`` is the controller:
    gains, adaptive, terms (BacksteppingTerms), weights, centre_angles and centre_velocities
    [deg] (broadcast against x1), leakage_estimate, input_gain_factor (theta_hat, read when
    gains.input_gain_learning_rate > 0), and the elementwise steps of its kind that must give the same bits
    (model.numerics): surface_term(z2), power(base, exponent), sign(x) and total(terms) (a sum
    along axis 0 in index order)."""
    g, t = c.gains, c.terms
    r, r_d, r_dd, r_ddd = reference
    x3 = t.area * (p1 - p2) / t.inertia
    k1, k2 = g.position_error_gain_per_s, g.velocity_error_gain_per_s
    b_over_j = t.b_over_j

    # RBF network d_hat = W^T phi(x_bar1, x2) (eqs 30-31), inputs in deg, deg/s.
    width_sq = g.rbf_width_deg * g.rbf_width_deg
    in_1, in_2 = x1 / DEG, x2 / DEG
    if c.adaptive:
        dev_1, dev_2 = in_1 - c.centre_angles, in_2 - c.centre_velocities
        phi = np.exp((np.square(dev_1) + np.square(dev_2)) * (-0.5 / width_sq))
        d_hat = c.total(c.weights * phi)
    else:
        d_hat = 0.0

    z1 = x1 - r
    x2d = -k1 * z1 + r_d                                  # eq 26
    # The model of x2' in the virtual controls' derivatives.  With d_hat in it, the network's
    # estimate feeds back through x3d_dot a second time (a loop that a model error can
    # destabilise), so the default leaves it out; d_hat still enters x3d (eq 29) once.
    accel = x3 - b_over_j * x2
    if g.virtual_control_derivative == 'with_disturbance_estimate':
        accel = accel + d_hat
    x2d_dot = -k1 * (x2 - r_d) + r_dd
    z2 = x2 - x2d
    z2_dot = accel - x2d_dot
    x3d = b_over_j * x2 - k2 * z2 - d_hat + x2d_dot        # eq 29
    x2d_ddot = -k1 * (accel - r_dd) + r_ddd
    if c.adaptive:
        weight_rates = g.rbf_learning_rate * (phi * z2 - g.rbf_weight_decay * c.weights)   # eq 33
        in_rate_1, in_rate_2 = x2 / DEG, accel / DEG
        phi_dot = -phi * (dev_1 * in_rate_1 + dev_2 * in_rate_2) / width_sq
        d_hat_dot = c.total(weight_rates * phi) + c.total(c.weights * phi_dot)
    else:
        weight_rates, d_hat_dot = None, 0.0
    x3d_dot = b_over_j * accel - k2 * z2_dot - d_hat_dot + x2d_ddot
    z3 = x3 - x3d
    sigma, sigma_slope = c.surface_term(z2)
    s = z3 + sigma                                       # eqs 43-44

    v1, v2 = chamber_volumes(x1, t.v01, t.v02, t.area)
    inverse_volumes = 1.0 / v1 + 1.0 / v2
    f = -(t.beta_area_area * x2 / t.inertia + t.c0_beta * x3) * inverse_volumes
    reaching = -g.reaching_linear_gain_per_s * s - g.reaching_power_gain * c.power(abs(s), g.reaching_exponent) \
        * c.sign(s)
    # g(x1) u must equal this (eq 38); g > 0, so sign(u) = sign(demand) fixes R1, R2 (eq 8's g(x1)).
    demand = -f - c.leakage_estimate + x3d_dot - sigma_slope * z2_dot + reaching
    modelled_gain = t.input_gain * valve_root_sum(demand >= 0.0, p1, p2, v1, v2, t.ps, t.pr, t.floor)
    if g.input_gain_learning_rate > 0.0:
        u = demand / (modelled_gain * c.input_gain_factor)
    else:
        u = demand / modelled_gain
    return u, s, weight_rates, d_hat, modelled_gain


class BacksteppingTsmc(ControllerBase):
    """ABTSMC (eqs 24-44) with RBF network and projection law; TSMC without them.

    Reference derivatives are analytic; the unknown acceleration terms in the derivatives
    of the virtual controls use the nominal model x2' = x3 + h(x2) by default, or
    x3 + h(x2) + d_hat (``virtual_control_derivative``: the paper leaves this open).  With
    d_hat there, a d_hat learnt against a model error (k_t over-estimated) feeds back
    through the derivative as a second loop through the network.  Eq 44 as printed is
    not continuous at |z2| = Lambda_s (it mixes nu with alpha and drops Lambda); we use
    the C1 version Lambda (k1s z2 + k2s z2^2 sign z2), k1s = (2 - alpha) Ls^(alpha-1),
    k2s = (alpha - 1) Ls^(alpha-2), which equals Lambda |z2|^alpha sign(z2) and its slope
    at |z2| = Ls.

    The projection bounds of eq 40 follow from eq 9 at the operating load pressure:
    |f_a| <= Ct_max beta_e A / J (1/V01 + 1/V02) sqrt(P_L,max) = 1632 rad/s^3 with
    P_L,max = 0.2 MPa, i.e. a leakage flow of at most Ct_max sqrt(P_L,max) = 2.0e-7 m^3/s.
    The paper leaves P_L,max open; |P_L| <= Ps - Pr (9.9 MPa, 11480 rad/s^3) holds for any
    load but is ~100x the load pressure the rig works at: A P_L = J (q_dd + d) + B q_dot
    needs 0.074 MPa on the paper's trajectory with its disturbance (|q_dd|, |q_dot| <=
    0.175, |d| <= 2.37 rad/s^2), and the TSMC's switch transient peaks at 0.16 MPa.  With
    the supply-pressure bound f_a_hat winds up to ~5900 rad/s^3 in cases 1-2 (no leakage
    at all; the true peak of f_a in case 3 is ~900) and the RBF weights follow it.
    """

    def __init__(self, gains: BacksteppingParameters, model: PlantParameters, period_s: float, adaptive: bool):
        self.gains, self.model, self.period_s, self.adaptive = gains, model, period_s, adaptive
        self.terms = BacksteppingTerms.of(lambda name: getattr(model, name), gains)
        self.centres = gains.rbf_centre_pairs()
        self.centre_angles = np.array([c for c, _ in self.centres], dtype=float)
        self.centre_velocities = np.array([v for _, v in self.centres], dtype=float)
        self.weights = np.zeros(len(self.centres))
        self.leakage_estimate = 0.0  # f_a_hat [rad/s^3]
        self.input_gain_factor = 1.0  # theta_hat: the plant's input gain / the model's
        self.leakage_bound = self.terms.leakage_bound
        self._k1s, self._k2s = gains.surface_polynomial()
        self.last_disturbance_estimate = 0.0

    # The elementwise steps of backstepping_law on floats (numpy's ufuncs where libm differs).
    power = staticmethod(power)

    @staticmethod
    def sign(x: float) -> float:
        return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)

    @staticmethod
    def total(terms: np.ndarray) -> float:
        return float(ordered_sum(terms))

    def surface_term(self, z2: float) -> tuple[float, float]:
        """sigma(z2) of eq 43-44 and its derivative d sigma / d z2."""
        g = self.gains
        magnitude = abs(z2)
        sign = self.sign(z2)
        if magnitude > g.singularity_band_rad_s:
            powered = power(magnitude, g.surface_exponent)
            return g.surface_gain * powered * sign, g.surface_gain * g.surface_exponent * powered / magnitude
        return (g.surface_gain * (self._k1s * z2 + self._k2s * z2 * z2 * sign),
                g.surface_gain * (self._k1s + 2.0 * self._k2s * magnitude))

    def compute(self, sample: SensorSample, fdi: FdiOutput, reference) -> float:
        u, s, weight_rates, d_hat, modelled_gain = backstepping_law(
            self, fdi.selected_angle_rad, sample.velocity_rad_s, sample.chamber_1_pressure_Pa,
            sample.chamber_2_pressure_Pa, reference)
        limit = self.terms.saturation_V
        u = min(max(u, -limit), limit)
        if self.adaptive:
            period = self.period_s
            self.weights = self.weights + period * weight_rates
            estimate = self.leakage_estimate + period * self.gains.leakage_learning_rate * s     # eqs 39-40
            self.leakage_estimate = min(max(estimate, -self.leakage_bound), self.leakage_bound)
            g = self.gains
            if g.input_gain_learning_rate > 0.0:
                # theta_hat' = gamma_g s g_model u (Lyapunov V = s^2 / 2 + theta_tilde^2 / (2 gamma_g)), projected.
                factor = self.input_gain_factor + period * g.input_gain_learning_rate * s * modelled_gain * u
                self.input_gain_factor = min(max(factor, g.min_input_gain_factor), g.max_input_gain_factor)
        self.last_disturbance_estimate = d_hat
        return u


class Pid(ControllerBase):
    """u = kp e + ki int(e) + kd de/dt, e = q_d - position [rad].

    ``use_observer`` True (PIDC): position = x_bar_1 of eq 23; False (PID): the measured
    angle.  The paper does not say how de/dt is formed.  Default: de/dt = q_dot_d - y2,
    from the velocity sensor the rig has (the NUIO reads it too).  The backward
    difference of e ('error_difference') multiplies the angle's step-to-step change by
    kd / T = 1300 V/rad at T = 1 ms: it sustains a 50 Hz limit cycle (steady error
    0.70 deg RMS against 0.42 deg) and kicks the valve to saturation when x_bar_1 jumps
    by chi at detection (the pulse the paper reports for PIDC).  The velocity derivative
    sees neither; it is also what kd would act on at the paper's 0.1 ms.
    """

    def __init__(self, gains: PidParameters, model: PlantParameters, period_s: float, use_observer: bool):
        self.gains, self.period_s, self.use_observer = gains, period_s, use_observer
        self.saturation_V = model.valve_saturation_V
        self.integral = 0.0
        self._previous_error = None

    def compute(self, sample: SensorSample, fdi: FdiOutput, reference) -> float:
        position = fdi.selected_angle_rad if self.use_observer else sample.angle_rad
        error = reference[0] - position
        self.integral += self.period_s * error
        if self.gains.derivative_source == 'velocity':
            rate = reference[1] - sample.velocity_rad_s
        else:
            rate = 0.0 if self._previous_error is None else (error - self._previous_error) / self.period_s
        self._previous_error = error
        g = self.gains
        u = g.proportional_gain_V_rad * error + g.integral_gain_V_rad_s * self.integral + g.derivative_gain_V_s_rad * rate
        return min(max(u, -self.saturation_V), self.saturation_V)


@dataclass(frozen=True)
class FlowLawTerms:
    """The model quantities of FlowFtc's flow law, floats for one controller or per-lane arrays
    (sim.sweep.vectorised.FlowFtcLanes): both call flow_law_command and flow_law_motion_rad."""

    area: object               # A [m^3/rad]
    v01: object                # V01, V02 [m^3]
    v02: object
    b_over_j: object           # B / J [1/s]
    oil_stiffness: object      # beta_e A^2 / J [m^3/s^2]: omega_h^2 = oil_stiffness (1/V1 + 1/V2)
    c0: object                 # nominal leakage C0 [m^5/(N s)]
    kt: object                 # valve gain k_t [m^3/(s V Pa^0.5)]
    ps: object                 # supply, return pressure [Pa]
    pr: object
    floor: object              # the valve's laminar transition [Pa], the floor of its pressure drops
    limit: object              # valve saturation [V]

    @classmethod
    def of(cls, field_of) -> 'FlowLawTerms':
        """From ``field_of(name)``: a PlantParameters field's value (a float, or an array of lanes)."""
        area, inertia = field_of('displacement_m3_rad'), field_of('inertia_kg_m2')
        return cls(area, field_of('chamber_1_initial_volume_m3'), field_of('chamber_2_initial_volume_m3'),
                   field_of('viscous_friction_N_m_s_rad') / inertia, field_of('bulk_modulus_Pa') * area ** 2 / inertia,
                   field_of('nominal_leakage_m5_N_s'), field_of('valve_gain_m3_s_V_sqrtPa'),
                   field_of('supply_pressure_Pa'), field_of('return_pressure_Pa'), field_of('valve_laminar_pressure_Pa'),
                   field_of('valve_saturation_V'))

    def root_drop(self, opening, p1, p2, v1, v2):
        """R [Pa^0.5]: the valve's flow per (k_t u), both chambers weighted by 1/V (eq 8)."""
        return valve_root_sum(opening, p1, p2, v1, v2, self.ps, self.pr, self.floor) / (1.0 / v1 + 1.0 / v2)


def flow_law_command(terms: FlowLawTerms, gains: 'FlowFtcParameters', angle, p1, p2, reference, error_integral,
                     flow_scale=1.0):
    """FlowFtc's law (its docstring) before saturation: (u [V], e [rad], V1, V2 [m^3]) for floats or lanes.
    ``flow_scale`` is a calibration of the model's valve flow (dividing by 1.0 leaves flow_ftc's bits)."""
    r, r_d, r_dd, r_ddd = reference
    error = r - angle
    v1, v2 = chamber_volumes(angle, terms.v01, terms.v02, terms.area)
    inverse_volumes = 1.0 / v1 + 1.0 / v2
    velocity_demand = (r_d + gains.position_error_gain_per_s * error
                       + gains.position_integral_gain_per_s2 * error_integral)
    compression = (r_ddd + terms.b_over_j * r_dd) / (terms.oil_stiffness * inverse_volumes)
    flow = terms.area * (velocity_demand + compression) + terms.c0 * (p1 - p2)
    u = flow / (terms.kt * terms.root_drop(flow >= 0.0, p1, p2, v1, v2)) / flow_scale
    return u, error, v1, v2


def flow_law_motion_rad(terms: FlowLawTerms, period_s: float, command_V, p1, p2, v1, v2):
    """The vane's motion over one period with this command [rad] by the flow law at these chamber
    states: the inverse of flow_law_command (the valve's flow less the nominal leakage moves the vane)."""
    flow = terms.kt * command_V * terms.root_drop(command_V >= 0.0, p1, p2, v1, v2)
    return period_s * (flow - terms.c0 * (p1 - p2)) / terms.area


class FlowFtc(ControllerBase):
    """Fault-tolerant position control through the valve's flow (beyond the paper).

    The paper's backstepping makes the load pressure follow a designed acceleration, so
    every unknown acceleration (the disturbance d, leakage, model error) must be rejected
    by its k1 k2 loop.  A servo-valve driving a stiff oil column is close to a flow, i.e.
    velocity, source instead: the load torque of d needs only a few kPa of the 10 MPa
    supply.  FlowFtc therefore closes the position loop on the velocity the valve delivers:

      q_hat = x_hat_1 + (T/2) (q_dot_k - q_dot_0)   the NUIO angle, always (no threshold
              switch).  The NUIO dead-reckons with forward Euler; this term turns its
              rectangle sum into the trapezoidal one (error O(T^2) instead of O(T)).
      e     = q_d - q_hat
      v_d   = dq_d + k_p e + k_i int(e) dt          velocity demand [rad/s]
      Q_d   = A (v_d + (d3q_d + (B/J) d2q_d) / omega_h^2) + C0 (P1 - P2)
              load flow [m^3/s]: the velocity, the oil compressed by the reference's
              pressure change (omega_h^2 = beta_e A^2 (1/V1 + 1/V2) / J) and the nominal
              leakage
      u     = Q_d / (k_t R),  R = (sqrt(dP1)/V1 + sqrt(dP2)/V2) / (1/V1 + 1/V2)
              the valve flow (eqs 4-5) inverted with the MEASURED pressure drops, weighted
              as they enter x3' in eq 8; the pair of drops follows sign(Q_d)

    The position sensor is never used directly, so a position-sensor fault that still
    delivers a reading cannot reach the loop, and neither can an angle read-out failure
    (NaN): the NUIO's x_hat_1 goes on without it (a NaN velocity or pressure puts it in
    SafeController's hold-then-0 V like every controller); the angle rests on the velocity sensor, whose
    noise makes it a random walk (about 0.01 deg RMS over 20 s for 0.1 deg/s at 1 kHz).
    A period without a valid sample (dropout, NaN read-out) is missing from the NUIO's
    sum for good; ``missed_sample`` adds the motion the valve makes with the command
    applied meanwhile (the flow law at the last sample's pressures) to q_hat instead.
    The integral absorbs flow-gain errors (k_t, leakage); it is frozen while u saturates
    (anti-windup).  Tried and dropped because they did not pay (README, issue 7): an
    adaptive flow-gain scale, an adaptive leakage coefficient against sqrt|P1 - P2|, and
    velocity-error feedback.
    """

    #: Neither the measured nor the selected angle is read (SafeController does not wait for them).
    reads_angle_channel = False

    def __init__(self, gains: FlowFtcParameters, model: PlantParameters, period_s: float):
        self.gains, self.model, self.period_s = gains, model, period_s
        self.terms = FlowLawTerms.of(lambda name: getattr(model, name))
        self.position_error_integral = 0.0  # int(e) dt [rad s]
        self._first_velocity_rad_s = None
        self.missed_motion_rad = 0.0   # angle moved over periods the NUIO did not see
        self._last_chambers = None     # (P1, P2 [Pa], V1, V2 [m^3]) of the last valid sample
        self.last_disturbance_estimate = 0.0
        self.leakage_estimate = 0.0

    def compute(self, sample: SensorSample, fdi: FdiOutput, reference) -> float:
        velocity = sample.velocity_rad_s
        if self._first_velocity_rad_s is None:
            self._first_velocity_rad_s = velocity
        angle = (fdi.estimated_angle_rad + 0.5 * self.period_s * (velocity - self._first_velocity_rad_s)
                 + self.missed_motion_rad)
        return self.command_for(angle, sample, reference)

    def command_for(self, angle: float, sample: SensorSample, reference, flow_scale: float = 1.0) -> float:
        """The flow law (flow_law_command): u [V] that makes the vane follow the reference from
        ``angle`` [rad], saturated; the error integral stops while u saturates."""
        p1, p2 = sample.chamber_1_pressure_Pa, sample.chamber_2_pressure_Pa
        u, error, v1, v2 = flow_law_command(self.terms, self.gains, angle, p1, p2, reference,
                                            self.position_error_integral, flow_scale)
        self._last_chambers = (p1, p2, v1, v2)
        limit = self.terms.limit
        if -limit < u < limit:
            self.position_error_integral += self.period_s * error
            return u
        return min(max(u, -limit), limit)  # saturated (a NaN passes: the plant refuses it)

    def missed_sample(self, applied_command_V: float) -> None:
        """A period without a valid sample, with this command applied [V]: add its motion."""
        if self._last_chambers is None:
            return
        self.missed_motion_rad += self.flow_motion_rad(applied_command_V)

    def flow_motion_rad(self, applied_command_V: float) -> float:
        """The vane's motion over one period with this command [rad] at the last sample (flow_law_motion_rad)."""
        return flow_law_motion_rad(self.terms, self.period_s, applied_command_V, *self._last_chambers)


class IsolatingFtc(FlowFtc):
    """flow_ftc's law on an angle from the encoder, the velocity sensor and the flow law, with
    detection and isolation of a fault on either sensor (model.isolation; beyond the paper).

    Reads neither the FDI nor, necessarily, the angle and velocity channels (a NaN there is a
    missing reading the estimator bridges); a NaN pressure or a dropout is SafeController's
    hold-then-0 V, during which the estimator moves by the flow law.  The estimator needs the
    command applied over each period (after the computation delay): SafeController passes it
    to ``applied``.
    """

    reads_velocity_channel = False
    reads_fdi_estimate = False

    def __init__(self, gains: FlowFtcParameters, isolation: IsolationParameters, model: PlantParameters,
                 period_s: float):
        super().__init__(gains, model, period_s)
        self.isolator = IsolatingEstimator(isolation, period_s)
        self._beta_area = model.bulk_modulus_Pa * model.displacement_m3_rad
        self._previous_load = None      # (P1 - P2 [Pa], 1/V1 + 1/V2 [1/m^3]) of the last valid sample
        self._valve_motion_rad = math.nan

    def compute(self, sample: SensorSample, fdi: FdiOutput, reference) -> float:
        load = sample.chamber_1_pressure_Pa - sample.chamber_2_pressure_Pa
        if self._previous_load is None:
            compression = math.nan
        else:
            previous, inverse_volumes = self._previous_load
            compression = (previous - load) / (self._beta_area * inverse_volumes)
        angle = self.isolator.update(sample.time_s, sample.angle_rad, sample.velocity_rad_s, self._valve_motion_rad,
                                     compression)
        # Before the first encoder reading there is no angle at all: the valve stays centred (the
        # law runs on the reference itself, so its integral does not move).
        known = math.isfinite(angle)
        u = self.command_for(angle if known else reference[0], sample, reference, self.isolator.flow_scale)
        u = u if known else 0.0
        _, _, v1, v2 = self._last_chambers
        self._previous_load = (load, 1.0 / v1 + 1.0 / v2)
        return u

    def missed_sample(self, applied_command_V: float) -> None:
        if self._last_chambers is not None:
            self.isolator.missed(self.flow_motion_rad(applied_command_V), True)

    def applied(self, applied_command_V: float, input_valid: bool) -> None:
        """The command applied over the coming period [V]; its motion enters the next sample's estimate
        (a period after an invalid sample was already moved by ``missed_sample``)."""
        if self._last_chambers is None:
            return
        self._valve_motion_rad = self.flow_motion_rad(applied_command_V) if input_valid else 0.0

    def isolation(self) -> tuple[int, float]:
        """(isolation code, onset estimate [s] or NaN) of the last sample (model.isolation)."""
        return int(self.isolator.isolation), float(self.isolator.since_s)


def _command_value(command) -> float:
    """A command returned as another real number type (a numpy scalar or 0-d array, an int), as a
    float; TypeError for anything else."""
    if isinstance(command, np.ndarray) and command.shape == () and command.dtype.kind in 'iuf':
        command = command[()]
    if isinstance(command, (bool, np.bool_)) or not isinstance(command, (int, np.integer, np.floating)):
        raise TypeError(f'compute returned {type(command).__name__}, not a float [V]')
    return float(command)


class SafeController:
    """Guards a controller against non-finite inputs (a NaN/inf sensor read-out) and outputs.

    On such a sample the inner controller is not called (its states stay clean), the last
    good command is held for ``hold_s`` and then the valve is centred (0 V);
    ``input_valid`` is False meanwhile.  Good samples pass straight through.  The inputs
    checked are the ones the inner controller reads: all of them (the reference included),
    unless it says ``reads_angle_channel = False`` (flow_ftc), when the measured and the
    selected angle may be NaN (the NUIO's x_hat_1 goes on through an angle-only read-out
    failure).  The output is checked too: finite inputs can still overflow (a reading of
    1e308 made the ABTSMC's command NaN); such a command is never returned but handled as
    an invalid input, and the inner controller, whose states may hold the overflow, is
    replaced by a fresh one (``rebuild``), counted in ``output_faults``.
    """

    def __init__(self, inner: Controller, period_s: float, hold_s: float, delay_steps: int = 0, rebuild=None):
        self.inner = inner
        self._rebuild = rebuild
        self.output_faults = 0
        self.first_fault = ''     # what the first exception in ``compute`` was, if any
        self.hold_steps = round(hold_s / period_s)
        self.last_command_V = 0.0
        self.invalid_steps = 0
        self.input_valid = True
        # Computation delay: the command computed from sample k leaves at sample k + delay.
        self._pending_V = collections.deque([0.0] * delay_steps)
        self._reads_angle = inner.reads_angle_channel
        self._reads_velocity = inner.reads_velocity_channel
        self._reads_fdi_estimate = inner.reads_fdi_estimate

    def compute(self, sample: SensorSample, fdi: FdiOutput, reference) -> float:
        command = self._guarded(sample, fdi, reference)
        pending = self._pending_V
        if pending:
            pending.append(command)
            command = pending.popleft()
        if not self.input_valid:
            self.inner.missed_sample(command)
        self.inner.applied(command, self.input_valid)
        return command

    def _guarded(self, sample: SensorSample, fdi: FdiOutput, reference) -> float:
        finite = math.isfinite
        if ((not self._reads_angle or (finite(fdi.selected_angle_rad) and finite(sample.angle_rad)))
                and (not self._reads_fdi_estimate or finite(fdi.estimated_angle_rad))
                and (not self._reads_velocity or finite(sample.velocity_rad_s))
                and finite(sample.chamber_1_pressure_Pa) and finite(sample.chamber_2_pressure_Pa)
                and all(finite(r) for r in reference)):
            try:
                command = self.inner.compute(sample, fdi, reference)
                if type(command) is not float:   # a numpy scalar would make the plant's states numpy's
                    command = _command_value(command)
            except Exception as exc:   # noqa: BLE001 - an overflow, an underflowed volume, a plugin's bug
                command = math.nan
                if not self.first_fault:
                    self.first_fault = f't = {sample.time_s:g} s: {type(exc).__name__}: {" ".join(str(exc).split())}'
            if finite(command):
                self.input_valid = True
                self.invalid_steps = 0
                self.last_command_V = command
                return command
            self.output_faults += 1
            if self._rebuild is not None:
                self.inner = self._rebuild()
        self.input_valid = False
        self.invalid_steps += 1
        return self.last_command_V if self.invalid_steps <= self.hold_steps else 0.0

    def estimates(self) -> tuple[float, float]:
        """(d_hat [rad/s^2], f_a_hat [rad/s^3]) of the ABTSMC; zeros for the others."""
        return self.inner.estimates()

    def isolation(self) -> tuple[int, float]:
        """(sensor isolation code of model.isolation, its onset estimate [s] or NaN); (0, NaN) for a
        controller without an isolating estimator."""
        return self.inner.isolation()


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller is built from (controller.yaml)."""

    controller_type: str = 'abtsmc'
    invalid_input_hold_s: float = info(0.02, 'on a NaN/inf input hold the last command this long, then 0 V [s]',
                                       0.0, 10.0)
    computation_delay_steps: int = info(0, 'the command of sample k is applied at sample k + this '
                                        '[control periods]', 0, 100)
    backstepping: BacksteppingParameters = field(default_factory=BacksteppingParameters)
    pid: PidParameters = field(default_factory=PidParameters)
    flow_ftc: FlowFtcParameters = field(default_factory=FlowFtcParameters)
    isolation: IsolationParameters = field(default_factory=IsolationParameters)
    model: PlantParameters = field(default_factory=PlantParameters)
    #: A plugin controller's parameters: the (key, value) pairs of controller.yaml's plugin section.
    plugin: tuple = ()

    def __post_init__(self):
        delay = self.computation_delay_steps
        if isinstance(delay, bool) or not isinstance(delay, int):
            raise ConfigError(f'parameter computation_delay_steps = {delay!r} must be an integer [control periods]')
        validate(self)


#: The one table of controller types: controller_type -> its controller, built from (ControllerConfig,
#: period_s).  Its keys are CONTROLLER_TYPES, which the CLI offers, run_rig.sh checks (through
#: ros.rig_check and make_controller) and the sweep's lanes follow (sim.sweep.vectorised.LANE_CONTROLLERS).
CONTROLLER_FACTORIES = {
    'abtsmc': lambda config, period_s: BacksteppingTsmc(config.backstepping, config.model, period_s, adaptive=True),
    'tsmc': lambda config, period_s: BacksteppingTsmc(config.backstepping, config.model, period_s, adaptive=False),
    'pidc': lambda config, period_s: Pid(config.pid, config.model, period_s, use_observer=True),
    'pid': lambda config, period_s: Pid(config.pid, config.model, period_s, use_observer=False),
    'flow_ftc': lambda config, period_s: FlowFtc(config.flow_ftc, config.model, period_s),
    'isolating_ftc': lambda config, period_s: IsolatingFtc(config.flow_ftc, config.isolation, config.model, period_s),
}
CONTROLLER_TYPES = tuple(CONTROLLER_FACTORIES)


def make_controller(config: ControllerConfig, period_s: float) -> SafeController:
    """The controller named by controller_type (ours, or a plugin: model.plugins) in its SafeController."""
    kind = config.controller_type
    if kind in CONTROLLER_TYPES:
        def inner():
            return CONTROLLER_FACTORIES[kind](config, period_s)
    else:
        def inner():
            return plugins.build(kind, plugins.CONTROLLER, dict(config.plugin), config.model, period_s,
                                 'controller.yaml', CONTROLLER_TYPES)
    return SafeController(inner(), period_s, config.invalid_input_hold_s, config.computation_delay_steps,
                          rebuild=inner)
