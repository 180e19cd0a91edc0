"""The true internal-leakage fault term f_a of eq 9, from recorded plant truth (for Fig. 7b).

    f_a = -(C_t beta_e A / J) (1/V1 + 1/V2) sqrt(|P_L|) sgn(P_L)          [rad/s^3]

with V1 = V01 + A q, V2 = V02 - A q (the plant's volumes, clipped at MIN_VOLUME_FRACTION
of V0 as the plant does) and sqrt(|P_L|) sgn(P_L) regularised in the laminar band
|P_L| < leakage_laminar_pressure_Pa exactly as the plant integrates it, so this is the
leakage part of dx3/dt that the plant really experiences and that the ABTSMC's f_a_hat
(eqs 39-40) estimates.
"""
from __future__ import annotations

from dataclasses import fields

import numpy as np

from .hydraulics import chamber_volumes, regularized_sqrt
from .parameters import PlantParameters
from .plant import MIN_VOLUME_FRACTION


def plant_parameters_from_run_info(values: dict) -> PlantParameters:
    """PlantParameters from the dict a plant node announces (run_info['plant']['plant'])."""
    known = {f.name for f in fields(PlantParameters)}
    return PlantParameters(**{k: v for k, v in values.items() if k in known})


def true_leakage_fault_rad_s3(params: PlantParameters, angle_rad, chamber_1_pressure_Pa, chamber_2_pressure_Pa,
                              leakage_coefficient_m4_sqrtN_s) -> np.ndarray:
    """f_a of eq 9 [rad/s^3] per sample, from the true angle, pressures and fault coefficient C_t."""
    q = np.asarray(angle_rad, dtype=float)
    area = params.displacement_m3_rad
    v01, v02 = params.chamber_1_initial_volume_m3, params.chamber_2_initial_volume_m3
    v1, v2 = chamber_volumes(q, v01, v02, area)
    v1, v2 = np.maximum(v1, MIN_VOLUME_FRACTION * v01), np.maximum(v2, MIN_VOLUME_FRACTION * v02)
    load_Pa = np.asarray(chamber_1_pressure_Pa, dtype=float) - np.asarray(chamber_2_pressure_Pa, dtype=float)
    leakage_flow = np.asarray(leakage_coefficient_m4_sqrtN_s, dtype=float) * regularized_sqrt(
        load_Pa, params.leakage_laminar_pressure_Pa)
    return -params.bulk_modulus_Pa * area / params.inertia_kg_m2 * (1.0 / v1 + 1.0 / v2) * leakage_flow
