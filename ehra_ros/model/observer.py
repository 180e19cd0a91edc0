"""Run-time NUIO (eqs 13, 14) with the detection rule (23); no cvxpy import here.

Discretisation: forward Euler at the control period T,
    x_hat_k = z_k + N y_k,   z_{k+1} = z_k + T (M xi(x_hat_k) + L (y_k - C x_hat_k)).
M passes only xi_1 = x2 (M's columns 2-4 are zero; checked at construction), so the
observer never needs the valve command u.  Started at z_0 = [y1, 0, 0, -y1] (no fault
at t = 0), the output error stays exactly 0 and x_hat_1 is the dead-reckoned angle
y1(0) + T sum(y2): the only information on q that a sensor fault with unknown input zeta
leaves (see nuio_design).  Units: angles rad, x3 = A (P1 - P2) / J [rad/s^2].

A NaN/inf read-out: the z update reads only the channels of ``z_channels`` (with the
paper's C and our design, I - C N = 0 and N passes only y2 into xi_1 = x_hat_2: the
velocity alone).  While those are valid, z and every x_hat_i whose row of N reads only
valid channels keep updating, the invalid channels taken as 0 (their coefficients in
the update are zero); f_s_hat = z4 + y1 needs the angle, so on an angle-only failure it
and the flag are held and x_hat_1 goes on.  With a z channel invalid, or before the
first fully valid sample, the whole output is held.

The fault flag.  Eq 23 taken literally (policy 'literal': flagged while |f_s_hat| >= chi,
sample by sample) chatters as soon as |f_s_hat| hovers at chi: the controllers' switch to
x_hat_1 moves the actuator, f_s_hat = y1 - x_hat_1 moves with it (PID/PIDC limit cycle,
a stuck sensor against the moving vane), and every fall of the flag switches the used
angle back by ~chi and kicks the valve.  The default 'latched' applies eq 23 once: the
first crossing sets the flag, held until ``reset_flag()`` (a maintenance action; a
sensor whose fault has gone is not trusted again by itself).  'hysteresis' sets at chi
and clears below clear_threshold_deg, for faults that end.  ``flag_rises`` counts the
flag's rising edges (one per detected fault when the policy holds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .nuio_design import NuioDesign
from .parameters import DEG, ConfigError, PlantParameters, info, validate
from .plant import SensorSample
from .protocols import FdiBase

FLAG_POLICIES = ('latched', 'hysteresis', 'literal')


@dataclass(frozen=True)
class FdiParameters:
    threshold_deg: float = info(5.0, 'chi: |f_s_hat| at and above which a sensor fault is flagged [deg]', 0.0,
                                180.0, exclusive_minimum=True)
    flag_policy: str = info('latched', 'fault flag: latched (eq 23 once, held until reset), hysteresis (set at '
                            'chi, clear below clear_threshold_deg) or literal (eq 23 every sample)')
    clear_threshold_deg: float = info(2.5, 'hysteresis policy: the flag clears when |f_s_hat| falls below this '
                                      '[deg] (at most threshold_deg)', 0.0, 180.0)

    def __post_init__(self):
        validate(self)
        if self.flag_policy not in FLAG_POLICIES:
            raise ConfigError(f'parameter flag_policy = {self.flag_policy!r}; choose one of {", ".join(FLAG_POLICIES)}')
        if self.clear_threshold_deg > self.threshold_deg:
            raise ConfigError(f'parameter clear_threshold_deg = {self.clear_threshold_deg!r} must not exceed '
                              f'threshold_deg = {self.threshold_deg!r}')


def next_flag(previous, magnitude_rad, threshold_rad: float, clear_rad: float, policy: str):
    """The fault flag after a sample with |f_s_hat| = ``magnitude_rad`` (module doc); bools or
    numpy arrays alike (the sweep's lanes use it too)."""
    raised = magnitude_rad >= threshold_rad
    if policy == 'latched':
        return raised | previous
    if policy == 'hysteresis':
        return raised | (previous & (magnitude_rad >= clear_rad))
    return raised


class FdiOutput(NamedTuple):
    time_s: float
    estimated_angle_rad: float      # x_hat_1
    fault_estimate_rad: float       # f_s_hat = x_hat_4
    fault_detected: bool            # the flag: |f_s_hat| >= chi under the flag policy
    selected_angle_rad: float       # x_bar_1 of eq 23
    sensor_valid: bool              # False while a read-out is NaN/inf (estimates held)


class NuioTerms(NamedTuple):
    """The design's matrices as sparse (row, column, value) lists, for Nuio and the sweep's
    LaneNuio alike: the matrices are mostly zeros, and the update runs once per control period."""
    m_col1: list          # (i, M[i][0])
    n: list               # (i, j, N[i][j])
    l: list               # (i, j, L[i][j])
    c: list               # (r, i, C[r][i])
    row_channels: list    # per row i of N: the output channels j it reads (N[i][j] != 0)

    @classmethod
    def of(cls, design: NuioDesign) -> 'NuioTerms':
        if any(abs(design.M[i][j]) > 1e-12 for i in range(4) for j in (1, 2, 3)):
            raise ValueError('NUIO needs M with zero columns 2-4 (it would then need u and f, g)')
        return cls(
            m_col1=[(i, float(design.M[i][0])) for i in range(4) if design.M[i][0] != 0.0],
            n=[(i, j, float(design.N[i][j])) for i in range(4) for j in range(3) if design.N[i][j] != 0.0],
            l=[(i, j, float(design.L[i][j])) for i in range(4) for j in range(3) if design.L[i][j] != 0.0],
            c=[(r, i, float(design.C[r][i])) for r in range(3) for i in range(4) if design.C[r][i] != 0.0],
            row_channels=[{j for j in range(3) if design.N[i][j] != 0.0} for i in range(4)])

    def step(self, period_s: float, z, y, x_hat, innovation) -> None:
        """One NUIO step (eqs 13-14, forward Euler): x_hat_k = z_k + N y_k into ``x_hat``, then
        z_{k+1} = z_k + T (M xi_1 + L (y_k - C x_hat_k)) into ``z``.

        z, x_hat (4 rows), y, innovation (3 rows): lists of floats (Nuio) or arrays with a row
        per component and a column per lane (LaneNuio); x_hat and innovation are overwritten.
        """
        x_hat[:] = z
        for i, j, value in self.n:
            x_hat[i] += value * y[j]
        innovation[:] = y
        for r, i, value in self.c:
            innovation[r] -= value * x_hat[i]
        xi_1 = x_hat[1]  # the only component of xi that M passes
        for i, value in self.m_col1:
            z[i] += period_s * value * xi_1
        for i, j, value in self.l:
            z[i] += period_s * value * innovation[j]


class Nuio(FdiBase):
    """The observer with its fault detector; ``update(measured)`` once per sample."""

    def __init__(self, design: NuioDesign, params: FdiParameters, model: PlantParameters, period_s: float):
        terms = NuioTerms.of(design)
        self.params = params
        self.period_s = period_s
        self.threshold_rad = params.threshold_deg * DEG
        self.clear_threshold_rad = params.clear_threshold_deg * DEG
        self.flag_rises = 0   # rising edges of the fault flag so far
        self._flag = False
        self._terms = terms
        self._pressure_to_x3 = model.displacement_m3_rad / model.inertia_kg_m2
        self.z_channels = z_update_channels(design)
        # Channels each published estimate reads through N: x_hat_1 and f_s_hat = x_hat_4.
        self._angle_channels = terms.row_channels[0]
        self._fault_channels = terms.row_channels[3]
        self._z = None
        self._last = None

    def outputs_y(self, sample: SensorSample) -> tuple[float, float, float]:
        """y = [q + f_s, q_dot, A (P1 - P2) / J] from a measured sample."""
        return (sample.angle_rad, sample.velocity_rad_s,
                self._pressure_to_x3 * (sample.chamber_1_pressure_Pa - sample.chamber_2_pressure_Pa))

    def update(self, sample: SensorSample) -> FdiOutput:
        y = self.outputs_y(sample)
        finite = math.isfinite
        if not (finite(y[0]) and finite(y[1]) and finite(y[2])):
            return self._partial_update(sample.time_s, y)
        if self._z is None:
            self._z = [y[0], 0.0, 0.0, -y[0]]
        x_hat = self._step(y)
        fault = x_hat[3]
        detected = self._flag_after(fault)
        out = FdiOutput(sample.time_s, x_hat[0], fault, detected, x_hat[0] if detected else y[0], True)
        self._last = out
        return out

    def _partial_update(self, time_s: float, y) -> FdiOutput:
        """A sample with a NaN/inf channel: update what the valid channels allow (module doc)."""
        invalid = {j for j in range(3) if not math.isfinite(y[j])}
        if self._z is None or invalid & self.z_channels or invalid & self._angle_channels:
            return self._held(time_s)
        x_hat = self._step([0.0 if j in invalid else y[j] for j in range(3)])
        if invalid & self._fault_channels:
            fault, detected = self._last.fault_estimate_rad, self._last.fault_detected
        else:
            fault = x_hat[3]
            detected = self._flag_after(fault)
        out = FdiOutput(time_s, x_hat[0], fault, detected, x_hat[0] if detected else y[0], False)
        self._last = out
        return out

    def _flag_after(self, fault_rad: float) -> bool:
        flag = next_flag(self._flag, abs(fault_rad), self.threshold_rad, self.clear_threshold_rad,
                         self.params.flag_policy)
        self.flag_rises += flag and not self._flag
        self._flag = flag
        return flag

    def reset_flag(self) -> None:
        """Clear the fault flag (the latched policy holds it until this is called)."""
        self._flag = False

    def _step(self, y) -> list:
        """x_hat_k = z_k + N y_k, then z_{k+1}; returns x_hat_k."""
        x_hat, innovation = [0.0] * 4, [0.0] * 3
        self._terms.step(self.period_s, self._z, y, x_hat, innovation)
        return x_hat

    def _held(self, time_s: float) -> FdiOutput:
        if self._last is None:
            return FdiOutput(time_s, math.nan, 0.0, False, math.nan, False)
        return self._last._replace(time_s=time_s, sensor_valid=False)


def z_update_channels(design: NuioDesign) -> set:
    """Output channels j (0-based: 0 angle, 1 velocity, 2 pressure term) the z update reads.

    z_{k+1} - z_k = T (M xi_1 + L (I - C N) y_k - L C z_k) with xi_1 = x_hat_2 = z_2 + (N y_k)_2
    (1-based there): channel j matters where column j of L (I - C N) or N[1][j] is non-zero.
    """
    used = {j for j in range(3) if design.N[1][j] != 0.0}
    for j in range(3):
        # column j of (I - C N), then of L (I - C N)
        column = [(1.0 if r == j else 0.0) - sum(design.C[r][i] * design.N[i][j] for i in range(4)) for r in range(3)]
        if any(abs(sum(design.L[i][r] * column[r] for r in range(3))) > 1e-12 for i in range(4)):
            used.add(j)
    return used
