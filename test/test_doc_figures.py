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


def test_guarantees_abtsmc_delay_figures():
    """docs/guarantees.md: the ABTSMC's 5 s case-1 L2 with 0, 1 and 2 periods of command delay."""
    text = ' '.join((ROOT / 'docs' / 'guarantees.md').read_text().split())
    said = re.search(r"the ABTSMC's L2 is ([\d.]+)° with no delay, ([\d.]+)° with a one-period command delay and "
                     r"([\d.]+)° with two", text)
    assert said, 'docs/guarantees.md no longer states the ABTSMC delay figures'
    config = load_rig_config('case1', 'abtsmc')
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=5.0))
    for delay, stated in enumerate(said.groups()):
        delayed = dataclasses.replace(config, controller=dataclasses.replace(config.controller,
                                                                             computation_delay_steps=delay))
        digits = len(stated.split('.')[1])
        assert f'{run(delayed).metrics.l2_error_deg:.{digits}f}' == stated, delay
