"""The package's layering (README, Where things are): imports run one way, ROS stays in its layer,
and the module paths from before the re-layout still import (the very same module objects)."""
import ast
import importlib
import importlib.util
import warnings
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'ehra_ros'

#: layer -> the layers it may import (model is the bottom; cli and bench are the top)
ALLOWED = {
    'model': set(),
    'sim': {'model'},
    'ros': {'model'},
    'offline': {'model', 'ros', 'sim'},
    'nodes': {'model', 'ros', 'offline'},
    'cli': {'model', 'sim', 'ros', 'offline', 'bench'},
    'bench': {'model', 'sim', 'ros', 'offline', 'cli'},
}
ROS_PACKAGES = {'rclpy', 'rosgraph_msgs', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'builtin_interfaces'}
#: the only modules outside nodes/ that may import rclpy or a message package
ROS_MODULES = {'ros.qos', 'ros.parameters', 'ros.life_cycle', 'ros.announcement', 'ros.graph_io',
               'ros.publisher_identity', 'cli.topic_tools', 'bench.ring'}


def _imports():
    """(module relative to ehra_ros, absolute name it imports) for every import, at any depth."""
    for path in sorted(PACKAGE.rglob('*.py')):
        parts = path.relative_to(PACKAGE).with_suffix('').parts
        module = '.'.join(parts).removesuffix('.__init__').removesuffix('__init__')
        package = ('ehra_ros.' + module if path.name == '__init__.py' else
                   'ehra_ros.' + module.rpartition('.')[0]).rstrip('.')
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split('.')[:len(package.split('.')) - node.level + 1]
                    yield module, '.'.join(base + ([node.module] if node.module else []))
                else:
                    yield module, node.module
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    yield module, alias.name


def test_every_layer_imports_only_the_layers_below_it():
    seen = set()
    for module, name in _imports():
        layer = module.split('.')[0]
        if not name.startswith('ehra_ros.') or layer not in ALLOWED:
            continue
        target = name.split('.')[1]
        if target in ALLOWED and target != layer:
            assert target in ALLOWED[layer], f'ehra_ros.{module} imports {name}: {layer} may not import {target}'
            seen.add((layer, target))
    assert ('nodes', 'model') in seen and ('offline', 'ros') in seen      # the walk found the imports


def test_ros_is_imported_only_by_the_nodes_and_the_ros_plumbing():
    importers = {module for module, name in _imports() if name.split('.')[0] in ROS_PACKAGES}
    assert {m for m in importers if not m.startswith('nodes.')} <= ROS_MODULES, importers
    assert 'nodes.plant_node' in importers


def test_every_module_sits_in_a_layer():
    loose = [p.name for p in PACKAGE.glob('*.py') if p.name not in ('__init__.py', '_moved.py')]
    assert loose == [], f'modules outside the layers: {loose}'
    assert {p.name for p in PACKAGE.iterdir() if (p / '__init__.py').exists()} == set(ALLOWED)


@pytest.mark.parametrize('old, new', [('ehra_ros.core.plant', 'ehra_ros.model.plant'),
                                      ('ehra_ros.core.runner', 'ehra_ros.sim.runner'),
                                      ('ehra_ros.bag_analysis', 'ehra_ros.offline.bag_analysis'),
                                      ('ehra_ros.contract', 'ehra_ros.ros.contract'),
                                      ('ehra_ros.sweep.vectorised', 'ehra_ros.sim.sweep.vectorised')])
def test_a_module_path_from_before_the_re_layout_gives_the_same_module_with_a_warning(old, new):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        moved = importlib.import_module(old)
    assert moved is importlib.import_module(new)
    assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught), caught


def test_from_an_old_package_import_a_module_that_moved_elsewhere():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        from ehra_ros.core import plant, runner
        from ehra_ros import bag_analysis
    assert runner is importlib.import_module('ehra_ros.sim.runner')
    assert plant is importlib.import_module('ehra_ros.model.plant')
    assert bag_analysis is importlib.import_module('ehra_ros.offline.bag_analysis')


def test_every_old_path_points_at_a_module_that_exists():
    from ehra_ros._moved import MOVED

    for old, new in MOVED.items():
        assert importlib.util.find_spec(new) is not None, (old, new)
        assert not (PACKAGE.parent / (old.replace('.', '/') + '.py')).exists(), f'{old} is still a file'
