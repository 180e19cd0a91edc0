"""Files a user hands the rig that are no valid input: control characters in a scenario or a
parameter file, a FIFO, a device or a directory where a file or a bag's file belongs, a file
that is not ours at all (``/etc/shadow`` as a scenario).  Every reader (rig_check, ``ehra
sim``, run_rig.sh, the plant, ``ehra analyze`` / ``replay-fdi`` / ``bag reindex``, the
player's bag source) refuses it in one line before reading it, never hangs, never gives a
traceback, and never quotes the content of such a file."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import synthetic_bags as known

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
#: Every command here answers at once; a hang (a FIFO read) is cut at this bound and fails.
COMMAND_TIMEOUT_S = 60

#: Control characters YAML refuses, in an otherwise valid scenario line (name, code point).
CONTROL_CHARACTERS = [('NUL', '\x00', 'U+0000'), ('ESC', '\x1b', 'U+001B'), ('U+FFFE', '\ufffe', 'U+FFFE')]
#: Lines as /etc/shadow holds them: user names and password hashes, never to be echoed.
SHADOW_TEXT = ('rootuser:$6$Zq0secretsalt$Hq3hashhashhash:19000:0:99999:7:::\n'
               'alice:$y$j9T$othersalt$otherhash:19001:0:99999:7:::\n'
               'daemon:*:19000:0:99999:7:::\n')
SHADOW_SECRETS = ('rootuser', 'alice', 'daemon', 'secretsalt', 'hashhash', 'othersalt', '19000')


def _run(command: list[str], **kwargs) -> subprocess.CompletedProcess:
    """The command's result; one that does not end within COMMAND_TIMEOUT_S is killed
    (subprocess.run kills it) and the test fails on the timeout."""
    env = dict(os.environ, EHRA_VENV_READY='1', PYTHONWARNINGS='ignore::DeprecationWarning')
    return subprocess.run(command, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S, env=env,
                          stdin=subprocess.DEVNULL, **kwargs)


def _one_error_line(result: subprocess.CompletedProcess, prefix: str, status: int) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == status, (result.returncode, result.stdout, result.stderr)
    assert 'Traceback' not in result.stderr and 'Warning' not in result.stderr, result.stderr
    errors = [line for line in lines if line.startswith(prefix)]
    assert len(errors) == 1, lines
    return errors[0]


def _scenario_with(tmp_path: Path, text_inserted: str) -> Path:
    """config/scenarios/case1.yaml with ``text_inserted`` in its description line."""
    source = (CONFIG / 'scenarios' / 'case1.yaml').read_text()
    lines = source.splitlines(keepends=True)
    lines.insert(1, f'description: bad{text_inserted}text\n')
    lines = [line for i, line in enumerate(lines) if not (i != 1 and line.startswith('description:'))]
    path = tmp_path / 'scenario.yaml'
    path.write_text(''.join(lines), encoding='utf-8')
    return path


def _rig_check(*args: str) -> subprocess.CompletedProcess:
    return _run([sys.executable, '-m', 'ehra_ros.ros.rig_check', '--prefix', 'check', *args])


def _ehra_sim(scenario: Path) -> subprocess.CompletedProcess:
    return _run([sys.executable, '-m', 'ehra_ros.cli', 'sim', '--scenario', str(scenario), '--controller', 'pid'])


def _special_files(tmp_path: Path) -> dict[str, Path]:
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)
    directory = tmp_path / 'directory.yaml'
    directory.mkdir()
    return {'a FIFO': fifo, 'a character device': Path('/dev/zero'), 'a directory': directory}


# ------------------------------------------------------------ control characters
@pytest.mark.parametrize('name, character, code', CONTROL_CHARACTERS, ids=[c[0] for c in CONTROL_CHARACTERS])
def test_a_control_character_in_a_scenario_is_one_line_in_rig_check_and_ehra_sim(tmp_path, name, character, code):
    """Before: yaml.reader.ReaderError and its traceback from both (exit 1)."""
    scenario = _scenario_with(tmp_path, character)
    line = _one_error_line(_rig_check('--scenario', str(scenario)), 'check: error:', 2)
    assert code in line and str(scenario) in line and 'line 2' in line, line
    line = _one_error_line(_ehra_sim(scenario), 'ehra sim: error:', 2)
    assert code in line and str(scenario) in line, line


def test_the_scenario_without_the_control_character_is_accepted(tmp_path):
    """The files above differ from a valid scenario only by their character."""
    scenario = _scenario_with(tmp_path, ' ')
    result = _rig_check('--scenario', str(scenario))
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize('name, character, code', CONTROL_CHARACTERS, ids=[c[0] for c in CONTROL_CHARACTERS])
def test_a_control_character_in_a_parameter_file_is_one_line(tmp_path, name, character, code):
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    text = (config / 'plant.yaml').read_text()
    (config / 'plant.yaml').write_text(text.replace('ros__parameters:', f'ros__parameters:  # x{character}y', 1))
    line = _one_error_line(_rig_check('--scenario', 'case1', '--config-dir', str(config)), 'check: error:', 2)
    assert code in line and 'plant.yaml' in line, line


def test_run_rig_refuses_a_control_character_in_one_line_without_a_traceback(tmp_path):
    """Before: exit 2, but with the ReaderError's traceback on stderr."""
    scenario = _scenario_with(tmp_path, '\x00')
    result = _run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), '--scenario', str(scenario), '--bag',
                   str(tmp_path / 'bag')])
    line = _one_error_line(result, 'run_rig.sh: error:', 2)
    assert 'U+0000' in line and not (tmp_path / 'bag').exists() and not (tmp_path / 'bag.logs').exists()


# ------------------------------------------------------------ non-regular files
@pytest.mark.parametrize('kind', ['a FIFO', 'a character device', 'a directory'])
def test_a_non_regular_scenario_is_refused_before_it_is_read(tmp_path, kind):
    """Before: rig_check and `ehra sim` blocked forever on the FIFO (no writer ever came)."""
    path = _special_files(tmp_path)[kind]
    for result, prefix in ((_rig_check('--scenario', str(path)), 'check: error:'),
                           (_ehra_sim(path), 'ehra sim: error:')):
        line = _one_error_line(result, prefix, 2)
        assert str(path) in line and kind.split()[-1].lower() in line.lower() and 'not a regular file' in line, line


def test_a_fifo_as_a_parameter_file_is_refused(tmp_path):
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    (config / 'fdi.yaml').unlink()
    os.mkfifo(config / 'fdi.yaml')
    line = _one_error_line(_rig_check('--scenario', 'case1', '--config-dir', str(config)), 'check: error:', 2)
    assert 'fdi.yaml' in line and 'FIFO' in line, line


@pytest.fixture
def bag_with_a_fifo(tmp_path):
    """A closed bag whose .mcap file is a FIFO (the metadata names it)."""
    bag = known.write_known_run(tmp_path / 'run', 'pidc')
    (mcap,) = bag.glob('*.mcap')
    mcap.unlink()
    os.mkfifo(mcap)
    return bag, mcap


def test_every_bag_reader_refuses_a_fifo_mcap_before_reading_it(bag_with_a_fifo, tmp_path):
    """Before: `ehra analyze` blocked forever opening the FIFO."""
    bag, mcap = bag_with_a_fifo
    ehra = [sys.executable, '-m', 'ehra_ros.cli']
    for verb, args in (('analyze', [str(bag)]), ('replay-fdi', [str(bag), str(tmp_path / 'out')])):
        line = _one_error_line(_run([*ehra, verb, *args]), f'ehra {verb}: error:', 1)
        assert str(mcap) in line and 'FIFO' in line, line
    assert not (tmp_path / 'out').exists()
    # The player's bag source, in a process of its own (a hang is then cut at the bound).
    player = _run([sys.executable, '-c', 'import sys\nfrom ehra_ros.offline.playback import BagSource, PlaybackError\n'
                   'try:\n    BagSource(sys.argv[1], [], [], {})\nexcept PlaybackError as exc:\n'
                   '    sys.exit(f"player: error: {exc}")', str(bag)])
    line = _one_error_line(player, 'player: error:', 1)
    assert str(mcap) in line and 'FIFO' in line, line
    (bag / 'metadata.yaml').unlink()   # an unclosed bag: the reindex reads its .mcap
    line = _one_error_line(_run([*ehra, 'bag', 'reindex', str(bag)]), 'ehra bag reindex: error:', 1)
    assert 'FIFO' in line, line


def test_a_fifo_metadata_is_refused(tmp_path):
    bag = known.write_known_run(tmp_path / 'run', 'pidc')
    (bag / 'metadata.yaml').unlink()
    os.mkfifo(bag / 'metadata.yaml')
    line = _one_error_line(_run([sys.executable, '-m', 'ehra_ros.cli', 'analyze', str(bag)]), 'ehra analyze: error:', 1)
    assert 'metadata.yaml' in line and 'FIFO' in line, line


# ------------------------------------------------------------ content never echoed
def test_a_foreign_file_as_a_scenario_is_refused_without_quoting_it(tmp_path):
    """Before: `unknown key(s) daemon:*:19000:..., root:$6$...` listed the file's lines."""
    shadow = tmp_path / 'shadow'
    shadow.write_text(SHADOW_TEXT)
    for result, prefix in ((_rig_check('--scenario', str(shadow)), 'check: error:'),
                           (_ehra_sim(shadow), 'ehra sim: error:')):
        line = _one_error_line(result, prefix, 2)
        assert 'not a scenario file' in line, line
        assert not [secret for secret in SHADOW_SECRETS if secret in line], line


def test_a_foreign_file_as_a_parameter_file_is_refused_without_quoting_it(tmp_path):
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    # A shadow line as a parameter name (before: `unknown parameter(s) rootuser$6$...` quoted it).
    (config / 'controller.yaml').write_text('/**:\n  ros__parameters:\n    rootuser$6$Zq0secretsalt$Hq3hashhashhash: 1\n')
    line = _one_error_line(_rig_check('--scenario', 'case1', '--config-dir', str(config)), 'check: error:', 2)
    assert 'controller.yaml' in line and not [secret for secret in SHADOW_SECRETS if secret in line], line


def test_a_typo_in_a_scenario_key_is_still_named(tmp_path):
    """The rule hides a foreign file's content, not the name of a mistyped key of ours."""
    scenario = tmp_path / 'typo.yaml'
    scenario.write_text((CONFIG / 'scenarios' / 'case1.yaml').read_text() + 'durration_s: 3\n')
    line = _one_error_line(_rig_check('--scenario', str(scenario)), 'check: error:', 2)
    assert 'durration_s' in line, line


# ------------------------------------------------------------ the plant
@pytest.mark.graph
def test_the_plant_refuses_bad_scenario_files_in_one_line(tmp_path, ros_domain_id):
    """`plant -p scenario:=FILE` with a foreign file, a control character, a FIFO: exit 2, one
    error line, no traceback, nothing of the foreign file quoted (before: its keys listed, a
    ReaderError traceback, a hang on the FIFO)."""
    shadow = tmp_path / 'shadow'
    shadow.write_text(SHADOW_TEXT)
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)
    nul = _scenario_with(tmp_path, '\x00')
    for scenario, expected in ((shadow, 'not a scenario file'), (nul, 'U+0000'), (fifo, 'FIFO')):
        result = _run([sys.executable, '-m', 'ehra_ros.nodes.plant_node', '--ros-args', '--params-file',
                       str(CONFIG / 'rig.yaml'), '--params-file', str(CONFIG / 'plant.yaml'), '-p',
                       f'scenario:={scenario}', '-p', 'recording:=false'])
        assert result.returncode == 2, (scenario, result.stderr)
        assert 'Traceback' not in result.stderr, result.stderr
        errors = [line for line in result.stderr.splitlines() if 'error' in line.lower()]
        assert errors and expected in errors[-1], result.stderr
        assert not [secret for secret in SHADOW_SECRETS if secret in result.stderr], result.stderr
