"""The README's numbers are the output of the commands that produce them (ehra_ros.cli.readme_sections).

Every generated section is regenerated and compared with README.md character for character: a
change of a gain, a law or a metric that moves a printed digit fails here, and the README and
the code then change together in one commit (`ehra readme --update SECTION`).  The cheap
sections run in the default suite (the paper table from the session's shared runs); the studies
(minutes) with EHRA_SLOW_TESTS=1.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ehra_ros.cli import readme_sections, section_digests
from ehra_ros.cli.readme_sections import SECTIONS, difference

REPO = Path(__file__).resolve().parents[1]
CHEAP = [s.name for s in SECTIONS.values() if s.cost == 'cheap']
SLOW = [s.name for s in SECTIONS.values() if s.cost == 'slow']


def _assert_fresh(name: str, fresh: str):
    diff = difference(name, fresh)
    assert not diff, (f'README.md section {name!r} differs from fresh output (if meant: '
                      f'`{SECTIONS[name].command}` and commit the README with the change):\n{diff}')


def test_every_section_has_its_markers_in_the_readme():
    for name in SECTIONS:
        readme_sections.read_section(name)      # raises if a marker is missing
    assert set(CHEAP) >= {'contract', 'paper-table', 'stability-margins'}


def test_the_paper_table_at_1_ms_is_the_printed_one(paper_runs):
    """All 15 rows at their printed digits (L2, rec, first flag, flag rises, max |u|), the
    detection range, the switching window's share of the L2 and flow_ftc's figures."""
    _assert_fresh('paper-table', readme_sections.render_paper_table(paper_runs))


@pytest.mark.parametrize('name', [n for n in CHEAP if n != 'paper-table'])
def test_cheap_section_is_fresh(name):
    _assert_fresh(name, SECTIONS[name].render())


@pytest.mark.slow
@pytest.mark.parametrize('name', SLOW)
def test_slow_section_is_fresh(name):
    _assert_fresh(name, SECTIONS[name].render())


def test_a_stale_section_is_reported_with_a_diff_and_update_rewrites_it(tmp_path):
    readme = tmp_path / 'README.md'
    start, end = readme_sections.markers('stability-margins')
    readme.write_text(f'intro\n{start}\nold text 3.05\n{end}\ntail\n')
    fresh = readme_sections.render_stability_margins()
    diff = difference('stability-margins', fresh, readme)
    assert '-old text 3.05' in diff and f'+{fresh}' in diff
    readme_sections.replace_section('stability-margins', fresh, readme)
    assert difference('stability-margins', fresh, readme) == ''
    assert readme.read_text() == f'intro\n{start}\n{fresh}\n{end}\ntail\n'


def test_cli_check_exits_0_when_fresh_and_names_unknown_sections():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')]))
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'readme', 'stability-margins', 'contract'],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'up to date: stability-margins, contract' in done.stdout
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'readme', '--check', 'contract'], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)   # as the README says it
    assert done.returncode == 0 and 'up to date: contract' in done.stdout, done.stdout + done.stderr
    done = subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'readme', 'no-such-section'], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.count('\n') == 1 and 'no-such-section' in done.stderr


@pytest.mark.parametrize('name', sorted(section_digests.DIGESTS))
def test_slow_section_digest_is_the_pinned_one(name):
    """The default suite's check of a slow section: its study code on a few short runs gives the
    pinned text (a law, gain or metric change that moves the section moves this too)."""
    fresh = section_digests.DIGESTS[name]().rstrip('\n') + '\n'
    pinned = section_digests.pinned(name)
    assert fresh == pinned, (f'the digest of slow section {name!r} differs from '
                             f'{section_digests.digest_path(name).relative_to(REPO)} (if meant: `ehra readme --update '
                             f'{name}` with EHRA_SLOW_TESTS-scale runs, or `ehra readme --update-digests {name}` after '
                             f'checking the section itself)')


def test_every_slow_section_has_a_digest():
    assert set(section_digests.DIGESTS) == set(SLOW)


def test_the_suite_time_block_is_made_from_a_ci_log_and_refuses_a_failed_or_foreign_one():
    log = ('== tests, part 1 of 2: all but the timing tests, 2 at a time\n'
           '610 passed, 9 deselected in 351.20s (0:05:51)\n'
           '== tests, part 2 of 2: the timing tests, one at a time\n'
           '28 passed, 591 deselected in 150.02s (0:02:30)\n'
           '== tests: part 1 passed in 352 s, part 2 passed in 151 s\n')
    slow_first = ('== tests, part 1 of 2: ...\n2 passed, 700 deselected in 90.0s\n'
                  '== tests: part 1 passed in 91 s, part 2 no tests selected in 3 s\n')
    block = readme_sections.render_suite_time(slow_first + log, date='2026-12-23')
    assert 'part 1 (610 passed, 9 deselected) 352 s' in block and '(28 passed, 591 deselected) 151 s' in block
    assert '8 min 23 s of tests' in block and '2026-12-23' in block
    with pytest.raises(ValueError, match='did not pass'):
        readme_sections.render_suite_time(log.replace('part 2 passed in', 'part 2 FAILED (pytest status 1) in'))
    with pytest.raises(ValueError, match='not the output'):
        readme_sections.render_suite_time('hello\n')
    readme_sections.read_section('suite-time')      # the README has the block
