"""Shared pytest fixtures.

Every test that touches DDS gets its own ROS_DOMAIN_ID (so tests, parallel
pytest runs and other work on this machine cannot see each other's topics) and
runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (no traffic leaves loopback).
"""

import itertools
import os

import pytest

#: Domain ids handed out: 1..100 (0, everyone's default, is avoided).
_DOMAIN_ID_COUNT = 100
_domain_counter = itertools.count()


def _next_domain_id() -> int:
    """Unique per test within this process, spread across processes by pid."""
    return 1 + (os.getpid() * 7 + next(_domain_counter)) % _DOMAIN_ID_COUNT


@pytest.fixture
def ros_domain_id(monkeypatch) -> int:
    """A fresh ROS_DOMAIN_ID, also exported (with LOCALHOST discovery) to subprocesses."""
    from ehra_ros.dds_env import domain_id_in_use

    domain_id = _next_domain_id()
    for _ in range(_DOMAIN_ID_COUNT):  # skip ids some other process is using right now
        if not domain_id_in_use(domain_id):
            break
        domain_id = _next_domain_id()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain_id
