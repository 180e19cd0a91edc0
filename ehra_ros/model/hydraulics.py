"""The hydraulic laws of eqs 4-6 and 8, each written once, for floats and numpy arrays alike.

The scalar model (model.plant, model.controllers, model.leakage_truth) and the sweep's lanes
(sim.sweep.vectorised) call these, so the two compute the same bits from the same formula
(test_sweep compares them).  A float in gives a float out (no numpy scalars: they would
slow the scalar hot loop down); a numpy array in gives an array.  The plant's inner loops
take the plain square root themselves where the flow is turbulent and call
``regularized_sqrt`` only in the laminar band, where it is rare.
"""
from __future__ import annotations

import math

import numpy as np


def chamber_volumes(angle_rad, v01_m3, v02_m3, area_m3_rad):
    """(V1, V2) [m^3] = (V01 + A q, V02 - A q): the chambers oppose each other (model.plant's doc
    on the paper's sign of V2).  Not clipped: the plant keeps them above MIN_VOLUME_FRACTION."""
    return v01_m3 + area_m3_rad * angle_rad, v02_m3 - area_m3_rad * angle_rad


def valve_pressure_drops(opening, p1_Pa, p2_Pa, supply_Pa: float, return_Pa: float):
    """(drop_1, drop_2) [Pa] across the valve's metering edges into chambers 1 and 2 (eqs 4-5).

    Opening (u >= 0) connects chamber 1 to the supply and chamber 2 to the return: Ps - P1,
    P2 - Pr; closing the reverse: P1 - Pr, Ps - P2.  ``opening`` a bool, or a bool array
    with array pressures.  The drops are affine in the pressures, so
    ``valve_drop_fold`` derives a per-period (sign, offset) form from this one law.
    """
    if isinstance(opening, np.ndarray):
        return (np.where(opening, supply_Pa - p1_Pa, p1_Pa - return_Pa),
                np.where(opening, p2_Pa - return_Pa, supply_Pa - p2_Pa))
    if opening:
        return supply_Pa - p1_Pa, p2_Pa - return_Pa
    return p1_Pa - return_Pa, supply_Pa - p2_Pa


def valve_drop_fold(opening, supply_Pa: float, return_Pa: float):
    """((sign_1, sign_2), (offset_1, offset_2)) with drop_i = sign_i P_i + offset_i [Pa].

    For an integrator that holds the valve direction over a period: one multiply-add per
    chamber instead of a branch.  The law is affine in the pressures with slopes +-1: the
    slopes are its value at P = 1 with Ps = Pr = 0, the offsets (Ps or -Pr) its value at
    P = 0.  Both are exact, and -P + Ps equals Ps - P to the bit, so the folded drops are
    the law's own bits.
    """
    signs = valve_pressure_drops(opening, 1.0, 1.0, 0.0, 0.0)
    offsets = valve_pressure_drops(opening, 0.0, 0.0, supply_Pa, return_Pa)
    return signs, offsets


def laminar_root(x, transition):
    """The C1 odd cubic x (5 - x^2/xt^2) / (4 sqrt(xt)) that stands for sign(x) sqrt|x| on |x| < xt.

    It matches value and slope at |x| = xt and has slope 1.25 / sqrt(xt) at 0, so the flow
    Jacobian stays bounded (model.plant's doc).
    """
    return x * (5.0 - x * x / (transition * transition)) / (4.0 * math.sqrt(transition))


def regularized_sqrt(x, transition: float):
    """sign(x) sqrt(|x|), replaced below |x| < transition by ``laminar_root`` (laminar flow)."""
    if isinstance(x, np.ndarray):
        # The cubic everywhere, then the turbulent ends: cheapest when most of x is in the band, as
        # on the lanes' masked subset (sim.sweep.vectorised calls it on those lanes only).
        root = laminar_root(x, transition)
        turbulent = np.abs(x) >= transition
        if turbulent.any():
            root[turbulent] = np.copysign(np.sqrt(np.abs(x[turbulent])), x[turbulent])
        return root
    if x >= transition:
        return math.sqrt(x)
    if x <= -transition:
        return -math.sqrt(-x)
    return laminar_root(x, transition)


def valve_root_sum(opening, p1_Pa, p2_Pa, v1_m3, v2_m3, supply_Pa: float, return_Pa: float, floor_Pa):
    """sqrt(drop_1) / V1 + sqrt(drop_2) / V2 [Pa^0.5 / m^3]: how the valve's flow per (k_t u)
    enters x3' (eq 8), the drops floored at ``floor_Pa`` (the laminar transition), so that the
    controllers that invert the valve law never divide by a vanishing root."""
    drop_1, drop_2 = valve_pressure_drops(opening, p1_Pa, p2_Pa, supply_Pa, return_Pa)
    if isinstance(drop_1, np.ndarray):
        return np.sqrt(np.maximum(drop_1, floor_Pa)) / v1_m3 + np.sqrt(np.maximum(drop_2, floor_Pa)) / v2_m3
    return math.sqrt(max(drop_1, floor_Pa)) / v1_m3 + math.sqrt(max(drop_2, floor_Pa)) / v2_m3
