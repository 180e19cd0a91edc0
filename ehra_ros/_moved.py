"""The module paths before the re-layout of 2026-12 (issue 16), kept importable for users' scripts.

``import ehra_ros.bag_analysis`` (and every other old path) still works and gives the very module
that lives at the new path (one module object, so classes and isinstance checks agree), with a
DeprecationWarning that names the new path.  Bags do not record module paths, so they are not
concerned.  Remove an entry one release after nobody imports it.
"""
import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

#: old module -> new module
MOVED = {
    'ehra_ros.bag_analysis': 'ehra_ros.offline.bag_analysis',
    'ehra_ros.bag_compat': 'ehra_ros.offline.bag_compat',
    'ehra_ros.bag_tools': 'ehra_ros.offline.bag_tools',
    'ehra_ros.bag_writer': 'ehra_ros.offline.bag_writer',
    'ehra_ros.cdr': 'ehra_ros.ros.cdr',
    'ehra_ros.contract': 'ehra_ros.ros.contract',
    'ehra_ros.contract_v1': 'ehra_ros.ros.contract_v1',
    'ehra_ros.core': 'ehra_ros.model',
    'ehra_ros.core.config': 'ehra_ros.model.config',
    'ehra_ros.core.controllers': 'ehra_ros.model.controllers',
    'ehra_ros.core.fault_study': 'ehra_ros.sim.fault_study',
    'ehra_ros.core.faults': 'ehra_ros.model.faults',
    'ehra_ros.core.isolation': 'ehra_ros.model.isolation',
    'ehra_ros.core.isolation_study': 'ehra_ros.sim.isolation_study',
    'ehra_ros.core.leakage_truth': 'ehra_ros.model.leakage_truth',
    'ehra_ros.core.metrics': 'ehra_ros.model.metrics',
    'ehra_ros.core.nuio_design': 'ehra_ros.model.nuio_design',
    'ehra_ros.core.numerics': 'ehra_ros.model.numerics',
    'ehra_ros.core.observer': 'ehra_ros.model.observer',
    'ehra_ros.core.parameters': 'ehra_ros.model.parameters',
    'ehra_ros.core.plant': 'ehra_ros.model.plant',
    'ehra_ros.core.rig': 'ehra_ros.model.rig',
    'ehra_ros.core.robustness': 'ehra_ros.sim.robustness',
    'ehra_ros.core.runner': 'ehra_ros.sim.runner',
    'ehra_ros.core.scenario': 'ehra_ros.model.scenario',
    'ehra_ros.core.stability': 'ehra_ros.model.stability',
    'ehra_ros.core.yaml_files': 'ehra_ros.model.yaml_files',
    'ehra_ros.dds_env': 'ehra_ros.ros.dds_env',
    'ehra_ros.fdi_replay': 'ehra_ros.offline.fdi_replay',
    'ehra_ros.figures': 'ehra_ros.offline.figures',
    'ehra_ros.messages': 'ehra_ros.ros.messages',
    'ehra_ros.node_reports': 'ehra_ros.ros.node_reports',
    'ehra_ros.playback': 'ehra_ros.offline.playback',
    'ehra_ros.publisher_identity': 'ehra_ros.ros.publisher_identity',
    'ehra_ros.readme_sections': 'ehra_ros.cli.readme_sections',
    'ehra_ros.rig_check': 'ehra_ros.ros.rig_check',
    'ehra_ros.security_policy': 'ehra_ros.ros.security_policy',
    'ehra_ros.sweep': 'ehra_ros.sim.sweep',
    'ehra_ros.sweep.cluster': 'ehra_ros.sim.sweep.cluster',
    'ehra_ros.sweep.scenarios': 'ehra_ros.sim.sweep.scenarios',
    'ehra_ros.sweep.study': 'ehra_ros.sim.sweep.study',
    'ehra_ros.sweep.vectorised': 'ehra_ros.sim.sweep.vectorised',
    'ehra_ros.topic_tools': 'ehra_ros.cli.topic_tools',
}

#: old packages whose modules went to more than one new package
OLD_PACKAGES = ('ehra_ros.core', 'ehra_ros.sweep')


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """First on sys.meta_path, so an old package path (``ehra_ros.core``) never loads a second
    copy of a new module through that package's ``__path__``."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = MOVED[spec.name]
        warnings.warn(f'{spec.name} is now {new}', DeprecationWarning, stacklevel=2)
        if spec.name in OLD_PACKAGES:
            # A package of its own, so `from ehra_ros.core import runner` asks this finder for
            # ehra_ros.core.runner (now in sim/, not in model/); other names come from the new package.
            package = types.ModuleType(spec.name, f'Moved: see {new}.')
            package.__path__ = []
            package.__getattr__ = lambda name: getattr(importlib.import_module(new), name)
            return package
        return importlib.import_module(new)

    def exec_module(self, module):
        pass   # the new module ran already


def install() -> None:
    if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedModuleFinder())
