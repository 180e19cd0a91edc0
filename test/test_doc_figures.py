"""Figures the docs state in prose, computed (no ROS needed)."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from ehra_ros.model.config import load_rig_config
from ehra_ros.sim.runner import run

ROOT = Path(__file__).resolve().parents[1]


def test_join_protocols_in_process_pidc_figures():
    """docs/join_protocol.md: case 1, 5 s, the PIDC in-process: its L2 and detection instant."""
    text = ' '.join((ROOT / 'docs' / 'join_protocol.md').read_text().split())
    said = re.search(r'the PIDC in-process gives L2 = ([\d.]+) deg and detection at ([\d.]+) s', text)
    assert said, 'docs/join_protocol.md no longer states the in-process PIDC figures'
    config = load_rig_config('case1', 'pidc')
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=5.0))
    metrics = run(config).metrics
    digits = len(said.group(1).split('.')[1])
    assert f'{metrics.l2_error_deg:.{digits}f}' == said.group(1)
    assert metrics.detection_time_s == pytest.approx(float(said.group(2)), abs=5e-4)
