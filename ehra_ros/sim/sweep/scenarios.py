"""Reproducible random scenarios of the Monte Carlo sweep.

Scenario ``i`` of seed ``S`` is drawn from ``numpy.random.SeedSequence([S, i])`` alone, so it
does not depend on how many scenarios are drawn or how they are sharded.  Each part of a
scenario (fault class, sensor fault, leakage, disturbance, model mismatch) uses its own
child stream of that sequence, so adding a fault class to the draw changes the class choice
and nothing else.

Every ``SweepScenario`` is an ordinary model ``Scenario`` plus the controller's model of the
rig (``PlantParameters`` with J, B, beta_e, k_t, C0 mismatched), so
``SweepScenario.rig_config(controller, base)`` gives a ``RigConfig`` that the scalar
``sim.runner.run`` executes: the reference the vectorised runner is tested against.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ...model.config import RigConfig
from ...model.parameters import MISMATCHED_MODEL_FIELDS, PlantParameters, mistuned_model
from ...model.plant import check_step
from ...model.scenario import (FAULT_SECTIONS, PRESSURE_CHANNELS, SEED_MAX, DisturbanceSpec, LeakageSpec,
                               PositionBiasSpec, PositionDriftSpec, PositionNoiseBurstSpec, PositionStuckSpec,
                               PressureBiasSpec, Scenario, SensorDropoutSpec, SensorFaultSpec, SensorNoiseSpec,
                               SineReference, VELOCITY_FAULT_SECTIONS, VelocityBiasSpec, VelocityDropoutSpec,
                               VelocityNoiseBurstSpec, VelocityScaleSpec, VelocityStuckSpec)

#: The fault class of a scenario without any sensor fault.
NO_SENSOR_FAULT = 'none'

#: Scenario sections that are sensor-side faults (their onset starts the FDI bookkeeping).
SENSOR_FAULT_SECTIONS = ('sensor_fault', 'position_stuck', 'position_drift', 'position_bias',
                         'position_noise_burst', 'sensor_dropout', 'pressure_bias', 'sensor_nan',
                         *VELOCITY_FAULT_SECTIONS)
#: Classes that offset the position reading: the NUIO's f_s_hat is meant to flag these.
POSITION_FAULT_CLASSES = ('sensor_fault', 'position_stuck', 'position_drift', 'position_bias',
                          'position_noise_burst')


def sensor_fault_onset_s(scenario: Scenario) -> float | None:
    """The earliest onset [s] of the scenario's sensor-side faults (None: no sensor fault)."""
    onsets = [getattr(scenario, name).onset_s for name in SENSOR_FAULT_SECTIONS
              if getattr(scenario, name, None) is not None]
    return min(onsets) if onsets else None


@dataclass(frozen=True)
class SweepRanges:
    """What is drawn and from where (uniform draws; onsets as fractions of the duration)."""

    fault_free_probability: float = 0.15        # no fault of any kind (false-alarm rate)
    no_sensor_fault_probability: float = 0.2    # of the others: actuator faults only
    leakage_probability: float = 0.5
    disturbance_probability: float = 0.5
    sensor_fault_onset_fraction: tuple = (0.15, 0.6)
    zeta_offset_deg_s: tuple = (2.0, 20.0)      # |offset| of zeta; the sign is drawn too
    zeta_amplitude_deg_s: tuple = (0.0, 2.0)
    zeta_frequency_hz: tuple = (0.1, 1.0)
    sensor_fault_decay_rate_per_s: tuple = (0.2, 2.0)
    leakage_onset_fraction: tuple = (0.1, 0.8)
    #: Ct0 as a fraction of the ABTSMC projection law's leakage bound (max_leakage_coefficient).
    leakage_fraction_of_bound: tuple = (0.2, 1.0)
    leakage_growth_rate_per_s: tuple = (2.0, 20.0)
    disturbance_onset_fraction: tuple = (0.0, 0.5)
    disturbance_viscous_gain_per_s: tuple = (0.0, 10.0)
    disturbance_coulomb_rad_s2: tuple = (0.0, 3.0)
    #: each of MISMATCHED_MODEL_FIELDS is scaled by a factor uniform in [1 - m, 1 + m]
    model_mismatch_fraction: float = 0.2
    #: the sensor-fault classes other than eq 7 (onsets from sensor_fault_onset_fraction)
    window_fraction: tuple = (0.05, 0.4)        # window length of stuck, drift, bias, burst, pressure bias
    drift_rate_deg_s: tuple = (1.0, 20.0)       # |rate|, sign drawn
    bias_deg: tuple = (2.0, 20.0)               # |bias|, sign drawn
    burst_std_deg: tuple = (0.5, 5.0)
    dropout_fraction: tuple = (0.0005, 0.01)    # dropout length / run duration
    pressure_bias_MPa: tuple = (0.05, 1.0)      # |bias|, sign and chamber drawn
    velocity_bias_deg_s: tuple = (0.1, 2.0)     # |bias|, sign drawn
    velocity_scale_error_percent: tuple = (2.0, 10.0)   # |gain error|, sign drawn
    velocity_burst_std_deg_s: tuple = (1.0, 10.0)
    velocity_dropout_fraction: tuple = (0.0005, 0.05)   # velocity-only dropout length / run duration
    #: run-wide sensor noise (model.scenario.SensorNoiseSpec defaults) on or off, any scenario
    sensor_noise_probability: float = 0.5


@dataclass(frozen=True)
class SweepScenario:
    """One random scenario: a model Scenario and the controller's model of the rig."""

    index: int
    seed: int
    fault_class: str                  # NO_SENSOR_FAULT or a key of SENSOR_FAULT_CLASSES
    fault_free: bool                  # no sensor, leakage or disturbance fault at all
    scenario: Scenario
    controller_model: PlantParameters
    model_factors: tuple              # ((field, factor), ...) controller model / true value

    @property
    def sensor_fault_onset_s(self) -> float | None:
        return sensor_fault_onset_s(self.scenario)

    def rig_config(self, controller_type: str, base: RigConfig) -> RigConfig:
        """The scalar runner's configuration of this scenario with one controller."""
        controller = dataclasses.replace(base.controller, controller_type=controller_type,
                                         model=self.controller_model)
        return dataclasses.replace(base, scenario=self.scenario, controller=controller)

    def describe(self) -> dict:
        """Flat scalar description (CSV columns, the same for every scenario): every fault
        section's fields as '<section>.<field>' (None when absent) and the model factors."""
        s = self.scenario
        row = {'scenario': self.index, 'fault_class': self.fault_class, 'fault_free': self.fault_free,
               'sensor_noise': s.sensor_noise is not None, 'sensor_fault_onset_s': self.sensor_fault_onset_s}
        for section, cls in FAULT_SECTIONS.items():
            spec = getattr(s, section)
            for f in dataclasses.fields(cls):
                row[f'{section}.{f.name}'] = None if spec is None else getattr(spec, f.name)
        row.update({f'model_factor.{name}': factor for name, factor in self.model_factors})
        return row


def _uniform(rng: np.random.Generator, bounds) -> float:
    low, high = bounds
    return float(rng.uniform(low, high))


def _draw_sensor_fault(rng: np.random.Generator, duration_s: float, ranges: SweepRanges) -> dict:
    """Eq 7 position-sensor fault f_s' = -k_s f_s + zeta(t)."""
    sign = _sign(rng)
    return {'sensor_fault': SensorFaultSpec(
        onset_s=_uniform(rng, ranges.sensor_fault_onset_fraction) * duration_s,
        decay_rate_per_s=_uniform(rng, ranges.sensor_fault_decay_rate_per_s),
        zeta_offset_deg_s=sign * _uniform(rng, ranges.zeta_offset_deg_s),
        zeta_amplitude_deg_s=_uniform(rng, ranges.zeta_amplitude_deg_s),
        zeta_frequency_hz=_uniform(rng, ranges.zeta_frequency_hz))}


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _onset_and_window(rng, duration_s, ranges, window_fraction=None) -> dict:
    """onset and duration [s]; the window as a fraction of the run (default ranges.window_fraction)."""
    return {'onset_s': _uniform(rng, ranges.sensor_fault_onset_fraction) * duration_s,
            'duration_s': _uniform(rng, window_fraction or ranges.window_fraction) * duration_s}


def _draw_stuck(rng, duration_s, ranges) -> dict:
    return {'position_stuck': PositionStuckSpec(**_onset_and_window(rng, duration_s, ranges))}


def _draw_drift(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    return {'position_drift': PositionDriftSpec(**window, rate_deg_s=_sign(rng) * _uniform(rng, ranges.drift_rate_deg_s))}


def _draw_bias(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    return {'position_bias': PositionBiasSpec(**window, bias_deg=_sign(rng) * _uniform(rng, ranges.bias_deg))}


def _draw_burst(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    return {'position_noise_burst': PositionNoiseBurstSpec(**window, std_deg=_uniform(rng, ranges.burst_std_deg),
                                                           seed=int(rng.integers(SEED_MAX)))}


def _draw_dropout(rng, duration_s, ranges) -> dict:
    return {'sensor_dropout': SensorDropoutSpec(**_onset_and_window(rng, duration_s, ranges, ranges.dropout_fraction))}


def _draw_pressure_bias(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    channel = PRESSURE_CHANNELS[int(rng.integers(len(PRESSURE_CHANNELS)))]
    return {'pressure_bias': PressureBiasSpec(**window, channel=channel,
                                              bias_MPa=_sign(rng) * _uniform(rng, ranges.pressure_bias_MPa))}


def _draw_velocity_bias(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    return {'velocity_bias': VelocityBiasSpec(**window, bias_deg_s=_sign(rng) * _uniform(rng, ranges.velocity_bias_deg_s))}


def _draw_velocity_scale(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    return {'velocity_scale': VelocityScaleSpec(
        **window, scale_error_percent=_sign(rng) * _uniform(rng, ranges.velocity_scale_error_percent))}


def _draw_velocity_stuck(rng, duration_s, ranges) -> dict:
    return {'velocity_stuck': VelocityStuckSpec(**_onset_and_window(rng, duration_s, ranges))}


def _draw_velocity_burst(rng, duration_s, ranges) -> dict:
    window = _onset_and_window(rng, duration_s, ranges)
    return {'velocity_noise_burst': VelocityNoiseBurstSpec(
        **window, std_deg_s=_uniform(rng, ranges.velocity_burst_std_deg_s), seed=int(rng.integers(SEED_MAX)))}


def _draw_velocity_dropout(rng, duration_s, ranges) -> dict:
    return {'velocity_dropout': VelocityDropoutSpec(
        **_onset_and_window(rng, duration_s, ranges, ranges.velocity_dropout_fraction))}


#: Sensor fault classes the generator draws from (name -> draw(rng, duration_s, ranges) giving
#: Scenario fields; the name is the Scenario section it fills); the vectorised injector
#: supports each of them.  One class (or none) per scenario, uniformly.
SENSOR_FAULT_CLASSES = {'sensor_fault': _draw_sensor_fault, 'position_stuck': _draw_stuck,
                        'position_drift': _draw_drift, 'position_bias': _draw_bias,
                        'position_noise_burst': _draw_burst, 'sensor_dropout': _draw_dropout,
                        'pressure_bias': _draw_pressure_bias, 'velocity_bias': _draw_velocity_bias,
                        'velocity_scale': _draw_velocity_scale, 'velocity_stuck': _draw_velocity_stuck,
                        'velocity_noise_burst': _draw_velocity_burst, 'velocity_dropout': _draw_velocity_dropout}

#: Child streams of a scenario's SeedSequence, one per part (fixed order; append only).
_STREAMS = ('class', 'sensor', 'leakage', 'disturbance', 'model', 'noise')


def draw_scenario(seed: int, index: int, duration_s: float, reference: SineReference,
                  controller_model: PlantParameters, plant: PlantParameters, control_period_s: float,
                  max_leakage_coefficient: float, ranges: SweepRanges = SweepRanges()) -> SweepScenario:
    """Scenario ``index`` of ``seed`` (independent of every other index)."""
    streams = dict(zip(_STREAMS, (np.random.default_rng(s) for s in
                                  np.random.SeedSequence([seed, index]).spawn(len(_STREAMS)))))
    pick = streams['class']
    fault_free = bool(pick.random() < ranges.fault_free_probability)
    fields = {}
    fault_class = NO_SENSOR_FAULT
    if not fault_free:
        if pick.random() >= ranges.no_sensor_fault_probability:
            names = sorted(SENSOR_FAULT_CLASSES)
            fault_class = names[int(pick.integers(len(names)))]
            fields.update(SENSOR_FAULT_CLASSES[fault_class](streams['sensor'], duration_s, ranges))
        has_leakage = pick.random() < ranges.leakage_probability
        has_disturbance = pick.random() < ranges.disturbance_probability
        if has_leakage:
            rng = streams['leakage']
            fields['leakage'] = LeakageSpec(
                onset_s=_uniform(rng, ranges.leakage_onset_fraction) * duration_s,
                coefficient_m4_sqrtN_s=_uniform(rng, ranges.leakage_fraction_of_bound) * max_leakage_coefficient,
                growth_rate_per_s=_uniform(rng, ranges.leakage_growth_rate_per_s))
            # The scalar plant re-checks RK4 stability when the leakage grows: reject here instead.
            check_step(plant, control_period_s, fields['leakage'].coefficient_m4_sqrtN_s)
        if has_disturbance:
            rng = streams['disturbance']
            fields['disturbance'] = DisturbanceSpec(
                onset_s=_uniform(rng, ranges.disturbance_onset_fraction) * duration_s,
                viscous_gain_per_s=_uniform(rng, ranges.disturbance_viscous_gain_per_s),
                coulomb_rad_s2=_uniform(rng, ranges.disturbance_coulomb_rad_s2))
        fault_free = not fields      # sensor noise (drawn below) is not a fault
    noise = streams['noise']
    if noise.random() < ranges.sensor_noise_probability:
        fields['sensor_noise'] = SensorNoiseSpec(seed=int(noise.integers(SEED_MAX)))
    rng = streams['model']
    m = ranges.model_mismatch_fraction
    factors = tuple((name, float(rng.uniform(1.0 - m, 1.0 + m))) for name in MISMATCHED_MODEL_FIELDS)
    model = mistuned_model(controller_model, factors)
    parts = ', '.join(k for k in fields if k != 'sensor_noise') or 'fault-free'
    if 'sensor_noise' in fields:
        parts += ', with sensor noise'
    scenario = Scenario(name=f'sweep_s{seed}_{index}', duration_s=float(duration_s), reference=reference,
                        description=f'Monte Carlo sweep seed {seed}, scenario {index}: {parts}', **fields)
    return SweepScenario(index=index, seed=seed, fault_class=fault_class, fault_free=fault_free,
                         scenario=scenario, controller_model=model, model_factors=factors)


def generate_scenarios(seed: int, indices, duration_s: float, base: RigConfig,
                       ranges: SweepRanges = SweepRanges()) -> list[SweepScenario]:
    """The scenarios ``indices`` of ``seed`` on the base configuration (its plant, reference,
    controller gains and nominal controller model)."""
    reference = base.scenario.reference
    bound = base.controller.backstepping.max_leakage_coefficient
    return [draw_scenario(seed, int(i), duration_s, reference, base.controller.model, base.plant,
                          base.control_period_s, bound, ranges) for i in indices]


__all__ = ['MISMATCHED_MODEL_FIELDS', 'NO_SENSOR_FAULT', 'POSITION_FAULT_CLASSES', 'SENSOR_FAULT_CLASSES',
           'SweepRanges', 'SweepScenario', 'draw_scenario', 'generate_scenarios']
