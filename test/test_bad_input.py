"""Bad input to the offline tools (issue 14): `ehra analyze`, `ehra replay-fdi`, the player's bag
source and `ehra bag reindex` give one error line or skip and count, never a traceback; a full
disk names the bag and says "No space left on device"."""
from __future__ import annotations

import errno
import math
import random
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import cdr, contract
from ehra_ros.offline.bag_analysis import read_bag, run_metrics
from ehra_ros.cli.main import main as ehra_main
from ehra_ros.offline.playback import BagSource, PlaybackError

import synthetic_bags as known

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def good_bag(tmp_path_factory):
    return known.write_known_run(tmp_path_factory.mktemp('good') / 'case2_pidc', 'pidc')


def _one_error_line(capsys, prefix: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(prefix) and 'Traceback' not in err[0], err
    return err[0]


def _copy(good_bag: Path, tmp_path: Path, name: str) -> Path:
    copy = tmp_path / name
    shutil.copytree(good_bag, copy)
    return copy


# ------------------------------------------------------------------ not a bag, garbage metadata
def test_analyze_of_a_file_is_an_error_not_a_skip(tmp_path, good_bag, capsys):
    text = tmp_path / 'notes.txt'
    text.write_text('not a bag')
    assert ehra_main(['analyze', str(text)]) == 1
    assert 'is a file, not a bag' in _one_error_line(capsys, 'ehra analyze: error: ')
    assert ehra_main(['analyze', str(good_bag / f'{good_bag.name}.mcap')]) == 1
    assert f'its bag is the directory {good_bag}' in _one_error_line(capsys, 'ehra analyze: error: ')
    log = tmp_path / 'case3_abtsmc.run.log'   # what a glob over a paper-table directory also matches
    log.write_text('log')
    assert ehra_main(['analyze', str(log), str(good_bag)]) == 0
    assert 'skipping' in capsys.readouterr().err


METADATA = {
    'not_yaml': b': : [\n',
    'a_list': b'- 1\n- 2\n',
    'empty': b'',
    'no_version': b'rosbag2_bagfile_information: {}\n',
    'alias_bomb': b'a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n'
                  b'rosbag2_bagfile_information: [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n',
    'not_utf8': b'rosbag2_bagfile_information:\n  version: \xff\xfe\n',
    'duplicate_key': b'rosbag2_bagfile_information: {version: 9}\nrosbag2_bagfile_information: {version: 8}\n',
}


@pytest.mark.parametrize('case', sorted(METADATA))
def test_garbage_metadata_is_one_error_line_in_every_tool(tmp_path, good_bag, capsys, case):
    bag = _copy(good_bag, tmp_path, case)
    (bag / 'metadata.yaml').write_bytes(METADATA[case])
    assert ehra_main(['analyze', str(bag)]) == 1
    line = _one_error_line(capsys, 'ehra analyze: error: ')
    assert str(bag) in line
    with pytest.raises(PlaybackError) as raised:
        BagSource(bag, [], [], {})
    assert str(bag) in str(raised.value) and '\n' not in str(raised.value)
    assert ehra_main(['replay-fdi', str(bag), str(tmp_path / 'out')]) == 1
    assert str(bag) in _one_error_line(capsys, 'ehra replay-fdi: error: ')
    assert not (tmp_path / 'out').exists()


def test_reindex_of_a_file_or_a_closed_bag_is_one_error_line(tmp_path, good_bag, capsys):
    text = tmp_path / 'file.txt'
    text.write_text('x')
    assert ehra_main(['bag', 'reindex', str(text)]) == 1
    assert 'is a file, not a bag' in _one_error_line(capsys, 'ehra bag reindex: error: ')
    assert ehra_main(['bag', 'reindex', str(good_bag)]) == 1
    assert 'already closed' in _one_error_line(capsys, 'ehra bag reindex: error: ')


# ------------------------------------------------------------------ malformed messages
def _rewrite(good_bag: Path, path: Path, topic: str, mutate, extra=None) -> None:
    """``good_bag`` with the first message of ``topic`` after 0.5 s replaced by ``mutate(raw)``
    and, with ``extra`` = (log time, raw), one more message of ``topic`` at its end."""
    with Reader(good_bag) as reader:
        connections = list(reader.connections)
        messages = [(c, t, bytes(raw)) for c, t, raw in reader.messages()]
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data('ehra.contract_version', str(contract.CONTRACT_VERSION))
    writer.open()
    ids = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                                       serialization_format='cdr', offered_qos_profiles=c.ext.offered_qos_profiles)
           for c in connections}
    done = False
    for connection, stamp, raw in messages:
        if connection.topic == topic and not done and (stamp > 500_000_000 or topic == contract.RUN_INFO):
            raw, done = mutate(raw), True
        writer.write(ids[connection.id], stamp, raw)
    if extra is not None:
        writer.write(next(ids[c.id] for c in connections if c.topic == topic), *extra)
    writer.close()


def _stamped(sec: int):
    return lambda raw: raw[:4] + struct.pack('<iI', sec, 0) + raw[12:]


MUTATIONS = {
    'empty': lambda raw: b'',
    'truncated': lambda raw: raw[:len(raw) // 2],
    'random_bytes': lambda raw: bytes(random.Random(len(raw)).randrange(256) for _ in raw),
    'stamp_in_year_2038': _stamped(2**31 - 1),   # the analysis once allocated 4.7 TiB for it
    'negative_stamp': _stamped(-5),
}
MUTATED_TOPICS = (contract.VALVE_COMMAND, contract.MEASURED_JOINT_STATE, contract.TRUTH_FAULTS, contract.RUN_INFO)


@pytest.mark.parametrize('mutation', sorted(MUTATIONS))
@pytest.mark.parametrize('topic', MUTATED_TOPICS)
def test_a_malformed_message_is_skipped_counted_and_the_bag_analysed(tmp_path, good_bag, capsys, topic, mutation):
    bag = tmp_path / 'mutated'
    _rewrite(good_bag, bag, topic, MUTATIONS[mutation])
    assert ehra_main(['analyze', str(bag)]) == 0
    err = capsys.readouterr().err
    assert f'malformed messages skipped: {topic}: 1' in err, err
    # The run is analysed whole: one bad message costs at most its own step, never the rest
    # (a malformed /ehra/truth/faults message once cut the metrics to the first 51 of 300 steps).
    good, mutated = run_metrics(read_bag(good_bag)), run_metrics(read_bag(bag))
    assert mutated.samples == known.STEPS
    assert mutated.l2_error_deg == pytest.approx(good.l2_error_deg, rel=0.01)
    if topic != contract.RUN_INFO:   # (the lost announcement is the injector's: the fault onset is unknown)
        assert mutated.detection_time_s == good.detection_time_s
    source = BagSource(bag, [], [], {})
    played = sum(1 for _ in source.messages())
    source.close()
    with Reader(good_bag) as reader:
        total = sum(1 for _ in reader.messages())
    # A stamp outside the run is well-formed for the player (it replays the bag as recorded);
    # on a headerless type the same bytes break the layout.
    stamp_only = mutation in ('stamp_in_year_2038', 'negative_stamp') and contract.topic(topic).stamp == contract.STAMP_HEADER
    assert played == total - (0 if stamp_only else 1)
    assert source.malformed == ({} if stamp_only else {topic: 1})


def test_a_stamp_off_the_control_grid_or_a_second_message_for_a_step_is_skipped(tmp_path, good_bag):
    bag = tmp_path / 'shifted'
    # The command of step 51 (t = 0.51 s) stamped 0.3 periods after its own step: no sample
    # time of this run (bag_analysis.GRID_TOLERANCE is 1 % of a period), so it is skipped and
    # the step takes the previous command.
    _rewrite(good_bag, bag, contract.VALVE_COMMAND,
             lambda raw: raw[:4] + struct.pack('<iI', 0, 513_000_000) + raw[12:])
    run, good = read_bag(bag), read_bag(good_bag)
    assert any(f'{contract.VALVE_COMMAND}: 1' in note for note in run.notes), run.notes
    assert run_metrics(run).samples == known.STEPS
    assert any(f'{bag_analysis.COMMAND}: 1 step(s) without a message took the previous value' in note
               for note in run.notes), run.notes
    assert not run.present[bag_analysis.COMMAND][51] and math.isnan(run.series[bag_analysis.COMMAND][51])
    # A second, well-formed command for step 51 (9.9 V), recorded after the first: the first is kept.
    second = tmp_path / 'second'
    extra = cdr.encode_joint_state(510_000_000, contract.FRAME_ID, (contract.VALVE_JOINT,), effort=(9.9,))
    _rewrite(good_bag, second, contract.VALVE_COMMAND, lambda raw: raw, extra=(510_000_000, extra))
    twice = read_bag(second)
    assert twice.series[bag_analysis.COMMAND][51] == good.series[bag_analysis.COMMAND][51] != 9.9
    assert any(f'{contract.VALVE_COMMAND}: 1' in note for note in twice.notes), twice.notes


# ------------------------------------------------------------------ disk full
def test_reindex_on_a_full_disk_says_so_and_changes_nothing(tmp_path, good_bag, capsys, monkeypatch):
    from ehra_ros.offline import bag_writer

    bag = _copy(good_bag, tmp_path, 'killed')
    (bag / 'metadata.yaml').unlink()   # as a SIGKILLed recorder leaves it
    before = sorted(p.name for p in bag.iterdir())

    def full(*_args, **_kwargs):
        raise OSError(errno.ENOSPC, 'No space left on device')
    monkeypatch.setattr(bag_writer.BagWriter, 'write', full)
    assert ehra_main(['bag', 'reindex', str(bag)]) == 1
    line = _one_error_line(capsys, 'ehra bag reindex: error: ')
    assert 'No space left on device' in line and str(bag) in line
    assert sorted(p.name for p in bag.iterdir()) == before
    assert not list(tmp_path.glob('.killed.reindex-*'))   # the staging copy is gone


def _unshare_tmpfs_available() -> bool:
    if not shutil.which('unshare'):
        return False
    probe = subprocess.run(['unshare', '-rm', 'sh', '-c', 'mount -t tmpfs -o size=64k tmpfs /mnt'],
                           capture_output=True, timeout=20)
    return probe.returncode == 0


@pytest.mark.graph
@pytest.mark.skipif(not _unshare_tmpfs_available(),
                    reason='optional: needs unshare -rm and a tmpfs mount (user namespaces)')
def test_disk_full_during_a_run_names_the_bag_and_the_others_stop_cleanly(tmp_path):
    """The bag (and its logs) on a 300 kB tmpfs in a private mount namespace: the recorder's
    first chunk does not fit."""
    from ehra_ros.ros.dds_env import localhost_ros_env, pick_free_domain_id

    mount = tmp_path / 'small_disk'
    mount.mkdir()
    bag = mount / 'bag'
    script = (f'mount -t tmpfs -o size=300k tmpfs {mount} && '
              f'bash {ROOT / "scripts" / "run_rig.sh"} --case 1 --controller pid --duration 2 --bag {bag}; '
              f'echo "rig exit $?"; {sys.executable} -m ehra_ros.cli bag reindex {bag}; echo "reindex exit $?"')
    result = subprocess.run(['unshare', '-rm', 'sh', '-c', script], env=localhost_ros_env(pick_free_domain_id()),
                            capture_output=True, text=True, timeout=180)
    out, err = result.stdout, result.stderr
    assert 'rig exit 1' in out, out + err
    assert f'the recorder cannot write the bag {bag}: No space left on device' in err, err
    assert 'exited with' not in err and 'died' not in err, err   # the graph's clean stops are no failures
    assert 'reindex exit 1' in out, out + err
    reindex_errors = [line for line in err.splitlines() if line.startswith('ehra bag reindex: error: ')]
    assert len(reindex_errors) == 1 and 'No space left on device' in reindex_errors[0], err
    assert 'Traceback' not in err, err


# ------------------------------------------------------------------ run_rig.sh arguments
@pytest.mark.parametrize('args, message', [
    (['--duration', '1', '--bag'], '--bag needs a value'),
    (['--case'], '--case needs a value'),
    (['--bag', ''], "--bag needs a directory, got ''"),
    (['--config', ''], "--config needs a directory, got ''"),
])
def test_run_rig_refuses_an_option_without_value(args, message):
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_rig.sh'), *args], capture_output=True, text=True,
                            timeout=20)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f'run_rig.sh: error: {message}' +
                                                  (' (omit --bag for bags/<time>_<label>)' if 'directory' in message
                                                   and '--bag' in message else '')]



def test_a_second_announcement_of_a_role_is_noted_and_the_first_one_used(tmp_path):
    """Before: a fake /ehra/run_info made `ehra analyze` label an ABTSMC bag as flow_ftc."""
    path = known.write_known_run(tmp_path / 'abtsmc', 'abtsmc')
    fake = '{"node": "controller", "name": "flow_ftc", "contract_version": 2, "rig": {"control_period_s": 0.01}}'
    bag = tmp_path / 'fake_info'
    _rewrite(path, bag, contract.RUN_INFO, lambda raw: raw, extra=(5_000_000, _string_cdr(fake)))
    run = read_bag(bag)
    assert run.controller_name == 'abtsmc'
    assert any("FOREIGN run info: 2 different announcements of the controller ('abtsmc', then 'flow_ftc')" in note
               for note in run.notes), run.notes


def _string_cdr(text: str) -> bytes:
    data = text.encode()
    return b'\x00\x01\x00\x00' + struct.pack('<I', len(data) + 1) + data + b'\x00'


def test_a_player_with_every_topic_excluded_plays_nothing_and_no_clock_is_no_clock(good_bag, tmp_path):
    """rosbags reads every connection when given none: an empty selection must play nothing (it
    played the whole bag, then failed on the first topic it had not checked), and a bag without
    /clock has no sim time for the FDI replay (any header stamp was taken for one)."""
    from ehra_ros.offline.fdi_replay import FdiReplayError, last_clock_s

    with Reader(good_bag) as reader:
        everything = sorted({c.topic for c in reader.connections})
    source = BagSource(good_bag, [], everything, {})
    try:
        assert list(source.messages()) == []
    finally:
        source.close()
    from rosbags.typesys import Stores, get_typestore

    no_clock, typestore = tmp_path / 'no_clock', get_typestore(Stores.ROS2_JAZZY)
    with Reader(good_bag) as reader, Writer(no_clock, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        kept = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=typestore)
                for c in reader.connections if c.topic != contract.CLOCK}
        for connection, timestamp, raw in reader.messages():
            if connection.id in kept:
                writer.write(kept[connection.id], timestamp, raw)
    with pytest.raises(FdiReplayError, match='has no /clock'):
        last_clock_s(no_clock)
