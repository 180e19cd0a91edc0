"""A node's life cycle: the executor, and :func:`run_node`, the body of every node's ``main()``.

Node protocol understood by :func:`run_node` (all optional attributes):

``finalize()``
    called exactly once after spinning stops (signal, self-requested stop or
    context shutdown), while the ROS context is still valid, so a node may
    still publish a last message or close files.
``shutdown_requested`` (bool)
    a node sets it to ``True`` (e.g. from a callback) to stop spinning by itself;
    :func:`request_shutdown` does that and sets the exit code.
``exit_code`` (int)
    process exit code returned by :func:`run_node` (default 0).
``exit_report()`` (-> list of str)
    lines printed to stderr at exit (what the node dropped, say).
``stop_signal`` (int or None)
    set by :func:`run_node` to the signal number (SIGINT, SIGTERM) that stopped the
    node, before ``finalize()`` runs.

Works with rclpy 7.1.x (ROS 2 Jazzy) from apt (Python 3.12) and from the PyPI
wheels (``ros-jazzy-rclpy``).
"""

from __future__ import annotations

import os
import resource
import signal
import sys
import threading
import time
import traceback
from typing import Callable, List, Optional, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .node_reports import resource_line
from .parameters import ParameterError

try:  # rclpy >= 7.1 (Jazzy) ships the C++ events executor as "experimental".
    from rclpy.experimental.events_executor import EventsExecutor as _EventsExecutor
except ImportError:  # pragma: no cover - older rclpy
    _EventsExecutor = None

EVENTS_EXECUTOR_AVAILABLE = _EventsExecutor is not None

def make_executor(kind: str = 'auto', context=None):
    """Return an executor.

    Args:
        kind: ``'auto'`` (events executor if importable, else single-threaded),
            ``'events'`` (raise if unavailable) or ``'default'``
            (``SingleThreadedExecutor``).
        context: rclpy context, default context if ``None``.
    """
    if kind not in ('auto', 'events', 'default'):
        raise ValueError(f"executor kind must be 'auto', 'events' or 'default', not {kind!r}")
    if kind in ('auto', 'events') and _EventsExecutor is not None:
        return _EventsExecutor(context=context)
    if kind == 'events':
        raise RuntimeError('rclpy.experimental.events_executor is not available in this rclpy')
    return SingleThreadedExecutor(context=context)


def request_shutdown(node: Node, exit_code: int = 0) -> None:
    """Ask :func:`run_node` to stop spinning ``node`` and exit with ``exit_code``."""
    node.exit_code = exit_code
    node.shutdown_requested = True


#: How often (s) the spin loop comes back to Python to look at the stop flags.
#: Only bounds the reaction time to a signal; callbacks are served immediately.
_SPIN_POLL_PERIOD_S = 0.1


#: How long a stopping node waits for its reliable samples to be acknowledged [s].
ACK_TIMEOUT_S = 2.0


def wait_for_acknowledgements(node: Node, timeout_s: float = ACK_TIMEOUT_S) -> List[str]:
    """Block until every reliable sample this node published is acknowledged.

    A process that exits right after publishing takes its DDS writer history with it:
    a subscriber that lags (the recorder) would never receive the last samples.  One
    deadline covers all publishers, and publishers without subscribers are skipped, so a
    reader that already left costs at most ``timeout_s`` once.  Returns the topics whose
    samples were still unacknowledged at the deadline (a reader died, hangs or is being
    repaired): empty when every subscriber has everything.
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    unacknowledged = []
    for publisher in list(node.publishers):
        try:
            if publisher.get_subscription_count() == 0:
                continue
            remaining = max(deadline - time.monotonic(), 0.0)
            if not publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9))):
                unacknowledged.append(publisher.topic_name)
        except Exception:  # noqa: BLE001 - context already shut down
            unacknowledged.append(publisher.topic_name)
    return unacknowledged


#: Wall time [s] the DDS teardown of a stopping node may take (destroy_node, rclpy shutdown).
TEARDOWN_TIMEOUT_S = 5.0
#: A teardown slower than this [s] is said on the node's log.
SLOW_TEARDOWN_S = 1.0


def say(text: str) -> None:
    """One line to stderr that never raises: when the log cannot be written (its disk is full,
    the bag's disk say) the node still exits with its own status, not with an exception."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        try:
            sys.stderr = open(os.devnull, 'w')  # and no failing flush at interpreter exit
        except OSError:
            pass


def _bounded_teardown(node: Node, exit_code: int) -> None:
    """destroy_node and rclpy.try_shutdown, but never a hang: by then the node has finalized,
    its samples were acknowledged (or it said which were not) and it printed its figures, so
    if the teardown does not return within TEARDOWN_TIMEOUT_S (seen about once in 50 runs,
    more often after a peer was SIGSTOPped: Fast DDS waits on a participant's shared memory)
    the process exits with its exit code, saying so.  The OS frees what DDS held, except
    shared-memory files in /dev/shm, which Fast DDS reclaims when it next starts."""
    def teardown() -> None:
        try:
            node.destroy_node()
            rclpy.try_shutdown()
        except Exception:  # noqa: BLE001 - context already gone
            pass

    name = node.get_name()  # before the teardown: the handle may be locked by it
    worker = threading.Thread(target=teardown, name='dds-teardown', daemon=True)
    started = time.monotonic()
    worker.start()
    worker.join(TEARDOWN_TIMEOUT_S)
    if worker.is_alive():
        say(f'[{name}] DDS teardown did not return within {TEARDOWN_TIMEOUT_S} s: exiting '
            f'with status {exit_code} without it')
        os._exit(exit_code)
    took_s = time.monotonic() - started
    if took_s > SLOW_TEARDOWN_S:   # said: it usually takes ~0.05 s, and run_rig.sh's stop bound counts it
        say(f'[{name}] DDS teardown took {took_s:.1f} s')


def run_node(node_factory: Callable[[], Node], args: Optional[Sequence[str]] = None, *,
             executor_kind: str = 'auto') -> int:
    """Run one node until SIGINT/SIGTERM, its own request, or context shutdown.

    Use as ``def main(args=None): sys.exit(run_node(MyNode, args))``.

    Steps: ``rclpy.init`` (with rclpy's own signal handlers *off*), create the
    node, spin it with :func:`make_executor`, and on SIGINT or SIGTERM (same
    path) stop spinning, call ``node.finalize()`` exactly once (if defined),
    destroy the node and ``rclpy.try_shutdown()``.

    rclpy's own handlers are not used because, with rclpy 7.1.6, a SIGINT or
    SIGTERM delivered while ``EventsExecutor.spin()`` runs shuts the context
    down but leaves ``spin()`` busy-looping forever (measured); and they
    shut the context down before ``finalize()`` could publish anything.

    Returns:
        Process exit code: 2 if the node could not be created (bad parameter,
        missing file, ...), 1 if a callback raised, else ``node.exit_code``
        (default 0).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    factory_name = getattr(node_factory, 'NODE_NAME', None) or getattr(
        node_factory, '__name__', 'node')
    try:
        node = node_factory()
    except ParameterError as error:
        say(f'{error.node_name}: error: {error}')
        rclpy.try_shutdown()
        return 2
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        say(f'{factory_name}: error: {error}')
        rclpy.try_shutdown()
        return 2

    stop_signal = threading.Event()

    def on_signal(signum, _frame):
        if stop_signal.is_set():
            return  # already shutting down; finalize() must be allowed to finish
        node.stop_signal = signum  # finalize() may turn it into an exit code (e.g. 128 + signum)
        stop_signal.set()

    previous_handlers = {sig: signal.signal(sig, on_signal)
                         for sig in (signal.SIGINT, signal.SIGTERM)}
    executor = make_executor(executor_kind)
    exit_code = 0
    try:
        executor.add_node(node)
        context = node.context
        while (not stop_signal.is_set() and not getattr(node, 'shutdown_requested', False)
               and context.ok()):
            executor.spin_once(timeout_sec=_SPIN_POLL_PERIOD_S)
    except Exception:  # noqa: BLE001 - a callback raised: report, still finalize
        traceback.print_exc()
        exit_code = 1
    finally:
        finalize = getattr(node, 'finalize', None)
        if callable(finalize):
            try:
                finalize()
            except Exception:  # noqa: BLE001
                traceback.print_exc()
                exit_code = 1
        try:
            executor.shutdown()
        except Exception:  # noqa: BLE001 - already shut down
            pass
        exit_report = getattr(node, 'exit_report', None)
        for line in (exit_report() if callable(exit_report) else []):
            say(f'[{node.get_name()}] {line}')
        unacknowledged = wait_for_acknowledgements(node)
        if unacknowledged:  # said, never silent: a subscriber (the recorder) may miss these samples
            say(f'[{node.get_name()}] samples not acknowledged within {ACK_TIMEOUT_S} s on '
                f"{', '.join(unacknowledged)}: a subscriber may not have received them")
        # Peak memory and CPU time, for users and for `ehra bench` (which reads them from the
        # node logs, ehra_ros.ros.node_reports); nodes that set ``ready_cpu_s`` at the end of their
        # start-up also get the CPU time spent after it (the stepping, for the graph's nodes).
        usage = resource.getrusage(resource.RUSAGE_SELF)
        ready = getattr(node, 'ready_cpu_s', None)
        say(resource_line(node.get_name(), usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime,
                          None if ready is None else time.process_time() - ready))
        _bounded_teardown(node, exit_code if exit_code else int(getattr(node, 'exit_code', 0) or 0))
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
    if exit_code == 0:
        exit_code = int(getattr(node, 'exit_code', 0) or 0)
    return exit_code


def steady_clock():
    """Wall-time clock for start-up timers (node timers would follow /clock otherwise)."""
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
