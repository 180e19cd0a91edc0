"""Angle estimation from three sources with sensor-fault detection and isolation (issue 15).

The rig measures the vane angle twice over, plus once analytically:
  - the encoder y1 (absolute, white noise sigma_p, no drift while healthy);
  - the velocity sensor y2, integrated (trapezoid): precise over short times, a random
    walk over long ones, and a bias b makes it drift by b t;
  - the flow law: the motion the valve makes with the command applied over the period
    and the measured chamber pressures (FlowFtc.flow_motion_rad, the inverse of the law
    flow_ftc commands with) plus the oil compressed by the load-pressure change.  Its
    scale carries the model's k_t error (+-20 %), so it is calibrated online against the
    velocity sensor (recursive least squares with forgetting, frozen whenever a fault is
    suspected): a referee, not a source precise enough to steer by for long.

Healthy: a complementary filter q_fused (velocity integration, corrected by the encoder
with gain K; K = T sigma_v / sigma_p balances the two noises).  A second one, q_flow,
integrates the calibrated flow law and is corrected by the encoder (gain K_f): the
estimate for a faulty velocity sensor, untouched by it.

Detection: a two-sided CUSUM on the fused filter's innovation nu = y1 - q_fused^- in units
of sigma_p (reference kappa, threshold h): an encoder fault or a velocity fault both make
the encoder and the integrated velocity disagree.  Nothing else enters, so no model error
(k_t, leakage, disturbance) can raise an alarm; the false-alarm rate is the CUSUM's on
white noise (average run length ~1e9 samples at h = 12, kappa = 1).  Each side keeps,
since the last time it was zero (the run's start: the onset estimate, "since when"),
the flow filter's angle then (the anchor: it reads no velocity, and an encoder fault has
barely begun) and the integrated velocity and flow motion after it.

Isolation (the GLR choice between two hypotheses, with the flow law as referee): after an
alarm, the encoder's departure from the anchored flow track |y1 - (anchor + I_flow)| is
compared with the velocity track's |I_vel - I_flow|; the larger one, once it exceeds the
other by ``isolation_margin`` standard deviations of the referee (encoder noise, the flow
law's relative uncertainty times the motion, its absolute uncertainty rate times the
time), names the faulty sensor.  A noise burst on the velocity sensor integrates to a random
walk, which grows as sqrt(t) and can stay inside that margin (which grows as t), so the
velocity sensor is also tested on its own noise model: an exponential mean (memory
``velocity_noise_time_s``) of its second difference squared, (v_k - 2 v_k-1 + v_k-2)^2, is
6 sigma_v^2 on white noise (the true velocity adds its own curvature, mostly at the reversals:
up to ~14 times that on the sweep's healthy velocity readings with the 0.5 s memory); beyond
``velocity_noise_ratio`` times it the velocity sensor is the faulty one, and this decides
first (the encoder reading that raised the alarm can be a 3-sigma one, and one reading is
all the encoder test needs).  Until then ('detected') the angle is the anchored flow track.
No decision within ``isolation_timeout_s``: the alarm is dropped and the filters restart
from the current estimate.

After isolation: encoder faulty -> the angle is the dead reckoning (the fused filter's angle
at the run's start, the lowest-variance angle the healthy encoder left, plus the integrated
velocity since; the flow law in periods without a velocity reading), blended with the flow
track from the same anchor: the velocity integral is a random walk (variance sigma_v^2 T t
after t), the calibrated flow law's integrated error stays bounded (sigma_f: its rate error
follows the motion, which is periodic, with the k_t error calibrated away), so the flow track
gets the weight w = var_walk / (var_walk + sigma_f^2), the minimum-variance combination of two
independent estimates.  A fault that does not clear (eq 7: f_s tends to a constant, but its
increments carry zeta's sine, ~1 deg/s, so the encoder is of no use even as a relative
sensor) otherwise leaves the angle on the random walk until the end.  A flow law with a
persistent error (a leakage fault: case 3's q_L moves the flow track by ~0.1 deg) shows as a
departure of the flow track from the velocity integral beyond ``flow_track_gate_sigmas``
stds of their difference; from then to the encoder's return only the dead reckoning counts.
Velocity faulty -> q_flow.  Switching is bumpless: the jump between the old and the new
estimate goes into an offset that decays with ``switch_time_constant_s``.  Return: the
encoder is trusted again once |y1 - angle| stays inside its band (``return_band_sigmas``
times the encoder noise and the dead reckoning's random walk since the onset) for
``return_hold_s``; the velocity sensor once its integral and q_flow move together (inside
the band of their noises) for ``return_hold_s``.  Then both filters restart from the
current estimate and the CUSUM from zero.

A channel that reads NaN is missing, not tested: the encoder is then skipped (prediction
only), the velocity replaced by the calibrated flow law for that period; the isolation
output names it while it is missing.  Not tolerated: two sensors failing at once (the
referee can then only say that something is wrong), and a velocity fault while the
encoder is isolated (or the other way round): the remaining source is trusted.

One class serves the in-process controller (state as Python floats, ``FLOAT_OPS``) and the
sweep's lanes (numpy arrays over lanes, ``ARRAY_OPS``): the same IEEE operations in the same
order on the same inputs give the same bits, and the scalar path stays cheap.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .parameters import DEG, info, validate

#: Isolation codes (published on /ehra/fdi/isolation, see ehra_ros.ros.contract).
HEALTHY, DETECTED, POSITION_FAULTY, VELOCITY_FAULTY = 0, 1, 2, 3
#: Controller types with this estimator.
ISOLATING_CONTROLLERS = ('isolating_ftc',)
ISOLATION_NAMES = {HEALTHY: 'none', DETECTED: 'detected, not isolated', POSITION_FAULTY: 'position sensor',
                   VELOCITY_FAULTY: 'velocity sensor'}


@dataclass(frozen=True)
class IsolationParameters:
    """Noise model and tests of the isolating estimator (model.isolation)."""

    position_noise_std_deg: float = info(0.01, 'sigma_p: std of the encoder noise the tests assume (the '
                                         'sensor_noise default) [deg]', 0.0, 10.0, exclusive_minimum=True)
    velocity_noise_std_deg_s: float = info(0.1, 'sigma_v: std of the velocity-sensor noise the tests assume '
                                           '[deg/s]', 0.0, 100.0, exclusive_minimum=True)
    cusum_reference_sigmas: float = info(1.0, 'kappa: CUSUM reference (drift per sample) [sigma_p]', 0.0, 10.0,
                                         exclusive_minimum=True)
    cusum_threshold_sigmas: float = info(12.0, 'h: CUSUM alarm threshold [sigma_p]', 0.0, 1000.0,
                                         exclusive_minimum=True)
    flow_gain: float = info(0.02, 'K_f: encoder correction gain of the flow-law filter per sample', 0.0, 1.0,
                            exclusive_minimum=True)
    flow_uncertainty_fraction: float = info(0.005, 'relative uncertainty of the calibrated flow law (isolation '
                                            'referee)', 0.0, 1.0)
    flow_uncertainty_rate_deg_s: float = info(0.03, 'absolute uncertainty rate of the flow law (leakage, '
                                              'compression) [deg/s]', 0.0, 100.0)
    isolation_margin_sigmas: float = info(3.0, 'how far one sensor must be further from the referee than the '
                                          'other to be isolated [std]', 0.0, 100.0, exclusive_minimum=True)
    isolation_timeout_s: float = info(2.0, 'an alarm not isolated within this is dropped [s]', 0.0, 60.0,
                                      exclusive_minimum=True)
    return_hold_s: float = info(1.0, 'a faulty sensor is trusted again after agreeing this long [s]', 0.0, 600.0,
                                exclusive_minimum=True)
    return_band_sigmas: float = info(5.0, 'agreement band of the return test [std]', 0.0, 100.0,
                                     exclusive_minimum=True)
    switch_time_constant_s: float = info(0.05, 'bumpless switching: the jump decays with this [s]', 0.0, 10.0,
                                         exclusive_minimum=True)
    calibration_time_s: float = info(2.0, 'memory of the flow-law calibration (RLS forgetting) [s]', 0.0, 1000.0,
                                     exclusive_minimum=True)
    flow_track_error_std_deg: float = info(0.015, 'sigma_f: std of the calibrated flow law\'s integrated motion '
                                           'error, assumed bounded (encoder isolated: weighs it against the '
                                           'velocity random walk) [deg]', 0.0, 10.0, exclusive_minimum=True)
    flow_track_gate_sigmas: float = info(4.0, 'encoder isolated: the flow law is dropped once it departs from '
                                         'the velocity integral by this many stds of their difference [std]',
                                         0.0, 100.0, exclusive_minimum=True)
    velocity_noise_ratio: float = info(50.0, 'after an alarm the velocity sensor is isolated as noisy once the mean '
                                       'square of its second difference exceeds this many times that of its '
                                       'assumed noise, 6 sigma_v^2 [-]', 1.0, 1e6, exclusive_minimum=True)
    velocity_noise_time_s: float = info(0.5, 'memory of that mean square (exponential) [s]', 0.0, 10.0,
                                        exclusive_minimum=True)

    def __post_init__(self):
        validate(self)


class _FloatOps:
    """Elementwise helpers on Python floats and bools (one lane)."""

    @staticmethod
    def where(condition, a, b):
        return a if condition else b

    isfinite = staticmethod(math.isfinite)
    sqrt = staticmethod(math.sqrt)
    abs = staticmethod(abs)

    @staticmethod
    def any(condition) -> bool:
        return bool(condition)

    @staticmethod
    def full(value, lanes):
        return value

    @staticmethod
    def logical_not(condition):
        return not condition

    @staticmethod
    def copy(value):
        return value


class _ArrayOps:
    """The same helpers on numpy arrays over lanes."""

    where = staticmethod(np.where)
    isfinite = staticmethod(np.isfinite)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    logical_not = staticmethod(np.logical_not)
    copy = staticmethod(np.array)

    @staticmethod
    def any(condition) -> bool:
        return bool(np.any(condition))

    @staticmethod
    def full(value, lanes):
        dtype = bool if isinstance(value, bool) else np.int64 if isinstance(value, int) else float
        return np.full(lanes, value, dtype=dtype)


FLOAT_OPS, ARRAY_OPS = _FloatOps(), _ArrayOps()

#: The estimator's state (every attribute the sweep saves and restores on invalid lanes) and its start value.
_STATE = {'started': False, 'fused': 0.0, 'flow_filter': 0.0, 'dead_reckoned': 0.0, 'flow_track': 0.0, 'previous_velocity': math.nan,
          'previous_velocity_2': math.nan, 'velocity_roughness': 0.0,
          'mode': HEALTHY, 'cusum_upper': 0.0, 'cusum_lower': 0.0, 'anchor_upper': 0.0, 'anchor_lower': 0.0,
          'fused_anchor_upper': 0.0, 'fused_anchor_lower': 0.0, 'suspect_fused_anchor': 0.0,
          'velocity_upper': 0.0, 'velocity_lower': 0.0, 'flow_upper': 0.0, 'flow_lower': 0.0,
          'start_upper_s': 0.0, 'start_lower_s': 0.0, 'suspect_anchor': 0.0, 'suspect_velocity': 0.0,
          'suspect_flow': 0.0, 'since_s': math.nan, 'alarm_s': math.nan, 'return_start_s': 0.0,
          'return_anchor': 0.0, 'flow_reckoned': 0.0, 'fusing': False, 'fusion_weight': 0.0, 'velocity_track': 0.0, 'settle_steps': 0, 'flow_scale': 1.0, 'flow_scale_variance': 1.0,
          'offset': 0.0, 'estimate': math.nan, 'isolation': HEALTHY, 'alarms': 0, 'first_alarm_s': math.nan,
          'first_isolation': HEALTHY, 'first_isolation_s': math.nan}


class IsolatingEstimator:
    """The estimator on one lane (``lanes`` None: floats) or on ``lanes`` lanes (numpy arrays);
    ``update`` once per valid sample, ``missed`` once per period without one (module doc)."""

    def __init__(self, params: IsolationParameters, period_s: float, lanes: int | None = None):
        p = self.params = params
        self.period_s = T = period_s
        self.ops = ops = FLOAT_OPS if lanes is None else ARRAY_OPS
        self.sigma_p = p.position_noise_std_deg * DEG
        self.sigma_v_step = p.velocity_noise_std_deg_s * DEG * T      # velocity integration noise per step [rad]
        self.encoder_gain = min(1.0, self.sigma_v_step / self.sigma_p)  # K = T sigma_v / sigma_p
        self.kappa, self.threshold = p.cusum_reference_sigmas, p.cusum_threshold_sigmas
        self.forgetting = 1.0 - T / p.calibration_time_s
        self.switch_decay = math.exp(-T / p.switch_time_constant_s)
        self.flow_rate_rad_s = p.flow_uncertainty_rate_deg_s * DEG
        self.sigma_f = p.flow_track_error_std_deg * DEG
        # Velocity noise test: the mean square of the second difference v_k - 2 v_k-1 + v_k-2, 6 sigma_v^2
        # on the assumed white noise (plus the true velocity's own curvature, module doc).
        self.roughness_gain = T / p.velocity_noise_time_s
        self.roughness_limit = p.velocity_noise_ratio * 6.0 * (p.velocity_noise_std_deg_s * DEG) ** 2
        # Band of the velocity return test: the flow filter's encoder noise and flow-error lag,
        # and the velocity random walk over the hold.
        hold_steps = p.return_hold_s / T
        # Samples until the encoder gain settles at K (1 / (n + 1) = K).
        self.settle_length = int(math.ceil(1.0 / self.encoder_gain))
        self.velocity_band_rad = p.return_band_sigmas * math.sqrt(
            self.sigma_p ** 2 * p.flow_gain + self.sigma_v_step ** 2 * hold_steps
            + (self.flow_rate_rad_s * T / p.flow_gain) ** 2)
        for name, value in _STATE.items():
            setattr(self, name, ops.full(value, lanes))

    def state_arrays(self) -> list:
        """Every state array (the sweep restores them on lanes whose input was invalid)."""
        return [getattr(self, name) for name in _STATE]

    def update(self, time_s: float, angle, velocity, valve_motion_rad, compression_rad):
        """One sample: encoder and velocity readings (NaN: missing), the model's valve motion over the
        last period and the motion the load-pressure change took up in the oil since the last sample
        [rad] (NaN: none yet); returns the angle estimate [rad] (also ``estimate``).  Only the valve
        part is calibrated: the compression term carries the pressure noise, which would bias it."""
        p, T, ops = self.params, self.period_s, self.ops
        where, isfinite, any_ = ops.where, ops.isfinite, ops.any
        t = time_s
        has_angle = isfinite(angle)
        pending = ops.logical_not(self.started) & has_angle
        if any_(pending):
            for name in ('fused', 'flow_filter', 'dead_reckoned', 'flow_reckoned', 'estimate', 'anchor_upper',
                         'anchor_lower', 'fused_anchor_upper', 'fused_anchor_lower'):
                setattr(self, name, where(pending, angle, getattr(self, name)))
            self.started = self.started | pending
        started = self.started
        has_velocity = isfinite(velocity) & isfinite(self.previous_velocity)
        has_flow = isfinite(valve_motion_rad) & isfinite(compression_rad)
        velocity_motion = T * (0.5 * (velocity + self.previous_velocity))
        flow_motion = self.flow_scale * valve_motion_rad + compression_rad
        # A period without a velocity (or flow) reading moves by the other source.
        motion_v = where(has_velocity, velocity_motion, where(has_flow, flow_motion, 0.0))
        motion_f = where(has_flow, flow_motion, motion_v)
        # The velocity sensor's own noise level (every lane with three consecutive velocity readings; an
        # overflowing one is left to the departure tests).
        curvature = velocity - 2.0 * self.previous_velocity + self.previous_velocity_2
        roughness = self.velocity_roughness + self.roughness_gain * (curvature * curvature - self.velocity_roughness)
        self.velocity_roughness = where(has_velocity & isfinite(self.previous_velocity_2) & isfinite(roughness),
                                        roughness, self.velocity_roughness)
        mode = self.mode
        healthy = mode == HEALTHY

        # Calibration of the flow law against the velocity sensor (RLS, one parameter), while
        # neither CUSUM side is half-way to an alarm.
        half = 0.5 * self.threshold
        calibrate = healthy & has_velocity & has_flow & (self.cusum_upper < half) & (self.cusum_lower < half) & started
        if any_(calibrate):
            x = where(calibrate, valve_motion_rad / T, 0.0)
            y = where(calibrate, (velocity_motion - compression_rad) / T, 0.0)
            px = self.flow_scale_variance * x
            gain = px / (self.forgetting + x * px)
            self.flow_scale = where(calibrate, self.flow_scale + gain * (y - self.flow_scale * x), self.flow_scale)
            self.flow_scale_variance = where(calibrate, (self.flow_scale_variance - gain * px) / self.forgetting,
                                             self.flow_scale_variance)

        # Filters.  After a (re)start the encoder gains follow a Kalman filter's from a diffuse prior,
        # 1 / (n + 1) (the mean of the readings so far), until they reach their steady values.
        settling = 1.0 / (self.settle_steps + 1.0)
        encoder_gain = where(settling > self.encoder_gain, settling, self.encoder_gain)
        flow_gain = where(settling > p.flow_gain, settling, p.flow_gain)
        fused_prior = self.fused + motion_v
        innovation = angle - fused_prior
        self.fused = where(started, where(has_angle, fused_prior + encoder_gain * innovation, fused_prior),
                           self.fused)
        flow_prior = self.flow_filter + motion_f
        self.flow_filter = where(started, where(has_angle, flow_prior + flow_gain * (angle - flow_prior),
                                                flow_prior), self.flow_filter)
        # The innovation's variance from a diffuse prior after n readings: sigma_p^2 (1 + 1/n); the
        # test uses it while the gains settle (n = 0: no test), so a fault right after a restart is seen.
        n = self.settle_steps
        innovation_scale = where(n >= self.settle_length, 1.0, ops.sqrt(n / (n + 1.0)))
        self.settle_steps = self.settle_steps + where(started & has_angle, 1, 0)
        self.dead_reckoned = self.dead_reckoned + where(started, motion_v, 0.0)
        self.flow_reckoned = self.flow_reckoned + where(started, motion_f, 0.0)
        self.flow_track = self.flow_track + where(started, motion_f, 0.0)
        self.velocity_track = self.velocity_track + where(has_velocity, velocity_motion, 0.0)
        suspect_before = mode == DETECTED
        self.suspect_velocity = self.suspect_velocity + where(suspect_before, motion_v, 0.0)
        self.suspect_flow = self.suspect_flow + where(suspect_before, motion_f, 0.0)
        # Encoder isolated: the weight of the flow law against the velocity integral, the variance of the
        # velocity random walk since the onset against the flow law's bounded error (before this
        # sample's mode changes, so a lane that stays has no jump).
        walk = self.sigma_v_step ** 2 * (t - self.since_s) / T
        walk = where(walk > 0.0, walk, 0.0)
        self.fusion_weight = where((mode == POSITION_FAULTY) & self.fusing, walk / (walk + self.sigma_f ** 2), 0.0)
        estimate_before = self._selected()    # the estimate before this sample's mode changes

        # Detection: two-sided CUSUM on the innovation (healthy lanes with an encoder reading).
        test = healthy & has_angle & started
        z = innovation / self.sigma_p * innovation_scale
        upper = self.cusum_upper + z - self.kappa
        lower = self.cusum_lower - z - self.kappa
        self.cusum_upper = where(test, where(upper > 0.0, upper, 0.0), self.cusum_upper)
        self.cusum_lower = where(test, where(lower > 0.0, lower, 0.0), self.cusum_lower)
        grow = healthy & started
        for side in ('upper', 'lower'):
            restart = test & (getattr(self, 'cusum_' + side) == 0.0)
            for name, motion in (('velocity_', motion_v), ('flow_', motion_f)):
                value = getattr(self, name + side)
                setattr(self, name + side, where(restart, 0.0, where(grow, value + motion, value)))
            setattr(self, 'anchor_' + side, where(restart, self.flow_filter, getattr(self, 'anchor_' + side)))
            setattr(self, 'fused_anchor_' + side, where(restart, self.fused, getattr(self, 'fused_anchor_' + side)))
            setattr(self, f'start_{side}_s', where(restart, t, getattr(self, f'start_{side}_s')))
        alarm = test & ((self.cusum_upper > self.threshold) | (self.cusum_lower > self.threshold))
        if any_(alarm):
            up = self.cusum_upper > self.threshold
            self.suspect_anchor = where(alarm, where(up, self.anchor_upper, self.anchor_lower), self.suspect_anchor)
            self.suspect_fused_anchor = where(alarm, where(up, self.fused_anchor_upper, self.fused_anchor_lower),
                                              self.suspect_fused_anchor)
            self.suspect_velocity = where(alarm, where(up, self.velocity_upper, self.velocity_lower),
                                          self.suspect_velocity)
            self.suspect_flow = where(alarm, where(up, self.flow_upper, self.flow_lower), self.suspect_flow)
            self.since_s = where(alarm, where(up, self.start_upper_s, self.start_lower_s), self.since_s)
            self.alarm_s = where(alarm, t, self.alarm_s)
            self.alarms = self.alarms + where(alarm, 1, 0)
            mode = where(alarm, DETECTED, mode)
            # The sample that raised the alarm is suspect: the switch continues from the prediction.
            estimate_before = where(alarm, fused_prior, estimate_before)

        # Isolation of the suspected lanes.
        suspect = mode == DETECTED
        if any_(suspect):
            referee = self.suspect_anchor + self.suspect_flow
            encoder_departure = where(has_angle, ops.abs(angle - referee), 0.0)
            velocity_departure = ops.abs(self.suspect_velocity - self.suspect_flow)
            elapsed = t - self.since_s
            spread = ops.sqrt(self.sigma_p ** 2 + (p.flow_uncertainty_fraction * self.suspect_flow) ** 2
                              + (self.flow_rate_rad_s * elapsed) ** 2)
            margin = p.isolation_margin_sigmas * spread
            # A velocity reading far noisier than its noise model is direct evidence against the velocity
            # sensor: it decides first (a noise burst's integral is a random walk, which can stay inside the
            # referee's margin, and a single encoder reading, the one that raised the alarm, can be a 3-sigma one).
            noisy = self.velocity_roughness > self.roughness_limit
            encoder_faulty = suspect & has_angle & ops.logical_not(noisy) & (
                encoder_departure - velocity_departure > margin)
            velocity_faulty = suspect & ops.logical_not(encoder_faulty) & (
                noisy | (velocity_departure - encoder_departure > margin))
            self.dead_reckoned = where(encoder_faulty, self.suspect_fused_anchor + self.suspect_velocity,
                                       self.dead_reckoned)
            self.flow_reckoned = where(encoder_faulty, self.suspect_fused_anchor + self.suspect_flow,
                                       self.flow_reckoned)
            self.fusing = where(encoder_faulty, True, self.fusing)
            mode = where(encoder_faulty, POSITION_FAULTY, where(velocity_faulty, VELOCITY_FAULTY, mode))
            isolated = encoder_faulty | velocity_faulty
            self.return_start_s = where(isolated, t, self.return_start_s)
            self.return_anchor = where(velocity_faulty, self.velocity_track - self.flow_filter, self.return_anchor)
            timeout = suspect & ops.logical_not(isolated) & (t - self.alarm_s > p.isolation_timeout_s)
            mode = self._recover(timeout, referee, mode)

        # Return tests of the isolated lanes.
        position_faulty = mode == POSITION_FAULTY
        if any_(position_faulty):
            walk = self.sigma_v_step ** 2 * (t - self.since_s) / T
            walk = where(walk > 0.0, walk, 0.0)
            # The gate: flow law and velocity integral share the anchor, so their difference is the
            # flow law's error less the random walk; beyond its band the flow law has a persistent
            # error (a leakage fault, a valve fault) and is dropped until the encoder returns.
            departure = ops.abs(self.flow_reckoned - self.dead_reckoned)
            drop = position_faulty & self.fusing & (departure > p.flow_track_gate_sigmas * ops.sqrt(
                walk + self.sigma_f ** 2))
            self.fusing = where(drop, False, self.fusing)
            self.fusion_weight = where(drop, 0.0, self.fusion_weight)
            band = p.return_band_sigmas * ops.sqrt(self.sigma_p ** 2 + walk)
            agree = has_angle & (ops.abs(angle - self.dead_reckoned) < band)
            self.return_start_s = where(position_faulty & ops.logical_not(agree), t, self.return_start_s)
            back = position_faulty & agree & (t - self.return_start_s >= p.return_hold_s)
            mode = self._recover(back, self.dead_reckoned, mode)
        velocity_faulty = mode == VELOCITY_FAULTY
        if any_(velocity_faulty):
            drift = self.velocity_track - self.flow_filter
            agree = has_velocity & (ops.abs(drift - self.return_anchor) < self.velocity_band_rad)
            restart = velocity_faulty & ops.logical_not(agree)
            self.return_start_s = where(restart, t, self.return_start_s)
            self.return_anchor = where(restart, drift, self.return_anchor)
            back = velocity_faulty & agree & (t - self.return_start_s >= p.return_hold_s)
            mode = self._recover(back, self.flow_filter, mode)
        self.mode = mode

        # Bumpless switching, then the published isolation (a missing channel is named).
        jump = where(started, estimate_before - self._selected(), 0.0)
        decayed = self.offset * self.switch_decay
        self.offset = where(isfinite(jump), decayed + jump, decayed)
        self.estimate = where(started, self._selected() + self.offset, math.nan)
        self.isolation = where(mode != HEALTHY, mode, where(has_angle, where(isfinite(velocity), HEALTHY,
                                                                            VELOCITY_FAULTY), POSITION_FAULTY))
        # Bookkeeping of the published output: its first alarm and first isolation.
        self.first_alarm_s = where((self.isolation != HEALTHY) & ops.logical_not(isfinite(self.first_alarm_s)), t,
                                   self.first_alarm_s)
        first = (self.first_isolation == HEALTHY) & (self.isolation >= POSITION_FAULTY)
        self.first_isolation = where(first, self.isolation, self.first_isolation)
        self.first_isolation_s = where(first, t, self.first_isolation_s)
        self.previous_velocity_2 = self.previous_velocity
        self.previous_velocity = ops.copy(velocity)   # the lanes' input is a reused buffer
        return self.estimate

    def _selected(self):
        """The estimate of each lane's mode (before the bumpless offset)."""
        mode, where = self.mode, self.ops.where
        weight = self.fusion_weight
        reckoned = where(weight > 0.0, self.dead_reckoned + weight * (self.flow_reckoned - self.dead_reckoned),
                         self.dead_reckoned)
        return where(mode == POSITION_FAULTY, reckoned,
                     where(mode == VELOCITY_FAULTY, self.flow_filter,
                           where(mode == DETECTED, self.suspect_anchor + self.suspect_flow, self.fused)))

    def _recover(self, lanes, angle, mode):
        """Back to healthy on ``lanes``: both filters restart from ``angle``, the CUSUM from zero;
        returns the new mode."""
        if not self.ops.any(lanes):
            return mode
        where = self.ops.where
        for name in ('fused', 'flow_filter', 'dead_reckoned', 'flow_reckoned', 'anchor_upper', 'anchor_lower',
                     'fused_anchor_upper', 'fused_anchor_lower'):
            setattr(self, name, where(lanes, angle, getattr(self, name)))
        self.fusing = where(lanes, False, self.fusing)
        self.fusion_weight = where(lanes, 0.0, self.fusion_weight)
        for name in ('cusum_upper', 'cusum_lower', 'velocity_upper', 'velocity_lower', 'flow_upper', 'flow_lower'):
            setattr(self, name, where(lanes, 0.0, getattr(self, name)))
        self.since_s = where(lanes, math.nan, self.since_s)
        self.alarm_s = where(lanes, math.nan, self.alarm_s)
        self.settle_steps = where(lanes, 0, self.settle_steps)
        # _selected() reads self.mode: set it now so the estimate after recovery is the restarted one.
        self.mode = where(lanes, HEALTHY, mode)
        return self.mode

    def missed(self, valve_motion_rad, lanes) -> None:
        """A period without a valid sample on ``lanes``: every track moves by the calibrated valve motion."""
        where = self.ops.where
        motion = where(lanes & self.ops.isfinite(valve_motion_rad), self.flow_scale * valve_motion_rad, 0.0)
        suspect = self.mode == DETECTED
        for name in ('fused', 'flow_filter', 'dead_reckoned', 'flow_reckoned', 'estimate', 'velocity_upper',
                     'velocity_lower', 'flow_upper', 'flow_lower'):
            setattr(self, name, getattr(self, name) + motion)
        self.suspect_flow = self.suspect_flow + where(suspect, motion, 0.0)
        self.suspect_velocity = self.suspect_velocity + where(suspect, motion, 0.0)
        self.previous_velocity = where(lanes, math.nan, self.previous_velocity)
        self.previous_velocity_2 = where(lanes, math.nan, self.previous_velocity_2)
        # The flow law bridged the gap: the filters re-settle on the encoder.
        self.settle_steps = where(lanes, 0, self.settle_steps)


# --------------------------------------------------------------------------- analysis

POSITION_SECTIONS = ('sensor_fault', 'position_stuck', 'position_drift', 'position_bias', 'position_noise_burst')
VELOCITY_SECTIONS = ('velocity_bias', 'velocity_scale', 'velocity_stuck', 'velocity_noise_burst', 'velocity_dropout')
#: After a fault's window the isolation may stay this long (the return test's hold and a margin) [s].
CLEARING_ALLOWANCE_S = 3.0


def expected_sensor(section: str, spec: dict) -> int | None:
    """The isolation a scenario fault section should get (None: not a fault of either sensor)."""
    if section in POSITION_SECTIONS:
        return POSITION_FAULTY
    if section in VELOCITY_SECTIONS:
        return VELOCITY_FAULTY
    if section == 'sensor_nan':
        return {'angle': POSITION_FAULTY, 'velocity': VELOCITY_FAULTY}.get(spec.get('channel'))
    return None


def isolation_report(time_s: np.ndarray, codes: np.ndarray, scenario: dict, duration_s: float | None = None) -> dict:
    """Per sensor fault of ``scenario`` (a scenario mapping, Scenario.to_dict()): its onset, the first
    alarm at or after it (detection latency), the first isolation in its window and whether it names
    the faulty sensor; and the false alarms: rises of the isolation output outside every sensor fault's
    window [onset, end + CLEARING_ALLOWANCE_S) (a fault without a duration lasts to the end)."""
    time_s = np.asarray(time_s, dtype=float)
    codes = np.asarray(codes).astype(int)
    end_of_run = float(time_s[-1]) if duration_s is None and len(time_s) else (duration_s or 0.0)
    faults, covered = [], np.zeros(len(time_s), dtype=bool)
    for section, spec in scenario.items():
        if not isinstance(spec, dict) or 'onset_s' not in spec:
            continue
        expected = expected_sensor(section, spec)
        if expected is None:
            continue
        onset = float(spec['onset_s'])
        end = onset + float(spec['duration_s']) if 'duration_s' in spec else end_of_run
        window = (time_s >= onset) & (time_s < end + CLEARING_ALLOWANCE_S)
        covered |= window
        alarmed = np.flatnonzero(window & (codes != HEALTHY))
        isolated = np.flatnonzero(window & ((codes == POSITION_FAULTY) | (codes == VELOCITY_FAULTY)))
        detected_s = float(time_s[alarmed[0]]) if len(alarmed) else None
        isolated_as = int(codes[isolated[0]]) if len(isolated) else None
        faults.append({'fault': section, 'expected': ISOLATION_NAMES[expected], 'onset_s': onset,
                       'detected_s': detected_s, 'latency_s': None if detected_s is None else detected_s - onset,
                       'isolated': None if isolated_as is None else ISOLATION_NAMES[isolated_as],
                       'isolated_s': float(time_s[isolated[0]]) if len(isolated) else None,
                       'correct': isolated_as == expected})
    raised = codes != HEALTHY
    rises = raised & ~np.concatenate(([False], raised[:-1]))
    return {'faults': faults, 'false_alarms': int(np.count_nonzero(rises & ~covered))}


def format_isolation_report(report: dict) -> str:
    """Lines of text: one per fault, then the false alarms."""
    lines = []
    for f in report['faults']:
        latency = 'never' if f['latency_s'] is None else f'{1e3 * f["latency_s"]:.1f} ms'
        lines.append(f'  {f["fault"]} (onset {f["onset_s"]:g} s, {f["expected"]}): detected after {latency}, '
                     f'isolated: {f["isolated"] or "no"}{"" if f["isolated_s"] is None else " at %.3f s" % f["isolated_s"]}'
                     f' -> {"right" if f["correct"] else "WRONG"}')
    lines.append(f'  false alarms (outside every sensor fault): {report["false_alarms"]}')
    return '\n'.join(lines)
