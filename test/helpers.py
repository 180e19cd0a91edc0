"""Helpers shared by several test modules (import as `from helpers import ...`)."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ehra_ros.core.parameters import DEG


def closed_form_sensor_fault(spec, t):
    """Solution of f' = -k f + a + b sin(w t), f(t0) = 0 [rad], for a time or an array of times.

    For k > 0: particular solution f_p = a/k + b (k sin wt - w cos wt) / (k^2 + w^2), and
    f = f_p(t) - f_p(t0) exp(-k (t - t0)).  For k = 0: f = a (t - t0) + b (cos w t0 - cos w t) / w.
    """
    t = np.asarray(t, dtype=float)
    t0, k = spec.onset_s, spec.decay_rate_per_s
    a, b = spec.zeta_offset_deg_s * DEG, spec.zeta_amplitude_deg_s * DEG
    w = 2.0 * math.pi * spec.zeta_frequency_hz
    if k == 0.0:
        value = a * (t - t0) + b * (math.cos(w * t0) - np.cos(w * t)) / w
    else:
        def particular(s):
            return a / k + b * (k * np.sin(w * s) - w * np.cos(w * s)) / (k * k + w * w)

        value = particular(t) - particular(t0) * np.exp(-k * (t - t0))
    result = np.where(t > t0, value, 0.0)
    return float(result) if result.ndim == 0 else result


def processes_on_domain(domain_id: int) -> list[int]:
    """PIDs of processes whose environment holds ROS_DOMAIN_ID=<domain_id> (orphan check)."""
    needle = f'ROS_DOMAIN_ID={domain_id}'.encode()
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / 'environ').read_bytes().split(b'\0'):
                found.append(int(entry.name))
        except OSError:
            continue
    return found
