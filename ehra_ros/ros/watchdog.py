"""The plant's watchdog, without ROS: when the loop's inputs are silent, who is to blame, and
what the plant says (the node applies 0 V and publishes the text on /diagnostics).

lockstep: once sample k is published, at most ``wall_s`` of wall time for its command and
actuator faults; then the valve is centred and the run stops (exit status 5).
realtime: no valve command for more than ``sim_s`` of sim time: 0 V instead of the stale
command until commands resume (the run goes on; each trip is counted).  A command stamped
more than ``sim_s`` before the plant's sample time is stale itself (it answers a sample the
watchdog has given up on): dropped and counted, never taken as a resumption.

At the run's end (:func:`run_end_status`) a run that tripped the watchdog, ran the vane onto
an end stop, or never got a valve command ends with a non-zero status and one line saying
so, in realtime as in lockstep (the bag is kept: the run completed).
"""
from __future__ import annotations

from typing import Callable, Iterable, Optional

from . import contract

#: Exit status of a lockstep run stopped by the watchdog, and of a realtime run in which it tripped.
WATCHDOG_EXIT_CODE = 5
#: Exit status of a completed run in which the vane ran onto an end stop.
END_STOP_EXIT_CODE = 8
#: Exit status of a completed run in which no valve command ever reached the plant.
NO_COMMAND_EXIT_CODE = 9
#: How the plant's line about such a run begins (run_rig.sh quotes the line).
UNSOUND_RUN_PREFIX = 'run ended non-zero: '

WATCHDOG_STATUS_NAME = 'ehra/plant/watchdog'

#: Which node publishes the step inputs of the loop, in graph order (upstream first).
NODE_OUTPUTS = tuple((node, tuple(t.name for t in contract.published_by(node) if t.consumers))
                     for node in contract.SIMULATION_NODES)
#: The lockstep inputs of a step (StepAssembler part names) and the node that owns each.
INPUT_PARTS = (('valve command', 'command'), ('actuator faults', 'faults'))
INPUT_OWNERS = {'valve command': 'controller', 'actuator faults': 'fault_injector'}
#: Sim-time comparison slack [s]: silence of exactly sim_s is not a trip.
_SIM_EPS_S = 1e-12


class LockstepWatchdog:
    """Wall time since the sample was published; ``wall_s`` 0 = off."""

    def __init__(self, wall_s: float):
        self.wall_s = wall_s
        self.waiting_since: Optional[float] = None

    @property
    def enabled(self) -> bool:
        return self.wall_s > 0

    @property
    def poll_period_s(self) -> float:
        """How often the node looks (a quarter of the bound, at most 50 ms)."""
        return min(0.05, self.wall_s / 4)

    def sample_published(self, now_s: float) -> None:
        self.waiting_since = now_s

    def run_ended(self) -> None:
        self.waiting_since = None

    def silence_s(self, now_s: float) -> Optional[float]:
        """The silence [s] once it exceeds the bound, else None."""
        if self.waiting_since is None:
            return None
        silence = now_s - self.waiting_since
        return silence if silence > self.wall_s else None


class RealtimeWatchdog:
    """Sim time since the last valve command; ``sim_s`` 0 = off."""

    def __init__(self, sim_s: float):
        self.sim_s = sim_s
        self.last_command_sim_s = 0.0
        self.tripped = False

    def command_received(self, sim_time_s: float) -> None:
        self.last_command_sim_s = sim_time_s

    def is_stale(self, command_time_s: float, sim_time_s: float) -> bool:
        """True for a command stamped more than ``sim_s`` before the current sample time: older
        than the watchdog bound, it answers a sample the plant has stopped waiting for (a
        queue of them, after a frozen controller resumes, is no resumption)."""
        return self.sim_s > 0 and sim_time_s - command_time_s > self.sim_s + _SIM_EPS_S

    def check(self, sim_time_s: float) -> tuple[str | None, float]:
        """('trip' on the step the silence first exceeds the bound, 'silent' while it lasts,
        'resumed' on the first step with commands again, None otherwise; the silence [s])."""
        silence = sim_time_s - self.last_command_sim_s
        if self.sim_s > 0 and silence > self.sim_s + _SIM_EPS_S:
            if self.tripped:
                return 'silent', silence
            self.tripped = True
            return 'trip', silence
        if self.tripped:
            self.tripped = False
            return 'resumed', silence
        return None, silence


def missing_inputs(received_parts: Iterable[str]) -> list[str]:
    """The lockstep inputs of the waited-for sample that have not arrived."""
    received = set(received_parts)
    return [name for name, part in INPUT_PARTS if part not in received]


def silent_nodes(missing: list[str], publisher_count: Callable[[str], int]) -> tuple[list[str], list[str]]:
    """(nodes with an output that has no publisher left in the graph: the root cause upstream,
    owners of the missing inputs)."""
    gone = [node for node, outputs in NODE_OUTPUTS if any(publisher_count(topic) == 0 for topic in outputs)]
    return gone, [INPUT_OWNERS[name] for name in missing]


def trip_report(silence: str, missing: list[str], gone: list[str], direct: list[str], time_s: float,
                mode: str) -> tuple[str, dict]:
    """The log line and the /diagnostics key values of a trip."""
    silent = gone or direct or ['?']
    message = (f"watchdog: no {' and no '.join(missing) or 'input'} for {silence} "
               f"(waiting at t = {time_s:.6g} s); silent node: {', '.join(silent)}; valve centred (0 V)")
    if gone:
        message += f"; no publisher left in the graph for the outputs of {', '.join(gone)}"
    return message, {'silent_node': ','.join(silent), 'missing_inputs': ','.join(missing),
                     'nodes_without_publishers': ','.join(gone), 'sample_time_s': repr(time_s),
                     'applied_command_V': '0.0', 'mode': mode, 'silence': silence}


def run_end_status(steps: int, commands_applied: int, watchdog_trips: int, first_trip_s: Optional[float],
                   end_stop_contacts: int, first_contact_s: Optional[float], end_stop_deg: float,
                   stale_commands: int = 0) -> tuple[int, str]:
    """(exit status, line) of a run that completed all its ``steps``: 0 and '' when it is
    sound; else the first of: no valve command ever reached the plant
    (NO_COMMAND_EXIT_CODE), the watchdog tripped (WATCHDOG_EXIT_CODE), the vane ran onto an
    end stop (END_STOP_EXIT_CODE); the line names every one that holds."""
    reasons = []
    code = 0
    if commands_applied == 0:
        code = NO_COMMAND_EXIT_CODE
        reasons.append(f'no valve command reached the plant in {steps} steps (the valve stayed centred, 0 V)')
    if watchdog_trips:
        code = code or WATCHDOG_EXIT_CODE
        first = f', first at t = {first_trip_s:.6g} s' if first_trip_s is not None else ''
        stale = f'; {stale_commands} stale command(s) dropped' if stale_commands else ''
        reasons.append(f'the watchdog tripped {watchdog_trips} time(s){first} (valve centred meanwhile{stale})')
    if end_stop_contacts:
        code = code or END_STOP_EXIT_CODE
        first = f', first at t = {first_contact_s:.6g} s' if first_contact_s is not None else ''
        reasons.append(f'the vane ran onto its end stop (+-{end_stop_deg:.4g} deg) {end_stop_contacts} time(s){first}')
    if not reasons:
        return 0, ''
    return code, UNSOUND_RUN_PREFIX + '; '.join(reasons) + ' (the bag is kept)'
