"""Shared ROS 2 plumbing for every ehra_ros node.

What lives here (and nothing numerical):

* :func:`make_executor` -- the fastest executor available (rclpy's
  ``EventsExecutor`` when importable, else ``SingleThreadedExecutor``).
* :class:`ParameterSpec` / :func:`declare_parameters` -- declare a node's
  parameters with descriptors (description, numeric range) and validate the
  values, raising :class:`ParameterError` with one readable message.
* :func:`run_node` -- the body of every node's ``main()``: init, create,
  spin, clean shutdown on SIGINT *and* SIGTERM, ``finalize()`` once, exit code.
* QoS profiles used across the graph (:data:`STEP_QOS`,
  :data:`LATCHED_QOS`).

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

import math
import os
import resource
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterable, List, Optional, Sequence

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from .node_reports import resource_line

try:  # rclpy >= 7.1 (Jazzy) ships the C++ events executor as "experimental".
    from rclpy.experimental.events_executor import EventsExecutor as _EventsExecutor
except ImportError:  # pragma: no cover - older rclpy
    _EventsExecutor = None

__all__ = [
    'EVENTS_EXECUTOR_AVAILABLE',
    'EVENTS_QOS',
    'LATCHED_QOS',
    'LATCHED_READER_QOS',
    'ParameterError',
    'ParameterSpec',
    'STEP_QOS',
    'declare_parameters',
    'make_executor',
    'request_shutdown',
    'run_node',
]

EVENTS_EXECUTOR_AVAILABLE = _EventsExecutor is not None

# --------------------------------------------------------------------------- QoS
def _reliable_qos(depth: int, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    """Reliable, keep-last ``depth``: the shape of every profile below."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


#: Step topics (sensors, commands, estimates, truth): reliable, keep-last 10000.  The
#: lockstep consumers never hold more than one sample, but the recorder may lag the
#: graph; a reliable keep-last writer overwrites samples a reader has not acknowledged
#: yet, and the recorder's keep-all reader stops acknowledging when its own queue is
#: full, so this depth is what keeps "no message lost" true: 10 s of backlog at 1 kHz
#: (measured: three graphs at once on two cores, each recorder complete).
STEP_QOS = _reliable_qos(10000)

#: "Latched" topics (e.g. ``/ehra/run_info``): a late-joining subscriber that
#: also asks for transient_local gets the last message.
LATCHED_QOS = _reliable_qos(1, DurabilityPolicy.TRANSIENT_LOCAL)

#: Reader side of a latched topic with several publishers (every node announces on
#: ``/ehra/run_info``): depth 1 would keep only the last of the samples that arrive
#: together and drop the others.
LATCHED_READER_QOS = _reliable_qos(100, DurabilityPolicy.TRANSIENT_LOCAL)

#: Events (``/diagnostics``): reliable, a few messages deep (rare, must reach the recorder).
EVENTS_QOS = _reliable_qos(50)

#: The contract's QoS names (ehra_ros.contract.QOS_*) -> (publisher, subscriber) profiles.
QOS_BY_NAME = {'step': (STEP_QOS, STEP_QOS), 'latched': (LATCHED_QOS, LATCHED_READER_QOS),
               'events': (EVENTS_QOS, EVENTS_QOS)}

# --------------------------------------------------------------------- executor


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


# ------------------------------------------------------------------- parameters


class ParameterError(ValueError):
    """A parameter value is of the wrong type or out of its allowed range."""

    def __init__(self, node_name: str, parameter: str, value: Any, allowed: str):
        self.node_name = node_name
        self.parameter = parameter
        self.value = value
        self.allowed = allowed
        super().__init__(
            f"node '{node_name}': parameter '{parameter}' = {value!r} is invalid; "
            f'allowed: {allowed}')


@dataclass(frozen=True)
class ParameterSpec:
    """One node parameter.

    Attributes:
        name: parameter name.
        default: default value (its Python type is the parameter type unless
            ``type`` is given). ``float`` parameters accept integer overrides
            (``-p x:=5`` means 5.0).
        description: human-readable text incl. unit, shown by ``ros2 param describe``.
        min: inclusive lower bound (numeric parameters only), ``None`` = unbounded.
        max: inclusive upper bound (numeric parameters only), ``None`` = unbounded.
        type: ``float``, ``int``, ``bool``, ``str`` or ``list``; inferred from
            ``default`` when ``None``.
    """

    name: str
    default: Any
    description: str = ''
    min: Optional[float] = None
    max: Optional[float] = None
    type: Optional[type] = None

    @property
    def value_type(self) -> type:
        return self.type if self.type is not None else type(self.default)

    def allowed_text(self) -> str:
        """Describe the allowed values, e.g. ``float in [0.0, 10.0]``."""
        kind = self.value_type.__name__
        if self.min is None and self.max is None:
            return f'any {kind}'
        low = '-inf' if self.min is None else repr(self.value_type(self.min))
        high = 'inf' if self.max is None else repr(self.value_type(self.max))
        return f'{kind} in [{low}, {high}]'


_INT64_MAX = 2**63 - 1


def _descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=spec.name, description=spec.description)
    kind = spec.value_type
    if spec.min is not None or spec.max is not None:
        if kind is float:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-sys.float_info.max if spec.min is None else float(spec.min),
                to_value=sys.float_info.max if spec.max is None else float(spec.max),
                step=0.0)]
        elif kind is int:
            descriptor.integer_range = [IntegerRange(
                from_value=-_INT64_MAX if spec.min is None else int(spec.min),
                to_value=_INT64_MAX if spec.max is None else int(spec.max),
                step=0)]
        else:
            raise ValueError(f'parameter {spec.name!r}: min/max given for non-numeric type {kind}')
    return descriptor


def _value_is_valid(spec: ParameterSpec, value: Any) -> bool:
    kind = spec.value_type
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if math.isnan(value):
            return False
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return False
    elif kind is list:
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            return False  # rclpy returns array parameters as list or array.array
    elif not isinstance(value, kind):
        return False
    if spec.min is not None and value < spec.min:
        return False
    if spec.max is not None and value > spec.max:
        return False
    return True


def _widen_integer_override(node: Node, spec: ParameterSpec) -> None:
    """Turn an integer override of a float parameter (``-p x:=5``) into 5.0.

    rclpy would otherwise reject it with InvalidParameterTypeException.
    ``Node._parameter_overrides`` is the (private, but stable since Foxy)
    dict rclpy reads overrides from at declare time.
    """
    overrides = getattr(node, '_parameter_overrides', None)
    if spec.value_type is not float or not isinstance(overrides, dict):
        return
    override = overrides.get(spec.name)
    if override is not None and override.type_ == Parameter.Type.INTEGER:
        overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE, float(override.value))


def _override_value(node: Node, name: str) -> Any:
    overrides = getattr(node, '_parameter_overrides', None) or {}
    override = overrides.get(name)
    return None if override is None else override.value


def declare_parameters(node: Node, specs: Iterable[ParameterSpec]) -> dict:
    """Declare ``specs`` on ``node`` and return ``{name: value}``.

    Each parameter gets a ``ParameterDescriptor`` with its description and, for
    numeric parameters with ``min``/``max``, a ``FloatingPointRange`` /
    ``IntegerRange`` (so rclpy also enforces the range on later ``set``).

    Raises:
        ParameterError: a value (override from ``--ros-args -p`` or a params
            file) has the wrong type or is out of range. The message names the
            node, the parameter, the value and the allowed range.
    """
    node_name = node.get_name()
    values = {}
    for spec in specs:
        if spec.value_type is float and isinstance(spec.default, int) and not isinstance(
                spec.default, bool):
            spec = ParameterSpec(spec.name, float(spec.default), spec.description, spec.min,
                                 spec.max, float)
        if not _value_is_valid(spec, spec.default):
            raise ValueError(f'{node_name}: default of parameter {spec.name!r} '
                             f'({spec.default!r}) violates its own spec ({spec.allowed_text()})')
        _widen_integer_override(node, spec)
        try:
            # rclpy infers the parameter type from the default (lists -> arrays).
            parameter = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except (InvalidParameterValueException, InvalidParameterTypeException) as error:
            raise ParameterError(node_name, spec.name, _override_value(node, spec.name),
                                 spec.allowed_text()) from error
        value = parameter.value
        if not _value_is_valid(spec, value):
            raise ParameterError(node_name, spec.name, value, spec.allowed_text())
        if spec.value_type is float:
            value = float(value)
        values[spec.name] = value
    return values


# --------------------------------------------------------------------- run_node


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
    worker.start()
    worker.join(TEARDOWN_TIMEOUT_S)
    if worker.is_alive():
        say(f'[{name}] DDS teardown did not return within {TEARDOWN_TIMEOUT_S} s: exiting '
            f'with status {exit_code} without it')
        os._exit(exit_code)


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
        # node logs, ehra_ros.node_reports); nodes that set ``ready_cpu_s`` at the end of their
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
