"""The one YAML loader (issue 14): limits, no aliases, no duplicate keys, and parameter files read as
rcl reads them (checked against rcl itself), node-name keys that match the nodes reading a file."""
from __future__ import annotations

import math
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from ehra_ros.model import yaml_files
from ehra_ros.model.config import load_rig_config
from ehra_ros.model.parameters import ConfigError
from ehra_ros.model.scenario import load_scenario
from ehra_ros.model.yaml_files import load_yaml, read_parameter_file

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'

# Plain and quoted scalars whose reading differs between PyYAML (YAML 1.1) and rcl, or is easy
# to get wrong; rcl's reading of each is asked from rcl in the test below.
SCALARS = ('1.5e9', '4_5.0', '010', '08', '0x1F', '-0x10', '99999999999999999999', '9223372036854775807',
           '9223372036854775808', '1e999', '1e-400', '0x1p3', 'yes', 'Off', 'y', 'null', '~', '.inf', '+.inf', '-.Inf',
           '.NaN', 'nan', 'infinity', '2001-12-14', "'1.5'", '"yes"', '1_000', '0o17', '1.', '.5', '-5', '+7', '1e3',
           '[1, 2]', '[1.5, 2.0]', '[a, b]', '[true, false]', "['', x]")
# Files rcl refuses: the loader must refuse them too.
RCL_REFUSES = {
    'alias': 'a: &x 1\n    b: *x',
    'empty_value': 'a:',
    'mixed_sequence': 'a: [1, 2.5]',
}


def _parameter_file(path: Path, body: str) -> Path:
    path.write_text('/**:\n  ros__parameters:\n    ' + body + '\n')
    return path


def _rcl_values(path: Path) -> dict:
    """What rcl hands a node from ``path`` (a node named 'controller' declares the overrides)."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    try:
        node = rclpy.create_node('controller', context=context, automatically_declare_parameters_from_overrides=True)
        values = {name: node.get_parameter(name).value for name in node._parameters
                  if name not in ('use_sim_time', 'start_type_description_service')}
        node.destroy_node()
        return values
    finally:
        rclpy.try_shutdown(context=context)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


@pytest.mark.ros
def test_parameter_files_read_as_rcl_reads_them(tmp_path, ros_domain_id):
    body = '\n    '.join(f'p{i}: {text}' for i, text in enumerate(SCALARS))
    path = _parameter_file(tmp_path / 'values.yaml', body)
    ours = read_parameter_file(path, ('controller',))
    rcl = _rcl_values(path)
    assert sorted(ours) == sorted(rcl)
    wrong = {SCALARS[int(k[1:])]: (ours[k], rcl[k]) for k in rcl if not _same(ours[k], rcl[k])}
    assert not wrong, f'(ours, rcl) differ: {wrong}'
    assert ours['p0'] == 1.5e9 and ours['p1'] == '4_5.0'   # the issue's two cases


@pytest.mark.ros
@pytest.mark.parametrize('case', sorted(RCL_REFUSES))
def test_what_rcl_refuses_the_loader_refuses(tmp_path, ros_domain_id, case):
    import rclpy
    from rclpy.context import Context

    path = _parameter_file(tmp_path / f'{case}.yaml', RCL_REFUSES[case])
    with pytest.raises(RuntimeError):   # rclpy's RCLError: "Couldn't parse params file"
        rclpy.init(args=['--ros-args', '--params-file', str(path)], context=Context())
    with pytest.raises(ConfigError) as raised:
        read_parameter_file(path, ('controller',))
    assert str(path) in str(raised.value) and 'line' in str(raised.value)


@pytest.mark.parametrize('text, refused', [
    ('a: 1\na: 2\n', "duplicate key 'a'"),
    ('a: &x 1\n', 'anchor &x refused'),
    ('a: !!float 12\n', 'explicit YAML tag'),
    ('a: [1, [2]]\n', None),   # plain YAML (scenarios) may nest; parameter files may not
])
def test_duplicate_keys_anchors_and_tags_are_refused(text, refused):
    if refused is None:
        assert load_yaml(text, 'f') == {'a': [1, [2]]}
        with pytest.raises(ConfigError, match='scalars only'):
            load_yaml(text, 'f', rcl=True)
        return
    with pytest.raises(ConfigError, match=refused):
        load_yaml(text, 'f')


def _refuse_alias_bomb(tmp_path) -> float:
    """Seconds load_scenario takes to refuse nine levels of nine aliases inside an allowed key
    (description), checked to name the file: PyYAML expanded it for 50 s and 3.4 GB before a
    MemoryError."""
    lines = ['name: bomb', 'duration_s: 1.0', 'reference: {amplitude_deg: 10.0}', 'l0: &l0 [x, x, x, x, x, x, x, x, x]']
    lines += [f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']' for i in range(1, 9)]
    lines.append('description: *l8')
    path = tmp_path / 'bomb.yaml'
    path.write_text('\n'.join(lines) + '\n')
    started = time.monotonic()
    with pytest.raises(ConfigError, match='anchor') as raised:
        load_scenario(path)
    elapsed = time.monotonic() - started
    assert str(path) in str(raised.value)
    return elapsed


@pytest.mark.timeout(20)   # the expansion took 50 s
def test_an_alias_bomb_in_a_scenario_is_refused_naming_the_file(tmp_path):
    _refuse_alias_bomb(tmp_path)


@pytest.mark.timing
def test_an_alias_bomb_in_a_scenario_is_refused_at_once(tmp_path):
    assert _refuse_alias_bomb(tmp_path) < 1.0


def test_size_limit_and_non_utf8_name_the_file(tmp_path, monkeypatch):
    path = tmp_path / 'latin1.yaml'
    path.write_bytes('name: caf\xe9\n'.encode('latin-1'))
    with pytest.raises(ConfigError, match=r'latin1.yaml is not UTF-8 text \(byte 0xe9 at offset 9\)'):
        load_scenario(path)
    monkeypatch.setattr(yaml_files, 'MAX_FILE_BYTES', 100)
    big = tmp_path / 'big.yaml'
    big.write_text('name: x\n' + '# padding\n' * 20)
    with pytest.raises(ConfigError, match='big.yaml is larger than 100 bytes'):
        load_scenario(big)


def _config_with(tmp_path: Path, name: str, old: str, new: str) -> Path:
    directory = tmp_path / 'config'
    shutil.copytree(CONFIG, directory)
    path = directory / f'{name}.yaml'
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return directory


@pytest.mark.parametrize('name, key, refused', [
    ('controller', '/plant:', "keyed '/plant'"),
    ('plant', '/plant:', "not every one of the nodes reading it (plant, fault_injector)"),
    ('rig', 'controller:', "keyed 'controller'"),
    ('controller', 'controller:', None),
    ('controller', '/**/controller:', None),
    ('fdi', '/fdi:', None),
])
def test_a_node_name_key_must_match_the_nodes_reading_the_file(tmp_path, name, key, refused):
    directory = _config_with(tmp_path, name, '/**:', key)
    if refused is None:
        load_rig_config(directory=directory)
        return
    with pytest.raises(ConfigError, match=refused.replace('(', r'\(').replace(')', r'\)')):
        load_rig_config(directory=directory)


def test_numbers_as_rcl_reads_them_in_a_config_directory(tmp_path):
    accepted = _config_with(tmp_path / 'a', 'plant', 'bulk_modulus_Pa: ', 'bulk_modulus_Pa: 1.5e9  # was ')
    assert load_rig_config(directory=accepted).plant.bulk_modulus_Pa == 1.5e9
    refused = _config_with(tmp_path / 'b', 'plant', 'bulk_modulus_Pa: ', 'bulk_modulus_Pa: 4_5.0e8  # was ')
    with pytest.raises(ConfigError, match="bulk_modulus_Pa in plant.yaml must be float, got '4_5.0e8'"):
        load_rig_config(directory=refused)


def test_run_rig_refuses_a_controller_file_keyed_for_the_plant(tmp_path):
    directory = _config_with(tmp_path, 'controller', '/**:', '/plant:')
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--config', str(directory), '--bag',
                             str(tmp_path / 'bag')], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if 'error' in line]
    assert len(errors) == 1 and "controller.yaml is keyed '/plant'" in errors[0], result.stderr
    assert not (tmp_path / 'bag').exists()
