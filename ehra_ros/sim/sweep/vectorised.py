"""The closed loop of many runs at once: one numpy step function on arrays of lanes.

A lane is one (scenario, controller) pair; lane ``s * C + c`` holds scenario ``s`` with
controller ``c`` (scenario-major, so a controller's lanes are the strided view ``[c::C]`` and
one scenario's lanes are contiguous).  Per control period k (t_k = k T), as sim.runner:

    true sample -> fault injector -> NUIO -> controllers -> plant RK4 over T (u_k held)

with the same formulas, in the same floating-point order, as the scalar objects
(``model.plant``, ``model.faults``, ``model.observer``, ``model.controllers``), so a lane equals
``sim.runner.run`` of its scenario to rounding (test_sweep measures it).  Where a law can be
written once for floats and arrays it is, and both call it: the valve and leakage roots
(``model.hydraulics``), the NUIO step (``NuioTerms.step``), the isolating estimator, the
backstepping law (``model.controllers.backstepping_law``) and the flow law (``flow_law_command``);
the plant's right-hand side and the fault injector stay written out here for speed.

Speed (the plant is ~90 % of the work: 4 right-hand sides per RK4 sub-step, 10 sub-steps per
1 ms period): the state is one (4, N) array [q rad, q_dot rad/s, P1 Pa, P2 Pa] so the RK4
combinations are single ufunc calls, both chambers are stacked in (2, N) arrays (volumes,
valve pressure drops, orifice flows), every ufunc writes into a preallocated buffer
(``out=``), and the valve opening direction (fixed over a period) is folded into per-lane
sign and offset arrays once per period.  Scenarios are sorted so that the lanes with a
leakage fault and those with a disturbance are each one contiguous slice; the leakage and
disturbance terms are computed on those slices only.  The laminar branches of the
regularised square roots are taken through masks only when some lane is inside the band.
"""
from __future__ import annotations

import math
from operator import attrgetter
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ...model.config import RigConfig
from ...model.controllers import (CONTROLLER_TYPES, BacksteppingParameters, BacksteppingTerms, ControllerConfig,
                                  FlowLawTerms, PidParameters, backstepping_law, flow_law_command,
                                  flow_law_motion_rad)
from ...model.nuio_design import NuioDesign
from ...model.plugins import NUIO
from ...model.observer import FdiParameters, NuioTerms, next_flag, z_update_channels
from ...model.faults import NOISE_DRAWS_PER_STEP, SensorFault, noise_generator
from ...model.isolation import IsolatingEstimator
from ...model.numerics import ordered_sum
from ...model.parameters import DEG, MPA, PlantParameters
from ...model.hydraulics import laminar_root, regularized_sqrt, valve_drop_fold
from ...model.plant import MIN_VOLUME_FRACTION, check_step
from ..runner import TRACE_FIELDS
from ...model.scenario import PRESSURE_CHANNELS, SENSOR_CHANNELS
from .scenarios import SweepScenario, sensor_fault_onset_s


# --------------------------------------------------------------------------- plant

class LanePlant:
    """EHRA plant (model.plant) on N lanes with the true (shared) plant parameters.

    ``leakage_lanes`` / ``disturbance_lanes``: the contiguous lane slices that may carry a
    leakage fault or a disturbance; ``advance`` takes their per-lane Ct [m^4/(N^0.5 s)] and
    (a [1/s], b [rad/s^2]) for the coming period.
    """

    def __init__(self, params: PlantParameters, control_period_s: float, lanes: int,
                 leakage_lanes: slice, disturbance_lanes: slice):
        self.params = params
        self.substeps = check_step(params, control_period_s)
        self.lanes = n = lanes
        mid = 0.5 * (params.supply_pressure_Pa + params.return_pressure_Pa)
        self.state = np.empty((4, n))
        self.state[0] = params.initial_angle_rad
        self.state[1] = 0.0
        self.state[2:4] = mid
        self.leakage_lanes, self.disturbance_lanes = leakage_lanes, disturbance_lanes
        n_leak = len(range(n)[leakage_lanes])
        n_dist = len(range(n)[disturbance_lanes])
        self.leakage_coefficient = np.zeros(n_leak)
        self.disturbance_viscous_gain = np.zeros(n_dist)
        self.disturbance_coulomb = np.zeros(n_dist)
        # Per-period valve terms: drop = sign * P + offset per chamber, flow gain k_t u.
        self._drop_sign = np.empty((2, n))
        self._drop_offset = np.empty((2, n))
        self._flow_gain = np.empty(n)
        self._opening = np.empty(n, dtype=bool)
        self._u = np.empty(n)
        self._step = self._make_period_integrator(n_leak, n_dist)

    def saturate(self, command_V: np.ndarray, out: np.ndarray) -> np.ndarray:
        limit = self.params.valve_saturation_V
        np.maximum(command_V, -limit, out=out)
        return np.minimum(out, limit, out=out)

    def advance(self, command_V: np.ndarray) -> None:
        """Integrate one control period with the saturated commands u [V] and the faults held."""
        p = self.params
        u = self.saturate(command_V, self._u)
        np.greater_equal(u, 0.0, out=self._opening)
        signs, offsets = valve_drop_fold(self._opening, p.supply_pressure_Pa, p.return_pressure_Pa)
        self._drop_sign[...] = signs
        self._drop_offset[...] = offsets
        np.multiply(u, p.valve_gain_m3_s_V_sqrtPa, out=self._flow_gain)
        with np.errstate(invalid='ignore'):   # the orifice sqrt's NaN below 0 is replaced inside
            self._step()

    def _make_period_integrator(self, n_leak: int, n_dist: int) -> Callable[[], None]:
        """RK4 over one period in ``substeps`` steps; every constant and buffer bound as a local."""
        p = self.params
        n = self.lanes
        x = self.state
        h = p.integration_step_s
        half, sixth = 0.5 * h, h / 6.0
        substeps = self.substeps
        area = p.displacement_m3_rad
        lam, lam_leak = p.valve_laminar_pressure_Pa, p.leakage_laminar_pressure_Pa
        c0 = p.nominal_leakage_m5_N_s
        inv_j = 1.0 / p.inertia_kg_m2
        b_over_j = p.viscous_friction_N_m_s_rad * inv_j
        v0 = np.array([[p.chamber_1_initial_volume_m3], [p.chamber_2_initial_volume_m3]])
        v_min = MIN_VOLUME_FRACTION * v0
        area_signed = np.array([[area], [-area]])           # V1 = V01 + A q, V2 = V02 - A q
        beta_signed = np.array([[p.bulk_modulus_Pa], [-p.bulk_modulus_Pa]])
        drop_sign, drop_offset, flow_gain = self._drop_sign, self._drop_offset, self._flow_gain
        ct, dist_a, dist_b = self.leakage_coefficient, self.disturbance_viscous_gain, self.disturbance_coulomb
        leak_sl, dist_sl = self.leakage_lanes, self.disturbance_lanes
        stage = np.empty((4, n))
        k1, k2, k3, k4 = (np.empty((4, n)) for _ in range(4))
        acc = np.empty((4, n))
        vol = np.empty((2, n))
        drop = np.empty((2, n))
        root = np.empty((2, n))
        flows = np.empty((2, n))       # [A q_dot, A q_dot + q_L]
        load = np.empty(n)
        leak = np.empty(n)
        tmp = np.empty(n)
        leak_abs, leak_root = np.empty(n_leak), np.empty(n_leak)
        dist_tmp, dist_sign = np.empty(n_dist), np.empty(n_dist)
        multiply, add, subtract, divide = np.multiply, np.add, np.subtract, np.divide
        maximum, sqrt, copysign, absolute = np.maximum, np.sqrt, np.copysign, np.abs

        # Views of the fixed buffers, made once (a view costs as much as a small ufunc call).
        root_1, flows_1, flows_2 = root[0], flows[0], flows[1]
        load_leak, leak_leak = load[leak_sl], leak[leak_sl]
        min_reduce, nonzero, less = np.minimum.reduce, np.nonzero, np.less
        drop_flat, root_flat = drop.reshape(-1), root.reshape(-1)

        def state_views(s):
            return s[0], s[1], s[2:4], s[2], s[3], s[1][dist_sl]

        def rate_views(k):
            return k, k[0], k[1], k[2:4]

        def derivative(sv, kv):
            """d/dt of the stage state (4, N) into k: the scalar plant's right-hand side."""
            q, w, pressures, p_1, p_2, w_dist = sv
            k, k_angle, accel, k_pressures = kv
            multiply(area_signed, q, out=vol)
            add(vol, v0, out=vol)
            maximum(vol, v_min, out=vol)
            divide(beta_signed, vol, out=vol)                 # [beta/V1, -beta/V2]
            multiply(drop_sign, pressures, out=drop)
            add(drop, drop_offset, out=drop)
            sqrt(drop, out=root)                              # NaN below 0: fixed just below
            if min_reduce(drop, None) < lam:                  # some drop in the laminar band
                band = nonzero(less(drop_flat, lam))[0]
                root_flat.put(band, regularized_sqrt(drop_flat.take(band), lam))
            multiply(root, flow_gain, out=root)               # orifice flows Q1, Q2
            subtract(p_1, p_2, out=load)
            multiply(load, c0, out=leak)
            if n_leak:
                absolute(load_leak, out=leak_abs)
                sqrt(leak_abs, out=leak_root)
                copysign(leak_root, load_leak, out=leak_root)
                if min_reduce(leak_abs, None) < lam_leak:     # laminar band: a few lanes at a time
                    band = nonzero(less(leak_abs, lam_leak))[0]
                    leak_root.put(band, laminar_root(load_leak.take(band), lam_leak))
                multiply(leak_root, ct, out=leak_root)
                add(leak_leak, leak_root, out=leak_leak)
            multiply(w, area, out=flows_1)
            add(flows_1, leak, out=flows_2)
            subtract(root, flows, out=root)                    # [Q1 - A q_dot, Q2 - (A q_dot + q_L)]
            subtract(root_1, leak, out=root_1)                 # (Q1 - A q_dot) - q_L
            multiply(root, vol, out=k_pressures)
            multiply(load, area, out=accel)                   # (P_L A) / J in the scalar's order
            multiply(accel, inv_j, out=accel)
            multiply(w, b_over_j, out=tmp)
            subtract(accel, tmp, out=accel)
            if n_dist:
                np.sign(w_dist, out=dist_sign)
                multiply(dist_sign, dist_b, out=dist_sign)
                multiply(w_dist, dist_a, out=dist_tmp)
                add(dist_tmp, dist_sign, out=dist_tmp)
                accel_dist = accel[dist_sl]
                add(accel_dist, dist_tmp, out=accel_dist)
            np.copyto(k_angle, w)

        x_views, stage_views = state_views(x), state_views(stage)
        k1_views, k2_views, k3_views, k4_views = (rate_views(k) for k in (k1, k2, k3, k4))
        pressures_x = x[2:4]
        angle_x, velocity_x = x[0], x[1]
        stop = p.end_stop_angle_rad

        def end_stops():
            # As model.plant: the angle put back on a stop, a velocity into it zeroed.
            for side in (1.0, -1.0):
                lanes = angle_x * side >= stop
                if lanes.any():
                    angle_x[lanes] = side * stop
                    velocity_x[lanes & (velocity_x * side > 0.0)] = 0.0

        def period():
            for _ in range(substeps):
                derivative(x_views, k1_views)
                multiply(k1, half, out=stage)
                add(stage, x, out=stage)
                derivative(stage_views, k2_views)
                multiply(k2, half, out=stage)
                add(stage, x, out=stage)
                derivative(stage_views, k3_views)
                multiply(k3, h, out=stage)
                add(stage, x, out=stage)
                derivative(stage_views, k4_views)
                add(k2, k3, out=acc)
                multiply(acc, 2.0, out=acc)
                add(acc, k1, out=acc)
                add(acc, k4, out=acc)
                multiply(acc, sixth, out=acc)
                add(x, acc, out=x)
                maximum(pressures_x, 0.0, out=pressures_x)
                if angle_x.max() >= stop or angle_x.min() <= -stop:
                    end_stops()

        return period


# --------------------------------------------------------------------------- faults

class ScenarioFaults:
    """The fault injector's time functions per scenario (model.faults): f_s, Ct, (a, b)."""

    def __init__(self, scenarios: list[SweepScenario], control_period_s: float):
        if control_period_s > SensorFault.MAX_STEP_S:
            raise ValueError(f'control period {control_period_s} s above the sensor fault\'s RK4 step '
                             f'{SensorFault.MAX_STEP_S} s: the vectorised injector takes one step per period')
        s = len(scenarios)
        inf = math.inf

        def field_of(section, name, none=0.0):
            return _per_scenario(scenarios, section, attrgetter(name), none)

        self.sensor_onset_s = field_of('sensor_fault', 'onset_s', inf)
        self.decay_rate_per_s = field_of('sensor_fault', 'decay_rate_per_s')
        self.zeta_offset_deg_s = field_of('sensor_fault', 'zeta_offset_deg_s')
        self.zeta_amplitude_deg_s = field_of('sensor_fault', 'zeta_amplitude_deg_s')
        self.zeta_omega_rad_s = 2.0 * math.pi * field_of('sensor_fault', 'zeta_frequency_hz')
        self.zeta_phase_rad = field_of('sensor_fault', 'zeta_phase_deg') * DEG
        self.has_sensor_fault = np.isfinite(self.sensor_onset_s)
        self.leakage_onset_s = field_of('leakage', 'onset_s', inf)
        self.leakage_max = field_of('leakage', 'coefficient_m4_sqrtN_s')
        self.leakage_growth_per_s = field_of('leakage', 'growth_rate_per_s')
        self.disturbance_onset_s = field_of('disturbance', 'onset_s', inf)
        self.disturbance_a = field_of('disturbance', 'viscous_gain_per_s')
        self.disturbance_b = field_of('disturbance', 'coulomb_rad_s2')
        self.sensor_fault_rad = np.zeros(s)
        self._time_s = self.sensor_onset_s.copy()      # time of the integrated f_s value
        self._zeta_at_time = np.where(self.has_sensor_fault, self.zeta(self.sensor_onset_s), 0.0)

    def zeta(self, t) -> np.ndarray:
        """zeta(t) [rad/s] per scenario (t scalar or per scenario)."""
        with np.errstate(invalid='ignore'):
            phase = np.sin(self.zeta_omega_rad_s * t + self.zeta_phase_rad)
        return (self.zeta_offset_deg_s + self.zeta_amplitude_deg_s * phase) * DEG

    def sensor_fault_at(self, t: float) -> np.ndarray:
        """f_s(t) [rad]: one RK4 step from the last query, zero up to and including the onset."""
        active = t > self.sensor_onset_s
        if not active.any():
            return self.sensor_fault_rad
        ks, f, t0 = self.decay_rate_per_s, self.sensor_fault_rad, self._time_s
        h = t - t0
        z0 = self._zeta_at_time
        z_mid = self.zeta(t0 + 0.5 * h)
        z1 = self.zeta(t)
        neg_ks = -ks
        k1 = neg_ks * f + z0
        k2 = neg_ks * (f + 0.5 * h * k1) + z_mid
        k3 = neg_ks * (f + 0.5 * h * k2) + z_mid
        k4 = neg_ks * (f + h * k3) + z1
        new = f + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        self.sensor_fault_rad = np.where(active, new, 0.0)
        self._time_s = np.where(active, t, t0)
        self._zeta_at_time = np.where(active, z1, z0)
        return self.sensor_fault_rad

    def leakage_at(self, t: float, out: np.ndarray) -> np.ndarray:
        """Ct(t) of eq 46 per scenario of ``out``'s length (the leading, leakage scenarios)."""
        n = len(out)
        onset = self.leakage_onset_s[:n]
        elapsed = t - onset
        grown = (1.0 - np.exp(-self.leakage_growth_per_s[:n] * np.maximum(elapsed, 0.0))) * self.leakage_max[:n]
        np.copyto(out, np.where(t >= onset, grown, 0.0))
        return out

    def disturbance_at(self, t: float, scenario_slice: slice) -> tuple[np.ndarray, np.ndarray]:
        """(a [1/s], b [rad/s^2]) of eq 45 for the scenarios of ``scenario_slice``."""
        on = t > self.disturbance_onset_s[scenario_slice]
        return (np.where(on, self.disturbance_a[scenario_slice], 0.0),
                np.where(on, self.disturbance_b[scenario_slice], 0.0))


def _per_scenario(scenarios, section: str, value, none=0.0) -> np.ndarray:
    """``value(spec)`` per scenario of a scenario section, ``none`` where it has none (float)."""
    return np.array([none if (spec := getattr(sc.scenario, section)) is None else value(spec)
                     for sc in scenarios], dtype=float)


def _window(scenarios, section: str):
    """(onset_s, end_s, present) per scenario of a windowed fault section [onset, onset + duration)."""
    onset = _per_scenario(scenarios, section, attrgetter('onset_s'), math.inf)
    end = _per_scenario(scenarios, section, lambda x: x.onset_s + x.duration_s, math.inf)
    return onset, end, np.array([getattr(sc.scenario, section) is not None for sc in scenarios], dtype=bool)


class LaneInjector:
    """model.faults.FaultInjector on lanes: measured samples (4, N) from the true states (4, N).

    Per scenario (S,): the eq-7 fault, drift, bias, noise burst, pressure bias and the
    run-wide noise (they depend on time and the scenario's generators only); per lane: the
    stuck reading (it holds the lane's own measured angle), NaN read-outs and dropouts.
    Random numbers are drawn from the same seeded Generators as model.faults, a chunk of
    steps at a time (the stream is the same as one draw per step).
    """

    NOISE_CHUNK_STEPS = 1000

    def __init__(self, scenarios: list[SweepScenario], control_period_s: float, controllers: int):
        self.faults = ScenarioFaults(scenarios, control_period_s)
        self.scenarios, self.controllers = len(scenarios), controllers
        sc_of = [sc.scenario for sc in scenarios]

        self.drift_onset, self.drift_end, self.has_drift = _window(scenarios, 'position_drift')
        self.drift_rate_rad_s = _per_scenario(scenarios, 'position_drift', lambda x: x.rate_deg_s * DEG)
        self.bias_onset, self.bias_end, self.has_bias = _window(scenarios, 'position_bias')
        self.bias_rad = _per_scenario(scenarios, 'position_bias', lambda x: x.bias_deg * DEG)
        self.burst_onset, self.burst_end, self.has_burst = _window(scenarios, 'position_noise_burst')
        self.burst_std_rad = _per_scenario(scenarios, 'position_noise_burst', lambda x: x.std_deg * DEG)
        self.pbias_onset, self.pbias_end, self.has_pbias = _window(scenarios, 'pressure_bias')
        self.pbias_Pa = np.zeros((2, self.scenarios))
        for i, c in enumerate(sc_of):
            if c.pressure_bias is not None:
                self.pbias_Pa[PRESSURE_CHANNELS.index(c.pressure_bias.channel), i] = c.pressure_bias.bias_MPa * MPA
        self.stuck_onset, self.stuck_end, self.has_stuck = _window(scenarios, 'position_stuck')
        # Velocity-sensor classes: gain, bias and burst per scenario, stuck and dropout per lane.
        self.vscale_onset, self.vscale_end, self.has_vscale = _window(scenarios, 'velocity_scale')
        self.vscale_gain = _per_scenario(scenarios, 'velocity_scale', lambda x: x.gain(), 1.0)
        self.vbias_onset, self.vbias_end, self.has_vbias = _window(scenarios, 'velocity_bias')
        self.vbias_rad_s = _per_scenario(scenarios, 'velocity_bias', lambda x: x.bias_deg_s * DEG)
        self.vburst_onset, self.vburst_end, self.has_vburst = _window(scenarios, 'velocity_noise_burst')
        self.vburst_std_rad_s = _per_scenario(scenarios, 'velocity_noise_burst', lambda x: x.std_deg_s * DEG)
        self.vstuck_onset, self.vstuck_end, self.has_vstuck = _window(scenarios, 'velocity_stuck')
        self.vdropout_onset, self.vdropout_end, self.has_vdropout = _window(scenarios, 'velocity_dropout')
        self.nan_onset, self.nan_end, self.has_nan = _window(scenarios, 'sensor_nan')
        self.nan_channel = np.array([0 if c.sensor_nan is None else SENSOR_CHANNELS.index(c.sensor_nan.channel)
                                     for c in sc_of])
        self.dropout_onset, self.dropout_end, self.has_dropout = _window(scenarios, 'sensor_dropout')
        # Noise: scale (S, 4) [rad, rad/s, Pa, Pa] per standard normal, generators of the noisy scenarios.
        self.noise_index = np.flatnonzero([c.sensor_noise is not None for c in sc_of])
        self.noise_scale = np.zeros((self.scenarios, 4))
        for i in self.noise_index:
            n = sc_of[i].sensor_noise
            self.noise_scale[i] = (n.position_std_deg * DEG, n.velocity_std_deg_s * DEG,
                                   n.chamber_1_pressure_std_MPa * MPA, n.chamber_2_pressure_std_MPa * MPA)
        self._noise_generators = [noise_generator('sensor_noise', sc_of[i].sensor_noise.seed)
                                  for i in self.noise_index]
        self._noise_count = NOISE_DRAWS_PER_STEP['sensor_noise']
        self.burst_index = np.flatnonzero(self.has_burst)
        self._burst_generators = [noise_generator('position_noise_burst', sc_of[i].position_noise_burst.seed)
                                  for i in self.burst_index]
        self.vburst_index = np.flatnonzero(self.has_vburst)
        self._vburst_generators = [noise_generator('velocity_noise_burst', sc_of[i].velocity_noise_burst.seed)
                                   for i in self.vburst_index]
        self._noise_chunk = self._burst_chunk = self._vburst_chunk = None
        self._white = np.zeros((self.scenarios, 4))
        self._burst = np.zeros(self.scenarios)
        self._vburst = np.zeros(self.scenarios)
        n_lanes = self.scenarios * controllers
        self.offset_lanes = np.zeros(n_lanes)        # true position-sensor fault per lane [rad]
        self._stuck_reading = np.zeros(n_lanes)
        self._stuck_before = np.zeros(n_lanes, dtype=bool)
        self._stuck_velocity = np.zeros(n_lanes)
        self._vstuck_before = np.zeros(n_lanes, dtype=bool)

    def _lanes(self, values: np.ndarray) -> np.ndarray:
        """A per-scenario array repeated on each scenario's controller lanes (N,)."""
        return np.repeat(values, self.controllers, axis=-1)

    def _draw(self, k: int) -> None:
        chunk = self.NOISE_CHUNK_STEPS
        row = k % chunk
        if self._noise_generators:
            if row == 0 or self._noise_chunk is None:
                self._noise_chunk = np.stack([g.standard_normal((chunk, self._noise_count))
                                              for g in self._noise_generators])
            self._white[self.noise_index] = self._noise_chunk[:, row]
        if self._burst_generators:
            if row == 0 or self._burst_chunk is None:
                self._burst_chunk = np.stack([g.standard_normal(chunk) for g in self._burst_generators])
            self._burst[self.burst_index] = self._burst_chunk[:, row]
        if self._vburst_generators:
            if row == 0 or self._vburst_chunk is None:
                self._vburst_chunk = np.stack([g.standard_normal(chunk) for g in self._vburst_generators])
            self._vburst[self.vburst_index] = self._vburst_chunk[:, row]

    def step(self, k: int, t: float, true_state: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Write the measured samples at t = k T into ``measured``; return the true sensor fault per lane."""
        self._draw(k)
        offset = self.faults.sensor_fault_at(t)
        if self.has_drift.any():
            elapsed = np.minimum(t, self.drift_end) - self.drift_onset
            offset = offset + np.where(t >= self.drift_onset, self.drift_rate_rad_s * elapsed, 0.0)
        if self.has_bias.any():
            offset = offset + np.where((self.bias_onset <= t) & (t < self.bias_end), self.bias_rad, 0.0)
        if self.has_burst.any():
            offset = offset + np.where((self.burst_onset <= t) & (t < self.burst_end),
                                       self.burst_std_rad * self._burst, 0.0)
        s, c = self.scenarios, self.controllers
        lanes = self.offset_lanes
        lanes.reshape(s, c)[...] = offset[:, None]
        np.add(true_state[0], lanes, out=measured[0])
        np.copyto(measured[1:4], true_state[1:4])
        by_scenario = measured.reshape(4, s, c)
        if self.has_pbias.any():
            on = (self.pbias_onset <= t) & (t < self.pbias_end)
            by_scenario[2:4] += np.where(on, self.pbias_Pa, 0.0)[:, :, None]
        if self.has_vscale.any():
            on = (self.vscale_onset <= t) & (t < self.vscale_end)
            by_scenario[1] *= np.where(on, self.vscale_gain, 1.0)[:, None]
        if self.has_vbias.any():
            on = (self.vbias_onset <= t) & (t < self.vbias_end)
            by_scenario[1] += np.where(on, self.vbias_rad_s, 0.0)[:, None]
        if self.has_vburst.any():
            on = (self.vburst_onset <= t) & (t < self.vburst_end)
            by_scenario[1] += np.where(on, self.vburst_std_rad_s * self._vburst, 0.0)[:, None]
        if self._noise_generators:
            by_scenario += (self.noise_scale * self._white).T[:, :, None]
        if self.has_stuck.any():
            stuck = self._lanes((self.stuck_onset <= t) & (t < self.stuck_end))
            entering = stuck & ~self._stuck_before
            self._stuck_reading[entering] = measured[0][entering]
            np.copyto(measured[0], self._stuck_reading, where=stuck)
            np.copyto(lanes, measured[0] - true_state[0], where=stuck)
            self._stuck_before = stuck
        if self.has_vstuck.any():
            stuck = self._lanes((self.vstuck_onset <= t) & (t < self.vstuck_end))
            entering = stuck & ~self._vstuck_before
            self._stuck_velocity[entering] = measured[1][entering]
            np.copyto(measured[1], self._stuck_velocity, where=stuck)
            self._vstuck_before = stuck
        if self.has_nan.any():
            on = self._lanes((self.nan_onset <= t) & (t < self.nan_end))
            if on.any():
                lane_index = np.flatnonzero(on)
                measured[self._lanes(self.nan_channel)[lane_index], lane_index] = np.nan
        if self.has_vdropout.any():
            on = self._lanes((self.vdropout_onset <= t) & (t < self.vdropout_end))
            measured[1][on] = np.nan
        if self.has_dropout.any():
            on = self._lanes((self.dropout_onset <= t) & (t < self.dropout_end))
            if on.any():
                measured[:, on] = np.nan
        return lanes


# --------------------------------------------------------------------------- NUIO

class LaneNuio:
    """model.observer.Nuio on N lanes (forward Euler at T, the flag of model.observer.next_flag)."""

    def __init__(self, design: NuioDesign, params: FdiParameters, model: PlantParameters, period_s: float,
                 lanes: int):
        terms = NuioTerms.of(design)
        self.period_s = period_s
        self.threshold_rad = params.threshold_deg * DEG
        self.clear_threshold_rad = params.clear_threshold_deg * DEG
        self.flag_policy = params.flag_policy
        self._terms = terms
        self._pressure_to_x3 = model.displacement_m3_rad / model.inertia_kg_m2
        # model.observer.Nuio's partial update: the channels z reads, and those each x_hat_i reads via N.
        self._z_channels = sorted(z_update_channels(design) | terms.row_channels[0])
        self._row_channels = [sorted(channels) for channels in terms.row_channels]
        self.z = np.zeros((4, lanes))
        self._uninitialised = np.ones(lanes, dtype=bool)   # no valid sample yet: z not started
        self._pending_start = True
        self.y = np.empty((3, lanes))
        self.innovation = np.empty((3, lanes))
        # The held output before any valid sample (model.observer.Nuio._held): x_hat_1 NaN, f_s_hat 0.
        self.x_hat = np.zeros((4, lanes))
        self.x_hat[0] = np.nan
        self.detected = np.zeros(lanes, dtype=bool)
        self.selected = np.full(lanes, np.nan)
        self._abs = np.empty(lanes)

    def update(self, measured: np.ndarray) -> None:
        """measured (4, N) [angle rad, velocity rad/s, P1 Pa, P2 Pa]; sets x_hat, detected, selected."""
        y = self.y
        np.copyto(y[0], measured[0])
        np.copyto(y[1], measured[1])
        np.subtract(measured[2], measured[3], out=y[2])
        y[2] *= self._pressure_to_x3
        z, x_hat, innovation = self.z, self.x_hat, self.innovation
        all_valid = bool(np.isfinite(y.sum()))
        if not all_valid:
            # A NaN/inf read-out.  Lanes whose z (and x_hat_1) channels are valid update with the
            # invalid channels as 0 and hold the estimates reading them (f_s_hat and the flag on an
            # angle failure); the other lanes (or not yet started) repeat their last output, z frozen.
            finite_y = np.isfinite(y)
            valid = finite_y.all(axis=0)
            partial = ~valid & finite_y[self._z_channels].all(axis=0) & ~self._uninitialised
            frozen = ~valid & ~partial
            held = [a.copy() for a in (z, x_hat, self.detected, self.selected)]
            angle_reading = y[0].copy()
            np.copyto(y, 0.0, where=~finite_y & partial)
        if self._pending_start:
            start = self._uninitialised if all_valid else self._uninitialised & valid
            z[0][start] = y[0][start]
            z[3][start] = -y[0][start]
            self._uninitialised &= ~start
            self._pending_start = bool(self._uninitialised.any())
        self._terms.step(self.period_s, z, y, x_hat, innovation)
        np.abs(x_hat[3], out=self._abs)
        self.detected[...] = next_flag(self.detected, self._abs, self.threshold_rad, self.clear_threshold_rad,
                                       self.flag_policy)
        np.copyto(self.selected, y[0])
        np.copyto(self.selected, x_hat[0], where=self.detected)
        if not all_valid:
            for now, before in zip((z, x_hat, self.detected, self.selected), held):
                now[..., frozen] = before[..., frozen]
            if partial.any():
                for i, channels in enumerate(self._row_channels):
                    stale = partial & ~finite_y[channels].all(axis=0)
                    x_hat[i][stale] = held[1][i][stale]
                    if i == 3:  # the flag follows f_s_hat
                        self.detected[stale] = held[2][stale]
                self.selected[partial] = np.where(self.detected, x_hat[0], angle_reading)[partial]


# --------------------------------------------------------------------------- controllers

def model_array(models: list[PlantParameters], name: str) -> np.ndarray:
    """One model parameter per scenario (S,)."""
    return np.array([getattr(m, name) for m in models], dtype=float)


class LaneController:
    """One controller on its lanes (S,): model.protocols.Controller on arrays, with the same optional
    members and defaults (ControllerBase), for the sweep's loop.

    ``compute(measured_angle, velocity, p1, p2, selected, estimated, reference, out)`` writes u [V]
    of every lane into ``out``; on lanes with an invalid input the loop restores ``state_arrays()``
    afterwards (then calls ``states_restored``) and applies SafeController's held command instead.
    """

    reads_angle_channel = True
    reads_velocity_channel = True
    reads_fdi_estimate = True
    #: True: it keeps SafeController's rules (held command, computation delay, missed samples) on its
    #: lanes itself (sim.sweep.plugin_lanes), and the loop leaves them to it.
    guards_itself = False
    #: The isolating estimator whose alarms the sweep reports (ISOLATION_RESULTS), if any.
    isolator: IsolatingEstimator | None = None
    #: Per-lane signals recorded in the trace (model.protocols.Controller.estimates / isolation).
    disturbance_estimate: np.ndarray | float = 0.0
    leakage_estimate: np.ndarray | float = 0.0
    sensor_isolation: np.ndarray | int = 0

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        raise NotImplementedError

    def state_arrays(self) -> list[np.ndarray]:
        return []

    def states_restored(self) -> None:
        """Some lanes' states were just restored to before this sample."""
        return None

    def missed_samples(self, applied_command_V, missed) -> None:
        """Controller.missed_sample on the lanes in ``missed``."""
        return None

    def applied(self, applied_command_V, input_valid) -> None:
        """Controller.applied on the lanes."""
        return None


class BacksteppingLanes(LaneController):
    """model.controllers.BacksteppingTsmc on one controller's lanes (S,), per-scenario models."""

    def __init__(self, gains: BacksteppingParameters, models: list[PlantParameters], period_s: float,
                 adaptive: bool):
        self.gains, self.period_s, self.adaptive = gains, period_s, adaptive
        s = len(models)
        self.terms = BacksteppingTerms.of(lambda name: model_array(models, name), gains)
        self._k1s, self._k2s = gains.surface_polynomial()
        centres = np.array(gains.rbf_centre_pairs(), dtype=float)
        self.centre_angles, self.centre_velocities = centres[:, :1], centres[:, 1:]   # (centres, 1)
        self.weights = np.zeros((len(centres), s))
        self.leakage_estimate = np.zeros(s)
        self.disturbance_estimate = np.zeros(s)
        self.input_gain_factor = np.ones(s)

    def state_arrays(self) -> list[np.ndarray]:
        return [self.weights, self.leakage_estimate, self.disturbance_estimate, self.input_gain_factor]

    # The elementwise steps of model.controllers.backstepping_law on lane arrays.
    total = staticmethod(ordered_sum)     # in index order, as the scalar (model.numerics)
    sign = staticmethod(np.sign)

    @staticmethod
    def power(base, exponent):
        return base ** exponent           # numpy's ufunc, as model.numerics.power on a float

    def surface_term(self, z2: np.ndarray):
        g = self.gains
        magnitude = np.abs(z2)
        sign = np.sign(z2)
        power = magnitude ** g.surface_exponent
        outer = magnitude > g.singularity_band_rad_s
        sigma = np.where(outer, g.surface_gain * power * sign,
                         g.surface_gain * (self._k1s * z2 + self._k2s * z2 * z2 * sign))
        with np.errstate(divide='ignore', invalid='ignore'):
            slope_outer = g.surface_gain * g.surface_exponent * power / magnitude
        slope = np.where(outer, slope_outer, g.surface_gain * (self._k1s + 2.0 * self._k2s * magnitude))
        return sigma, slope

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        u, s, weight_rates, d_hat, modelled_gain = backstepping_law(self, selected, velocity, p1, p2, reference)
        limit = self.terms.saturation_V
        np.clip(u, -limit, limit, out=out)
        if self.adaptive:
            period = self.period_s
            self.weights += period * weight_rates
            estimate = self.leakage_estimate + period * self.gains.leakage_learning_rate * s
            np.clip(estimate, -self.terms.leakage_bound, self.terms.leakage_bound, out=self.leakage_estimate)
            self.disturbance_estimate[...] = d_hat
            g = self.gains
            if g.input_gain_learning_rate > 0.0:
                factor = self.input_gain_factor + period * g.input_gain_learning_rate * s * modelled_gain * out
                np.clip(factor, g.min_input_gain_factor, g.max_input_gain_factor, out=self.input_gain_factor)


class PidLanes(LaneController):
    """model.controllers.Pid on one controller's lanes (velocity or backward-difference derivative)."""

    def __init__(self, gains: PidParameters, models: list[PlantParameters], period_s: float, use_observer: bool):
        self.gains, self.period_s, self.use_observer = gains, period_s, use_observer
        self.saturation_V = model_array(models, 'valve_saturation_V')
        s = len(models)
        self.integral = np.zeros(s)
        self.previous_error = np.full(s, np.nan)      # NaN: no valid sample yet (rate 0 on the first)
        self._first_pending = True
        self.leakage_estimate = self.disturbance_estimate = np.zeros(s)

    def state_arrays(self) -> list[np.ndarray]:
        return [self.integral, self.previous_error]

    def states_restored(self) -> None:
        self._first_pending = True   # a restored lane may still wait for its first sample

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        position = selected if self.use_observer else measured_angle
        error = reference[0] - position
        self.integral += self.period_s * error
        if self.gains.derivative_source == 'velocity':
            rate = reference[1] - velocity
        else:
            rate = (error - self.previous_error) / self.period_s
            if self._first_pending:
                first = np.isnan(self.previous_error)
                rate = np.where(first, 0.0, rate)
                self._first_pending = bool(np.isnan(error[first]).any())
        self.previous_error[...] = error
        g = self.gains
        u = g.proportional_gain_V_rad * error + g.integral_gain_V_rad_s * self.integral \
            + g.derivative_gain_V_s_rad * rate
        np.clip(u, -self.saturation_V, self.saturation_V, out=out)


class FlowFtcLanes(LaneController):
    """model.controllers.FlowFtc on one controller's lanes (the NUIO angle, trapezoid-corrected)."""

    reads_angle_channel = False  # as FlowFtc

    def __init__(self, gains, models: list[PlantParameters], period_s: float):
        self.gains, self.period_s = gains, period_s
        s = len(models)
        self.terms = FlowLawTerms.of(lambda name: model_array(models, name))
        self.area = self.terms.area
        self.position_error_integral = np.zeros(s)     # int(e) dt [rad s]
        self.first_velocity_rad_s = np.full(s, np.nan)   # q_dot_0: the first valid sample's
        self._first_pending = True
        self.missed_motion_rad = np.zeros(s)
        self.last_chambers = np.full((4, s), np.nan)     # P1, P2 [Pa], V1, V2 [m^3] of the last valid sample
        self.leakage_estimate = self.disturbance_estimate = np.zeros(s)

    def state_arrays(self) -> list[np.ndarray]:
        return [self.position_error_integral, self.first_velocity_rad_s, self.last_chambers]

    def states_restored(self) -> None:
        self._first_pending = True   # a restored lane may still wait for its first sample

    def missed_samples(self, applied_command_V, missed) -> None:
        """FlowFtc.missed_sample on the lanes in ``missed`` (those with a last valid sample)."""
        lanes = missed & np.isfinite(self.last_chambers[0])
        self.missed_motion_rad[lanes] += self.flow_motion_rad(applied_command_V)[lanes]

    def flow_motion_rad(self, applied_command_V) -> np.ndarray:
        """FlowFtc.flow_motion_rad: the motion over one period by the flow law at the last sample."""
        return flow_law_motion_rad(self.terms, self.period_s, applied_command_V, *self.last_chambers)

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        if self._first_pending:
            first = self.first_velocity_rad_s
            np.copyto(first, velocity, where=np.isnan(first))
            self._first_pending = bool(np.isnan(first).any())
        angle = estimated + 0.5 * self.period_s * (velocity - self.first_velocity_rad_s) + self.missed_motion_rad
        self.command_for(angle, p1, p2, reference, out)

    def command_for(self, angle, p1, p2, reference, out, flow_scale=1.0) -> None:
        """FlowFtc.command_for on the lanes: u [V] into ``out``."""
        u, error, v1, v2 = flow_law_command(self.terms, self.gains, angle, p1, p2, reference,
                                            self.position_error_integral, flow_scale)
        self.last_chambers[...] = (p1, p2, v1, v2)
        limit = self.terms.limit
        inside = (-limit < u) & (u < limit)
        self.position_error_integral += np.where(inside, self.period_s * error, 0.0)
        out[...] = np.where(inside, u, np.minimum(np.maximum(u, -limit), limit))


class IsolatingFtcLanes(FlowFtcLanes):
    """model.controllers.IsolatingFtc on one controller's lanes: the same IsolatingEstimator on arrays."""

    reads_velocity_channel = False   # as IsolatingFtc
    reads_fdi_estimate = False

    def __init__(self, gains, isolation, models: list[PlantParameters], period_s: float):
        super().__init__(gains, models, period_s)
        s = len(models)
        self.isolator = IsolatingEstimator(isolation, period_s, s)
        self.beta_area = model_array(models, 'bulk_modulus_Pa') * self.area
        self.previous_load = np.full((2, s), np.nan)     # P1 - P2 [Pa], 1/V1 + 1/V2 [1/m^3] of the last valid sample
        self.valve_motion_rad = np.full(s, np.nan)
        self._step = 0                                    # the sample index: t = k T, as the plant's clock

    def state_arrays(self) -> list[np.ndarray]:
        return [self.position_error_integral, self.last_chambers, self.previous_load, self.valve_motion_rad,
                *self.isolator.state_arrays()]

    def compute(self, measured_angle, velocity, p1, p2, selected, estimated, reference, out) -> None:
        t = self._step * self.period_s
        self._step += 1
        load = p1 - p2
        previous, inverse_volumes = self.previous_load
        compression = (previous - load) / (self.beta_area * inverse_volumes)
        angle = self.isolator.update(t, measured_angle, velocity, self.valve_motion_rad, compression)
        known = np.isfinite(angle)
        self.command_for(np.where(known, angle, reference[0]), p1, p2, reference, out, self.isolator.flow_scale)
        np.copyto(out, 0.0, where=~known)
        _, _, v1, v2 = self.last_chambers
        self.previous_load[0] = load
        self.previous_load[1] = 1.0 / v1 + 1.0 / v2

    def missed_samples(self, applied_command_V, missed) -> None:
        lanes = missed & np.isfinite(self.last_chambers[0])
        self.isolator.missed(self.flow_motion_rad(applied_command_V), lanes)

    def applied(self, applied_command_V, input_valid) -> None:
        """IsolatingFtc.applied on the lanes (lanes without a valid sample yet keep NaN)."""
        motion = np.where(input_valid, self.flow_motion_rad(applied_command_V), 0.0)
        self.valve_motion_rad = np.where(np.isfinite(self.last_chambers[0]), motion, self.valve_motion_rad)

    @property
    def sensor_isolation(self) -> np.ndarray:
        return self.isolator.isolation


def _backstepping(adaptive: bool):
    return lambda config, models, period: BacksteppingLanes(config.backstepping, models, period, adaptive)


def _pid(use_observer: bool):
    return lambda config, models, period: PidLanes(config.pid, models, period, use_observer)


#: Lanes of each controller_type: factory(ControllerConfig, models per scenario, period_s).  A new
#: controller is an entry in model.controllers.CONTROLLER_FACTORIES and one here (a class with
#: ``compute`` / ``state_arrays``).
_LANE_FACTORIES: dict[str, Callable[[ControllerConfig, list, float], object]] = {
    'abtsmc': _backstepping(True),
    'tsmc': _backstepping(False),
    'pidc': _pid(True),
    'pid': _pid(False),
    'flow_ftc': lambda config, models, period: FlowFtcLanes(config.flow_ftc, models, period),
    'isolating_ftc': lambda config, models, period: IsolatingFtcLanes(config.flow_ftc, config.isolation, models,
                                                                      period),
}
#: In the order of model.controllers.CONTROLLER_TYPES, the one table (a type without lanes fails at import).
LANE_CONTROLLERS = {kind: _LANE_FACTORIES[kind] for kind in CONTROLLER_TYPES}


# --------------------------------------------------------------------------- the loop

#: Per-lane results of a run (arrays (S, C) in the caller's scenario order), units in names.
RESULT_FIELDS = ('l2_error_deg', 'iae_deg_s', 'max_abs_error_deg', 'max_abs_command_V', 'detection_time_s',
                 'false_alarms_before_onset', 'fault_estimate_rmse_deg', 'max_angle_rad', 'min_angle_rad', 'finite',
                 'isolation_alarms', 'isolation_first_alarm_s', 'isolation_first', 'isolation_first_s')
#: Those of the isolating estimator (model.isolation): 0 / NaN on a controller without one.
ISOLATION_RESULTS = {'isolation_alarms': ('alarms', 0), 'isolation_first_alarm_s': ('first_alarm_s', math.nan),
                     'isolation_first': ('first_isolation', 0), 'isolation_first_s': ('first_isolation_s', math.nan)}


@dataclass
class LaneResults:
    controllers: tuple
    scenario_indices: np.ndarray           # (S,) SweepScenario.index, caller's order
    samples: int
    sample_period_s: float
    metrics: dict                          # RESULT_FIELDS -> (S, C) arrays
    true_fault_crossing_s: np.ndarray      # (S, C) first t with |true sensor fault| >= chi (nan if never)
    trace: dict | None                     # TRACE_FIELDS -> (steps, S, C) arrays, if recorded


def _group_order(scenarios: list[SweepScenario]) -> tuple[np.ndarray, int, int, int]:
    """Scenario order [leakage only, leakage + disturbance, disturbance only, neither]."""
    keys = [(0 if sc.scenario.leakage is not None and sc.scenario.disturbance is None else
             1 if sc.scenario.leakage is not None else 2 if sc.scenario.disturbance is not None else 3)
            for sc in scenarios]
    order = np.argsort(np.array(keys, dtype=int), kind='stable')
    counts = [keys.count(k) for k in range(3)]
    return order, counts[0], counts[1], counts[2]


def run_lanes(scenarios: list[SweepScenario], controllers: tuple, base: RigConfig, design: NuioDesign,
              record: bool = False, progress: Callable[[int, int], None] | None = None,
              progress_every: int = 0, record_every: int = 1) -> LaneResults:
    """Run every scenario with every controller, vectorised; metrics as model.metrics defines them.

    ``progress(done_steps, total_steps)`` is called every ``progress_every`` steps (0: never).
    ``record``: the trace of every ``record_every``-th step (a 600 s run needs no 600 000 rows).
    """
    from .plugin_lanes import PluginFdiLanes, PluginFdiOutputs, plugin_lane_factory

    factories = [LANE_CONTROLLERS[c] if c in LANE_CONTROLLERS else plugin_lane_factory(c) for c in controllers]
    period = base.control_period_s
    order, n_leak_only, n_both, n_dist_only = _group_order(scenarios)
    ordered = [scenarios[i] for i in order]
    s_count, c_count = len(ordered), len(controllers)
    n = s_count * c_count
    durations = {sc.scenario.duration_s for sc in ordered}
    if len(durations) != 1:
        raise ValueError(f'all scenarios of one run need the same duration, got {sorted(durations)}')
    steps = round(durations.pop() / period)
    leak_scen = slice(0, n_leak_only + n_both)
    dist_scen = slice(n_leak_only, n_leak_only + n_both + n_dist_only)
    plant = LanePlant(base.plant, period, n, slice(leak_scen.start * c_count, leak_scen.stop * c_count),
                      slice(dist_scen.start * c_count, dist_scen.stop * c_count))
    injector = LaneInjector(ordered, period, c_count)
    faults = injector.faults
    plugin_fdi = base.fdi_type != NUIO
    nuio = PluginFdiLanes(base, n) if plugin_fdi else LaneNuio(design, base.fdi, base.fdi_model, period, n)
    models = [sc.controller_model for sc in ordered]
    lane_controllers = [factory(base.controller, models, period) for factory in factories]
    guarding = np.array([controller.guards_itself for controller in lane_controllers])
    if guarding.any():
        fdi_outputs = PluginFdiOutputs(nuio, s_count, c_count, nuio.sensor_valid if plugin_fdi else None)
        for c, controller in enumerate(lane_controllers):
            if controller.guards_itself:
                controller.attach(fdi_outputs, c)
    # The lanes whose command the loop delays (those of the controllers that do not guard themselves).
    delayed = None if not guarding.any() else np.tile(~guarding, s_count)
    hold_steps = round(base.controller.invalid_input_hold_s / period)
    # Computation delay (model.controllers.SafeController): the command of sample k leaves at k + d.
    delay_steps = int(base.controller.computation_delay_steps)
    pending = np.zeros((delay_steps, n))
    reference = base.scenario.reference if not ordered else ordered[0].scenario.reference
    if any(sc.scenario.reference != reference for sc in ordered):
        raise ValueError('all scenarios of one run need the same reference')

    x = plant.state
    measured = np.empty((4, n))
    u = np.empty(n)
    u_sc = u.reshape(s_count, c_count)
    meas_sc = measured.reshape(4, s_count, c_count)
    sel_sc = nuio.selected.reshape(s_count, c_count)
    est_sc = nuio.x_hat[0].reshape(s_count, c_count)
    leak_ct_lanes = plant.leakage_coefficient.reshape(-1, c_count)
    dist_a_lanes = plant.disturbance_viscous_gain.reshape(-1, c_count)
    dist_b_lanes = plant.disturbance_coulomb.reshape(-1, c_count)
    leak_ct_scen = np.zeros(leak_scen.stop)
    # Per-scenario onsets on the lanes; online metric accumulators per lane.
    onsets = [sensor_fault_onset_s(sc.scenario) for sc in ordered]
    onset_lanes = np.repeat(np.array([math.inf if o is None else o for o in onsets]), c_count)
    has_onset = np.isfinite(onset_lanes)
    sum_e2, sum_abs_e = np.zeros(n), np.zeros(n)
    max_abs_e, max_abs_u = np.zeros(n), np.zeros(n)
    max_angle, min_angle = np.full(n, -np.inf), np.full(n, np.inf)
    error_deg, tmp = np.empty(n), np.empty(n)
    detection = np.full(n, np.nan)
    edges = np.zeros(n, dtype=np.int64)
    previous_pre_flag = np.zeros(n, dtype=bool)
    any_previous_pre_flag = False
    fs_err2 = np.zeros(n)
    after_count = np.zeros(n)
    crossing = np.full(n, np.nan)
    threshold = nuio.threshold_rad
    invalid_steps = np.zeros(n, dtype=np.int64)
    last_command = np.zeros(n)
    rows = -(-steps // record_every)
    trace = {name: np.empty((rows, n)) for name in TRACE_FIELDS} if record else None

    with np.errstate(over='ignore', invalid='ignore'):
        for k in range(steps):
            t = k * period
            if leak_scen.stop:
                faults.leakage_at(t, leak_ct_scen)
                leak_ct_lanes[...] = leak_ct_scen[:, None]
            if dist_scen.stop > dist_scen.start:
                a, b = faults.disturbance_at(t, dist_scen)
                dist_a_lanes[...] = a[:, None]
                dist_b_lanes[...] = b[:, None]
            fs_lanes = injector.step(k, t, x, measured)
            nuio.update(measured)
            ref = reference(t)
            valid = bool(np.isfinite(measured.sum()) and np.isfinite(nuio.selected.sum())
                         and np.isfinite(nuio.x_hat[0].sum()))
            if valid:
                for c, controller in enumerate(lane_controllers):
                    controller.compute(meas_sc[0, :, c], meas_sc[1, :, c], meas_sc[2, :, c], meas_sc[3, :, c],
                                       sel_sc[:, c], est_sc[:, c], ref, u_sc[:, c])
                np.copyto(last_command, u)
                invalid_steps[...] = 0
            else:
                good_sc = _guarded_compute(lane_controllers, measured, meas_sc, nuio, sel_sc, est_sc, ref, u, u_sc,
                                           invalid_steps, last_command, hold_steps)
            if delay_steps:
                slot = pending[k % delay_steps]
                np.copyto(tmp, slot)
                np.copyto(slot, u)
                if delayed is None:
                    np.copyto(u, tmp)
                else:
                    np.copyto(u, tmp, where=delayed)
            if not valid:  # controllers that account for the periods without a sample
                for c, controller in enumerate(lane_controllers):
                    controller.missed_samples(u_sc[:, c], ~good_sc[:, c])
            for c, controller in enumerate(lane_controllers):   # the command applied over the period
                controller.applied(u_sc[:, c], True if valid else good_sc[:, c])
            # Metrics of the true angle error at t_k (model.metrics.compute_metrics, online).
            np.subtract(x[0], ref[0], out=error_deg)
            error_deg /= DEG
            np.multiply(error_deg, error_deg, out=tmp)
            sum_e2 += tmp
            np.abs(error_deg, out=tmp)
            sum_abs_e += tmp
            np.maximum(max_abs_e, tmp, out=max_abs_e)
            np.abs(u, out=tmp)
            np.maximum(max_abs_u, tmp, out=max_abs_u)
            np.maximum(max_angle, x[0], out=max_angle)
            np.minimum(min_angle, x[0], out=min_angle)
            flag = nuio.detected
            after = onset_lanes <= t
            if flag.any():
                newly = flag & np.isnan(detection) & (after | ~has_onset)
                detection[newly] = t
                pre = flag & ~after
                edges += pre & ~previous_pre_flag
                previous_pre_flag[...] = pre
                any_previous_pre_flag = bool(pre.any())
            elif any_previous_pre_flag:
                previous_pre_flag[...] = False
                any_previous_pre_flag = False
            if after.any():
                np.subtract(nuio.x_hat[3], fs_lanes, out=tmp)
                tmp /= DEG
                tmp *= tmp
                tmp *= after
                fs_err2 += tmp
                after_count += after
                crossed = np.isnan(crossing) & (np.abs(fs_lanes) >= threshold)
                crossing[crossed] = t
            if record and k % record_every == 0:
                _record(trace, k // record_every, t, x, ref, measured, u, nuio, fs_lanes, plant, leak_scen,
                        dist_scen, c_count, lane_controllers, s_count)
            plant.advance(u)
            if progress is not None and progress_every and (k + 1) % progress_every == 0:
                progress(k + 1, steps)

    finite = np.isfinite(x).all(axis=0) & np.isfinite(sum_e2)
    metrics = {
        'l2_error_deg': np.sqrt(sum_e2 / steps),
        'iae_deg_s': sum_abs_e * period,
        'max_abs_error_deg': max_abs_e,
        'max_abs_command_V': max_abs_u,
        'detection_time_s': detection,
        # model.metrics: edges before the onset; without a sensor fault, 1 if the flag was ever set.
        'false_alarms_before_onset': np.where(has_onset, edges, np.isfinite(detection).astype(np.int64)),
        'fault_estimate_rmse_deg': np.where(has_onset & (after_count > 0),
                                            np.sqrt(fs_err2 / np.maximum(after_count, 1)), np.nan),
        'max_angle_rad': max_angle,
        'min_angle_rad': min_angle,
        'finite': finite,
    }
    for name, (attribute, none) in ISOLATION_RESULTS.items():
        values = np.full((s_count, c_count), none, dtype=float)
        for c, controller in enumerate(lane_controllers):
            if controller.isolator is not None:
                values[:, c] = getattr(controller.isolator, attribute)
        metrics[name] = values.reshape(-1)
    inverse = np.argsort(order)
    metrics = {name: value.reshape(s_count, c_count)[inverse] for name, value in metrics.items()}
    if trace is not None:
        trace = {name: value.reshape(rows, s_count, c_count)[:, inverse] for name, value in trace.items()}
    return LaneResults(controllers=tuple(controllers), scenario_indices=np.array([sc.index for sc in scenarios]),
                       samples=steps, sample_period_s=period, metrics=metrics,
                       true_fault_crossing_s=crossing.reshape(s_count, c_count)[inverse], trace=trace)


def _guarded_compute(lane_controllers, measured, meas_sc, nuio, sel_sc, est_sc, ref, u, u_sc, invalid_steps,
                     last_command, hold_steps) -> np.ndarray:
    """model.controllers.SafeController on lanes with a NaN/inf input: inner states kept, the
    last good command held for ``hold_steps`` periods, then 0 V."""
    # The inputs each controller reads (SafeController): flow_ftc reads neither angle reading,
    # isolating_ftc only the pressures.
    pressures = np.isfinite(measured[2:4]).all(axis=0)
    angle = np.isfinite(measured[0]) & np.isfinite(nuio.selected)
    velocity, estimate = np.isfinite(measured[1]), np.isfinite(nuio.x_hat[0])
    good_sc = np.empty(u_sc.shape, dtype=bool)
    for c, controller in enumerate(lane_controllers):
        if controller.guards_itself:
            good_sc[:, c] = True
            continue
        good = pressures.copy()
        for reads, channel in ((controller.reads_angle_channel, angle), (controller.reads_velocity_channel, velocity),
                               (controller.reads_fdi_estimate, estimate)):
            if reads:
                good &= channel
        good_sc[:, c] = good.reshape(u_sc.shape)[:, c]
    good = good_sc.reshape(-1)
    for c, controller in enumerate(lane_controllers):
        if controller.guards_itself:
            controller.compute(meas_sc[0, :, c], meas_sc[1, :, c], meas_sc[2, :, c], meas_sc[3, :, c],
                               sel_sc[:, c], est_sc[:, c], ref, u_sc[:, c])
            continue
        saved = [a.copy() for a in controller.state_arrays()]
        controller.compute(meas_sc[0, :, c], meas_sc[1, :, c], meas_sc[2, :, c], meas_sc[3, :, c],
                           sel_sc[:, c], est_sc[:, c], ref, u_sc[:, c])
        bad = ~good_sc[:, c]
        for now, before in zip(controller.state_arrays(), saved):
            now[..., bad] = before[..., bad]
        if bad.any():
            controller.states_restored()
    invalid_steps[good] = 0
    invalid_steps[~good] += 1
    np.copyto(last_command, u, where=good)
    held = np.where(invalid_steps <= hold_steps, last_command, 0.0)
    np.copyto(u, held, where=~good)
    return good_sc


def _record(trace, k, t, x, ref, measured, u, nuio, fs, plant, leak_scen, dist_scen, c_count, lane_controllers,
            s_count) -> None:
    n = x.shape[1]
    row = {name: trace[name][k] for name in TRACE_FIELDS}
    row['time_s'][...] = t
    row['true_angle_rad'][...] = x[0]
    row['true_velocity_rad_s'][...] = x[1]
    row['chamber_1_pressure_Pa'][...] = x[2]
    row['chamber_2_pressure_Pa'][...] = x[3]
    row['reference_rad'][...] = ref[0]
    row['measured_angle_rad'][...] = measured[0]
    row['command_V'][...] = u
    row['fault_flag'][...] = nuio.detected
    row['estimated_angle_rad'][...] = nuio.x_hat[0]
    row['fault_estimate_rad'][...] = nuio.x_hat[3]
    row['true_sensor_fault_rad'][...] = fs
    ct = np.zeros(n)
    ct[plant.leakage_lanes] = plant.leakage_coefficient
    row['leakage_coefficient'][...] = ct
    dist = np.zeros(n)
    w = x[1][plant.disturbance_lanes]
    dist[plant.disturbance_lanes] = plant.disturbance_viscous_gain * w + plant.disturbance_coulomb * np.sign(w)
    row['true_disturbance_rad_s2'][...] = dist
    d_hat = row['disturbance_estimate_rad_s2'].reshape(s_count, c_count)
    f_a = row['leakage_estimate_rad_s3'].reshape(s_count, c_count)
    isolation = row['sensor_isolation'].reshape(s_count, c_count)
    for c, controller in enumerate(lane_controllers):
        d_hat[:, c] = controller.disturbance_estimate
        f_a[:, c] = controller.leakage_estimate
        isolation[:, c] = controller.sensor_isolation
