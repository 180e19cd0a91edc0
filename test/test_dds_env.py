"""The domain ids the tests and scripts/run_rig.sh hand out keep their DDS ports out of the
kernel's ephemeral range (no rclpy needed)."""
from __future__ import annotations

import re
from pathlib import Path

from ehra_ros.ros import dds_env

ROOT = Path(__file__).resolve().parents[1]


def test_the_ephemeral_range_is_read_from_the_kernel_file(tmp_path):
    path = tmp_path / 'ip_local_port_range'
    path.write_text('32768\t60999\n')
    assert dds_env.ephemeral_port_range(path) == range(32768, 61000)
    assert dds_env.ephemeral_port_range(tmp_path / 'missing') is None


def test_clear_domain_ids_end_below_the_ephemeral_range():
    assert dds_env.domain_ids_clear_of_ephemeral_ports(range(32768, 61000)) == range(0, 101)
    # A range that starts lower leaves fewer ids: domain 40's ports end at 7400 + 250 * 41 - 1 = 17649.
    assert dds_env.domain_ids_clear_of_ephemeral_ports(range(17500, 61000)) == range(0, 40)
    assert dds_env.domain_ids_clear_of_ephemeral_ports(None) == range(0, 233)


def test_the_ids_handed_out_are_clear_of_this_machines_ephemeral_range():
    clear = dds_env.domain_ids_clear_of_ephemeral_ports(dds_env.ephemeral_port_range())
    assert dds_env.DOMAIN_ID_MIN in clear and dds_env.DOMAIN_ID_MAX in clear, \
        (clear, dds_env.ephemeral_port_range())
    for domain_id in (dds_env.DOMAIN_ID_MIN, dds_env.DOMAIN_ID_MAX):
        assert not set(dds_env.domain_port_range(domain_id)) & set(dds_env.ephemeral_port_range() or ())


def test_the_shell_picks_from_the_same_ids():
    """scripts/ros_env.sh's ehra_pick_domain_id draws from the same 1..100 as dds_env."""
    text = (ROOT / 'scripts' / 'ros_env.sh').read_text()
    count = dds_env.DOMAIN_ID_MAX - dds_env.DOMAIN_ID_MIN + 1
    assert f'id=$(( (RANDOM % {count}) + {dds_env.DOMAIN_ID_MIN} ))' in text


def test_no_test_uses_a_fixed_domain_id_range_of_its_own():
    """The tests take their domain ids from conftest.ros_domain_id or pick_free_domain_id (1..100)."""
    offending = [path.name for path in (ROOT / 'test').glob('test_*.py')
                 if re.search(r'DOMAIN_IDS\s*=\s*range\(', path.read_text())]
    assert offending == []
