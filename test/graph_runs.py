"""Graph runs for the tests of this directory's newer files: run_rig.sh and helper processes
on a domain of their own, with bounded reads of their output, and every process they started
stopped even when the test fails (``with GraphRun(...) as run:``; ``Helper`` likewise)."""
from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ehra_ros.ros.dds_env import localhost_ros_env

from helpers import processes_on_domain

ROOT = Path(__file__).resolve().parents[1]
RUN_RIG = ROOT / 'scripts' / 'run_rig.sh'
#: run_rig.sh gives each node 20 s (the recorder 30 s) to stop on SIGINT.
SCRIPT_STOP_S = 60.0


class _Lines:
    """A child's stream read on a daemon thread into (monotonic time, line) pairs."""

    def __init__(self, stream):
        self.lines: list[tuple[float, str]] = []
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            entry = (time.monotonic(), line.rstrip('\n'))
            self.lines.append(entry)
            self._queue.put(entry)
        self._queue.put(None)

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """True once a line holds ``text`` (also one read before); False at EOF or timeout."""
        if any(text in line for _, line in self.lines):
            return True
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                entry = self._queue.get(timeout=remaining)
            except queue.Empty:
                return False
            if entry is None:
                return False
            if text in entry[1]:
                return True
        return False

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout=timeout_s)

    @property
    def text(self) -> str:
        return '\n'.join(line for _, line in self.lines)


def _stop_domain(domain_id: int) -> None:
    """SIGKILL whatever is left on ``domain_id`` (this test's processes only: the domain is its own)."""
    for pid in processes_on_domain(domain_id):
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class GraphRun:
    """scripts/run_rig.sh ``args`` with ``--bag bag`` on ``domain_id``."""

    def __init__(self, bag: Path, domain_id: int, *args: str, env: dict | None = None):
        self.bag, self.domain_id = Path(bag), domain_id
        self.logs = Path(f'{bag}.logs')
        environment = dict(localhost_ros_env(domain_id), EHRA_VENV_READY='1', **(env or {}))
        self.process = subprocess.Popen(['bash', str(RUN_RIG), '--bag', str(bag), *args], env=environment,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                        text=True)
        self._stderr = _Lines(self.process.stderr)
        self._stdout = _Lines(self.process.stdout)
        self.returncode: int | None = None

    def __enter__(self) -> 'GraphRun':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def log(self, node: str) -> str:
        path = self.logs / f'{node}.log'
        return path.read_text(errors='replace') if path.exists() else ''

    def wait_log(self, node: str, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log(node):
                return True
            if self.process.poll() is not None:
                return text in self.log(node)
            time.sleep(0.02)
        return False

    def finish(self, timeout_s: float = 120.0) -> int:
        """run_rig.sh's exit status once it ends by itself (AssertionError after ``timeout_s``)."""
        try:
            self.returncode = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'run_rig.sh did not end within {timeout_s} s:\n{self.stderr}') from None
        self._stderr.join(5)
        self._stdout.join(5)
        return self.returncode

    def close(self) -> None:
        """Stop the script if it still runs (SIGINT: it stops its nodes), then anything left."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=SCRIPT_STOP_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        _stop_domain(self.domain_id)

    @property
    def stderr(self) -> str:
        return self._stderr.text

    @property
    def stdout(self) -> str:
        return self._stdout.text


class Helper:
    """A Python helper process (a rogue, a probe) on ``domain_id``; ``ready`` is the line it prints
    once its endpoints exist."""

    def __init__(self, domain_id: int, *argv: str, ready: str = 'ready', timeout_s: float = 30.0):
        self.domain_id = domain_id
        self.process = subprocess.Popen([sys.executable, *argv], env=localhost_ros_env(domain_id),
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                        text=True, start_new_session=True)
        self.output = _Lines(self.process.stdout)
        self.errors = _Lines(self.process.stderr)
        if not self.output.wait_for(ready, timeout_s):
            self.close()
            raise AssertionError(f'{argv} did not get ready within {timeout_s} s:\n{self.errors.text}')

    def __enter__(self) -> 'Helper':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)
