"""The Controller / Fdi protocols (model.protocols) and plugins named by the user (model.plugins)."""
import math

import numpy as np
import pytest

from ehra_ros.model.controllers import CONTROLLER_FACTORIES, CONTROLLER_TYPES, ControllerConfig, SafeController
from ehra_ros.model.isolation import HEALTHY
from ehra_ros.model.observer import FdiOutput, Nuio
from ehra_ros.model.parameters import PlantParameters
from ehra_ros.model.plant import SensorSample
from ehra_ros.model.protocols import Controller, ControllerBase, Fdi
from ehra_ros.model.nuio_design import cached_design
from ehra_ros.model.config import load_rig_config
from ehra_ros.sim.sweep import vectorised

PERIOD = 1e-3
REFERENCE = (0.0, 0.0, 0.0, 0.0)


def sample_at(t=0.0, angle=0.0, velocity=0.0):
    return SensorSample(t, angle, velocity, 5.0e6, 5.0e6)


def fdi_of(sample, valid=True):
    return FdiOutput(sample.time_s, sample.angle_rad, 0.0, False, sample.angle_rad, valid)


# --- the protocols ------------------------------------------------------------------------------

@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_our_controllers_implement_the_protocol(kind):
    inner = CONTROLLER_FACTORIES[kind](ControllerConfig(controller_type=kind), PERIOD)
    assert isinstance(inner, Controller)
    assert type(inner.compute(sample_at(), fdi_of(sample_at()), REFERENCE)) is float
    code, onset = inner.isolation()
    assert isinstance(code, int) and (math.isnan(onset) or onset >= 0.0)
    assert len(inner.estimates()) == 2


def test_the_nuio_implements_the_fdi_protocol():
    config = load_rig_config()
    nuio = Nuio(cached_design(config.nuio_design), config.fdi, config.fdi_model, PERIOD)
    assert isinstance(nuio, Fdi)
    assert type(nuio.update(sample_at())) is FdiOutput


@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_our_lanes_implement_the_lane_protocol(kind):
    config = load_rig_config()
    lanes = vectorised.LANE_CONTROLLERS[kind](config.controller, [config.controller.model] * 2, PERIOD)
    scalar = CONTROLLER_FACTORIES[kind](config.controller, PERIOD)
    assert isinstance(lanes, vectorised.LaneController)
    for name in ('reads_angle_channel', 'reads_velocity_channel', 'reads_fdi_estimate'):
        assert getattr(lanes, name) == getattr(scalar, name), name


class Recording(ControllerBase):
    """Declares every optional capability and records the calls SafeController makes."""

    reads_velocity_channel = False

    def __init__(self):
        self.calls = []

    def compute(self, sample, fdi, reference):
        self.calls.append('compute')
        return 1.0

    def missed_sample(self, applied_command_V):
        self.calls.append(('missed', applied_command_V))

    def applied(self, applied_command_V, input_valid):
        self.calls.append(('applied', applied_command_V, input_valid))

    def isolation(self):
        return 2, 1.5

    def estimates(self):
        return 3.0, 4.0


def test_safe_controller_reads_only_the_declared_channels():
    inner = Recording()
    safe = SafeController(inner, PERIOD, hold_s=0.01)
    # A NaN velocity is not read by this controller: it computes; a NaN angle it reads: held.
    assert safe.compute(sample_at(velocity=math.nan), fdi_of(sample_at()), REFERENCE) == 1.0
    nan_angle = sample_at(t=PERIOD, angle=math.nan)
    assert safe.compute(nan_angle, fdi_of(nan_angle), REFERENCE) == 1.0
    assert inner.calls == ['compute', ('applied', 1.0, True), ('missed', 1.0), ('applied', 1.0, False)]
    assert safe.isolation() == (2, 1.5) and safe.estimates() == (3.0, 4.0)


def test_the_base_defaults():
    class Minimal(ControllerBase):
        def compute(self, sample, fdi, reference):
            return 0.5

    inner = Minimal()
    assert isinstance(inner, Controller)
    safe = SafeController(inner, PERIOD, hold_s=0.01)
    assert safe.compute(sample_at(), fdi_of(sample_at()), REFERENCE) == 0.5
    code, onset = safe.isolation()
    assert code == HEALTHY and math.isnan(onset) and safe.estimates() == (0.0, 0.0)


# --- naming a plugin and its parameters ---------------------------------------------------------

import dataclasses  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from ehra_ros.cli.main import main  # noqa: E402
from ehra_ros.model import plugins  # noqa: E402
from ehra_ros.model.controllers import make_controller  # noqa: E402
from ehra_ros.model.parameters import ConfigError  # noqa: E402
from ehra_ros.sim import runner  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = 'plugin_fixtures'


def config_dir_with(tmp_path, controller_plugin: str = '', fdi_plugin: str = '') -> Path:
    """A copy of config/ whose controller.yaml / fdi.yaml end with these plugin-section lines."""
    directory = tmp_path / 'config'
    directory.mkdir()
    for name in ('rig', 'plant', 'fdi', 'controller'):
        shutil.copy(ROOT / 'config' / f'{name}.yaml', directory / f'{name}.yaml')
    for name, lines in (('controller', controller_plugin), ('fdi', fdi_plugin)):
        if lines:
            with open(directory / f'{name}.yaml', 'a') as f:
                f.write('\n    plugin:\n' + ''.join(f'      {line}\n' for line in lines.split(';')))
    return directory


def short_config(controller, duration=0.5, fdi=None, directory=None):
    config = load_rig_config('case1', controller, directory=directory, fdi_type=fdi)
    return dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration))


def sim(capsys, *args):
    status = main(['sim', '--case', '1', '--duration', '0.3', *args])
    out, err = capsys.readouterr()
    return status, out, err


def test_a_module_class_name_runs_in_sim(capsys):
    status, out, err = sim(capsys, '--controller', f'{FIXTURES}:Constant', '--json')
    assert status == 0 and err == ''
    assert f'"controller": "{FIXTURES}:Constant"' in out


def test_an_entry_point_name_runs(tmp_path, monkeypatch, capsys):
    """A name an installed package registers in the group ehra_ros.controllers (importlib.metadata)."""
    info = tmp_path / 'site' / 'fixture_plugins-0.1.dist-info'
    info.mkdir(parents=True)
    (info / 'METADATA').write_text('Metadata-Version: 2.1\nName: fixture_plugins\nVersion: 0.1\n')
    (info / 'entry_points.txt').write_text(f'[ehra_ros.controllers]\nconstant_two = {FIXTURES}:Constant\n'
                                           f'[ehra_ros.fdis]\npass_through = {FIXTURES}:PassThroughFdi\n')
    monkeypatch.syspath_prepend(str(tmp_path / 'site'))
    assert plugins.load_class('constant_two', plugins.CONTROLLER).__name__ == 'Constant'
    status, out, err = sim(capsys, '--controller', 'constant_two', '--fdi', 'pass_through', '--json')
    assert status == 0, err
    assert '"controller": "constant_two+pass_through"' in out


def test_plugin_parameters_come_from_its_section(tmp_path):
    directory = config_dir_with(tmp_path, 'command_V: 2.5')
    result = runner.run(short_config(f'{FIXTURES}:Constant', directory=directory))
    assert np.all(result.trace['command_V'] == 2.5)
    untyped = runner.run(short_config(f'{FIXTURES}:Untyped', directory=directory))
    assert np.all(untyped.trace['command_V'] == 2.5)       # a dict when it declares no dataclass
    assert runner.run(short_config(f'{FIXTURES}:Constant')).trace['command_V'][0] == 1.0   # its default


@pytest.mark.parametrize('name, lines, expected', [
    ('no_such_package.module:Law', '', "cannot import module 'no_such_package.module'"),
    (f'{FIXTURES}:Absent', '', f"module '{FIXTURES}' has no 'Absent'"),
    (f'{FIXTURES}:NoCompute', '', 'lacks compute'),
    (f'{FIXTURES}:NotSubclassing', '', 'lacks missed_sample, applied, isolation, estimates, Parameters'),
    (f'{FIXTURES}:NOT_A_CLASS', '', 'is int, not a class'),
    (f'{FIXTURES}:FailsToBuild', '', "cannot be built (KeyError: 'calibration table')"),
    (f'{FIXTURES}:Constant', 'command_V: .nan', 'refuses its parameters'),
    (f'{FIXTURES}:Constant', 'gain: 3.0', 'unknown parameter(s) gain'),
    (f'{FIXTURES}:Constant', 'command_V: fast', 'must be float'),
    ('lqr', '', "unknown controller_type 'lqr'"),
])
def test_a_bad_plugin_is_one_line_and_status_2(tmp_path, capsys, name, lines, expected):
    args = ['--controller', name] + (['--config', str(config_dir_with(tmp_path, lines))] if lines else [])
    status, out, err = sim(capsys, *args)
    assert status == 2 and out == ''
    assert err.count('\n') == 1 and err.startswith('ehra sim: error: ') and 'Traceback' not in err, err
    assert expected in err, err
    assert name in err


def test_a_module_that_fails_on_import_is_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / 'broken_law.py').write_text('import math\nraise RuntimeError("no licence server")\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    status, _, err = sim(capsys, '--controller', 'broken_law:Law')
    assert status == 2 and err.count('\n') == 1
    assert "cannot import module 'broken_law' (RuntimeError: no licence server)" in err


def test_a_bad_fdi_plugin_is_one_line(capsys):
    status, _, err = sim(capsys, '--fdi', f'{FIXTURES}:Constant')
    assert status == 2 and err.count('\n') == 1 and "lacks update" in err, err


@pytest.mark.parametrize('cls, what', [('RaisesLater', 'RuntimeError: the law broke'),
                                       ('WrongTypeLater', 'TypeError: compute returned str, not a float'),
                                       ('NanLater', None)])
def test_a_plugin_failing_at_run_time_gets_the_safe_state(tmp_path, capsys, cls, what):
    """From t = 0.2 s on compute fails: the last good command is held for invalid_input_hold_s
    (20 ms), then the valve is centred; the run completes and says so in one line."""
    from plugin_fixtures import Constant

    directory = config_dir_with(tmp_path, 'command_V: 1.5;fail_after_s: 0.2')
    config = short_config(f'{FIXTURES}:{cls}', directory=directory)
    Constant.builds = 0
    result = runner.run(config)
    faults = int(result.faults.split()[0])
    assert faults == round((config.scenario.duration_s - 0.2) / config.control_period_s)
    assert Constant.builds == 1 + faults          # rebuilt from its constructor after every fault
    t, u = result.trace['time_s'], result.trace['command_V']
    assert np.all(u[t < 0.2] == 1.5)
    assert np.all(u[(t >= 0.2) & (t < 0.2195)] == 1.5)      # held: 20 samples of the 20 ms
    assert np.all(u[t >= 0.2205] == 0.0)
    assert 'sample(s) without a finite float command' in result.faults
    if what:
        assert f'first at t = 0.2 s: {what}' in result.faults
    status, _, err = sim(capsys, '--controller', f'{FIXTURES}:{cls}', '--config', str(directory))
    assert status == 0 and err.count('\n') == 1 and 'held, then 0 V' in err, err


def test_an_fdi_plugin_failing_at_run_time_gives_invalid_samples(tmp_path):
    directory = config_dir_with(tmp_path, fdi_plugin='fail_after_s: 0.2')
    result = runner.run(short_config('pidc', fdi=f'{FIXTURES}:PassThroughFdi', directory=directory))
    t, u = result.trace['time_s'], result.trace['command_V']
    assert np.all(np.isnan(result.trace['estimated_angle_rad'][t >= 0.2]))
    assert np.all(u[t >= 0.2205] == 0.0) and np.any(u[t < 0.2] != 0.0)   # pidc reads the estimate
    assert 'where the FDI failed (first at t = 0.2 s: ZeroDivisionError: residual of nothing)' in result.faults


def test_rig_check_refuses_a_bad_plugin_in_one_line(capsys):
    from ehra_ros.ros import rig_check

    assert rig_check.main(['--scenario', 'case1', '--controller', f'{FIXTURES}:NoCompute', '--prefix', 'x']) == 2
    assert rig_check.main(['--scenario', 'case1', '--fdi', 'no_such_fdi', '--prefix', 'x']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 2 and err.startswith('x: error: ') and 'no_such_fdi' in err


def test_sweep_and_robustness_refuse_a_bad_plugin_in_one_line(capsys):
    assert main(['sweep', '--scenarios', '1', '--duration', '0.1', '--controllers', 'pid',
                 f'{FIXTURES}:NotSubclassing']) == 2
    assert main(['sweep', '--scenarios', '1', '--duration', '0.1', '--fdi', 'nuio', 'no.fdi:Here']) == 2
    assert main(['robustness', '--controllers', f'{FIXTURES}:Absent']) == 2
    out, err = capsys.readouterr()
    assert out == '' and err.count('\n') == 3 and 'Traceback' not in err
    assert err.startswith('ehra sweep: error: ') and 'ehra robustness: error: ' in err


def test_run_rig_refuses_a_bad_plugin_before_any_node_starts(tmp_path):
    import subprocess

    bag = tmp_path / 'bag'
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--controller', 'no_such.module:Law',
                             '--duration', '0.1', '--bag', str(bag)], capture_output=True, text=True, timeout=120,
                            env={**__import__('os').environ, 'EHRA_VENV_READY': '1'})
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.startswith('run_rig.sh')]
    assert lines == ["run_rig.sh: error: controller 'no_such.module:Law': cannot import module 'no_such.module' "
                     "(ModuleNotFoundError: No module named 'no_such')"]
    assert not bag.exists() and not Path(f'{bag}.logs').exists()


# --- the sweep: a plugin per lane or on arrays, beside our lanes --------------------------------

EXAMPLE = ROOT / 'examples' / 'my_pid_controller'
ARRAY_PID = 'my_pid_controller.plugins:FeedForwardPid'
SCALAR_PID = 'my_pid_controller.plugins:ScalarFeedForwardPid'
RESIDUAL = 'my_pid_controller.plugins:ResidualFdi'


@pytest.fixture
def example_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))


def _scalar_plugin_run(job):
    scenario, controller, base = job
    return runner.run(scenario.rig_config(controller, base))


@pytest.mark.parametrize('fdi', ['nuio', RESIDUAL])
def test_plugin_lanes_equal_the_scalar_runner(example_on_path, fdi):
    """Both kinds of plugin lane (one instance per lane; one on arrays), with our NUIO or a plugin
    FDI, equal the in-process runner of the same scenario (the tolerance of our own lanes), through
    a NaN read-out and a computation delay."""
    from ehra_ros.model.scenario import SensorNanSpec
    from ehra_ros.sim.sweep.vectorised import run_lanes
    from test_sweep import SEED, TOLERANCE, _max_relative_difference, _pick_varied

    base = load_rig_config()
    base = dataclasses.replace(base, fdi_type=fdi, controller=dataclasses.replace(
        base.controller, computation_delay_steps=1, plugin=(('velocity_feedforward', 0.4),)))
    picked = _pick_varied(base, SEED, 1.2, count=3)
    scenarios = [dataclasses.replace(picked[0], scenario=dataclasses.replace(
        picked[0].scenario, sensor_nan=SensorNanSpec(onset_s=0.5, duration_s=0.03, channel='velocity'))),
        *picked[1:]]
    controllers = ('pidc', ARRAY_PID, SCALAR_PID)
    lanes = run_lanes(scenarios, controllers, base, cached_design(base.nuio_design), record=True)
    for s, sc in enumerate(scenarios):
        for c, controller in enumerate(controllers):
            scalar = _scalar_plugin_run((sc, controller, base))
            for name in runner.TRACE_FIELDS:
                difference = _max_relative_difference(scalar.trace[name], lanes.trace[name][:, s, c])
                assert difference <= TOLERANCE, (sc.index, controller, name, difference)
    # The array and the per-lane instance of one law give the same bits.
    assert np.array_equal(lanes.trace['command_V'][:, :, 1], lanes.trace['command_V'][:, :, 2])


def test_sweep_reports_a_plugin_fdi_beside_the_nuio(example_on_path, tmp_path, capsys):
    status = main(['sweep', '--scenarios', '3', '--duration', '1.0', '--workers', '1', '--no-progress',
                   '--controllers', 'pidc', ARRAY_PID, '--fdi', 'nuio', RESIDUAL, '--out', str(tmp_path),
                   '--no-plots'])
    out, _ = capsys.readouterr()
    assert status == 0
    import csv

    rows = list(csv.DictReader(open(tmp_path / 'sweep_results.csv')))
    labels = [r['controller'] for r in rows]
    assert labels[:4] == ['pidc', ARRAY_PID, f'pidc+{RESIDUAL}', f'{ARRAY_PID}+{RESIDUAL}']
    assert len(rows) == 3 * 4
    fdi_table = out.split('FDI (threshold')[1].split('\n\n')[0]
    assert f'pidc+{RESIDUAL}' in fdi_table and '\npidc ' in fdi_table


def test_an_array_plugin_that_raises_stops_the_sweep_in_one_line(tmp_path, capsys):
    directory = config_dir_with(tmp_path, 'fail_after_s: 0.05')
    assert main(['sweep', '--scenarios', '2', '--duration', '0.1', '--workers', '1', '--no-progress',
                 '--controllers', f'{FIXTURES}:ArrayRaises', '--config', str(directory)]) == 2
    out, err = capsys.readouterr()
    assert out == '' and err.count('\n') == 1 and 'Traceback' not in err
    assert err.startswith(f"ehra sweep: error: controller '{FIXTURES}:ArrayRaises' failed at t = 0.05 s: "
                          'RuntimeError: singular matrix'), err


@pytest.mark.parametrize('command, expected', [(np.float32(0.5), 0.5), (np.array(0.25), 0.25), (2, 2.0),
                                               (np.int64(-1), -1.0)])
def test_a_command_of_another_real_type_is_taken_as_a_float(command, expected):
    class Returns(ControllerBase):
        def compute(self, sample, fdi, reference):
            return command

    safe = SafeController(Returns(), PERIOD, hold_s=0.01)
    u = safe.compute(sample_at(), fdi_of(sample_at()), REFERENCE)
    assert type(u) is float and u == expected and safe.output_faults == 0


@pytest.mark.parametrize('command', ['1.0', None, True, np.array([1.0, 2.0]), 1j])
def test_a_command_that_is_not_a_real_number_is_a_fault(command):
    class Returns(ControllerBase):
        def compute(self, sample, fdi, reference):
            return command

    safe = SafeController(Returns(), PERIOD, hold_s=0.01)
    assert safe.compute(sample_at(), fdi_of(sample_at()), REFERENCE) == 0.0
    assert safe.output_faults == 1 and not safe.input_valid and 'TypeError' in safe.first_fault
