"""The elementary operations whose last bit the scalar model shares with the sweep's lanes.

The vectorised sweep (ehra_ros.sim.sweep.vectorised) must equal the scalar runner sample by
sample, also on runs whose closed loop amplifies rounding (an ABTSMC that runs away with a
computation delay turns a last-bit difference at step 1 into 5e-4 rad within 2 s).  So
the two must compute the same bits, not merely the same formulas:

- exp and pow: numpy's ufuncs are not libm's (with SIMD dispatch, e.g. AVX512, they differ
  from math.exp and float ``**`` in the last bit for ~5 % of arguments).  The lanes need
  numpy, so the scalar model calls the same ufuncs on its floats (np.exp / np.power of one
  float give the bits of the same element of an array).  sqrt, sin and cos are correctly
  rounded in both and stay as they are.
- sums of terms (the RBF network's W^T phi): in index order.  numpy's ``sum`` is pairwise
  along a contiguous axis (a lane array of one scenario) and Python 3.12's ``sum()`` is
  compensated; ``np.add.accumulate`` adds in order in every case.
"""
from __future__ import annotations

import numpy as np


def exp(x: float) -> float:
    """e^x by numpy's ufunc, as a float."""
    return float(np.exp(x))


def power(base: float, exponent: float) -> float:
    """base^exponent by numpy's ufunc, as a float (not ``np.float64 ** y``: that is libm's)."""
    return float(np.power(base, exponent))


def ordered_sum(terms: np.ndarray) -> np.ndarray:
    """terms[0] + terms[1] + ... added in index order along axis 0."""
    return np.add.accumulate(terms, axis=0)[-1]
