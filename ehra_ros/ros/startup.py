"""The plant's start-up policy, without ROS: it steps once every simulation role has announced
itself (the contract's join protocol) and its own publishers are matched, or gives up after
a wall-time deadline with one line saying what is missing.

An announcement is validated (``contract.read_announcement``): a valid one registers its role
(two different names for one role is an error line: a second node of that role runs); an
invalid one of a role the plant waits for ends the start-up at once (exit status 3); any
other (a foreign or late message) is ignored, counted and named in the timeout line.
"""
from __future__ import annotations

from typing import NamedTuple

from . import contract

#: Exit status of a start-up that timed out or met an invalid announcement.
STARTUP_FAILED_EXIT_CODE = 3


class Event(NamedTuple):
    """What the node logs about one run info message: level ('info', 'warning', 'error') and
    text; ``fail`` ends the start-up (exit status 3)."""
    level: str
    text: str
    fail: bool = False


class StartupGate:
    """Announcements received, roles still missing, and the deadline.

    Args:
        external: the roles a user's node plays (named "external" in the messages).
        control_period_s: the rig's period, which every announcement must state.
        recording: the recorder subscribes too (named in the unmatched-topic text).
        deadline_s: monotonic time after which the start-up has timed out.
    """

    def __init__(self, external: list[str], control_period_s: float, recording: bool, deadline_s: float):
        unknown = [n for n in external if n not in contract.EXTERNAL_ROLES]
        if unknown:
            raise ValueError(f'parameter external_nodes = {unknown}: allowed {", ".join(contract.EXTERNAL_ROLES)}')
        self.external = list(external)
        self.control_period_s = control_period_s
        self.recording = recording
        self.deadline_s = deadline_s
        self.announced: dict[str, dict] = {}   # role -> its (valid) announcement
        self.rejected: list[str] = []          # run info texts that are no announcement of a role

    def role_text(self, role: str) -> str:
        return f'external {role}' if role in self.external else role

    def on_run_info(self, text: str, started: bool) -> list[Event]:
        info, errors = contract.read_announcement(text, self.control_period_s)
        role = info.get('node') if info is not None else None
        if not errors:
            events = []
            previous = self.announced.get(role)
            if previous is not None and previous['name'] != info['name'] and role in contract.SIMULATION_NODES:
                events.append(Event('error', f"two nodes announced the role {role}: '{previous['name']}' and "
                                             f"'{info['name']}' (external {role}: start the rig with --external {role})"))
            self.announced[role] = info
            if role in self.external:
                events.append(Event('info', f"external {role} joined: '{info['name']}'"))
            return events
        if started or role not in contract.SIMULATION_NODES:
            self.rejected.append(text[:80])
            return [Event('warning', f'ignoring a run info that is no valid announcement ({"; ".join(errors)}): '
                                     f'{text[:80]!r}')]
        return [Event('error', f'start-up failed: the {self.role_text(role)} announced itself on '
                               f'{contract.RUN_INFO} with an invalid announcement: {"; ".join(errors)} '
                               f'(schema: `ehra contract --schema`)', fail=True)]

    def missing(self) -> list[str]:
        return [n for n in contract.SIMULATION_NODES if n not in self.announced]

    def check(self, now_s: float, unmatched: list[tuple[str, int, int]]) -> tuple[str, str]:
        """('start', ''), ('wait', '') or ('timeout', the line); ``unmatched`` lists the plant's
        publishers below their subscriber count: (topic, count, needed)."""
        missing = self.missing()
        if not missing and not unmatched:
            return 'start', ''
        if now_s > self.deadline_s:
            return 'timeout', 'start-up timed out: ' + self.waiting_text(missing, unmatched)
        return 'wait', ''

    def waiting_text(self, missing: list[str], unmatched: list[tuple[str, int, int]]) -> str:
        parts = []
        external = [n for n in missing if n in self.external]
        ours = [n for n in missing if n not in self.external]
        if external:
            parts.append(f'no announcement on {contract.RUN_INFO} from the ' +
                         ', '.join(self.role_text(n) for n in external) +
                         (f' (and from {", ".join(ours)}, which announce once it subscribed to their outputs)'
                          if ours else ''))
        elif ours:
            parts.append(f'no announcement on {contract.RUN_INFO} from the {", ".join(ours)}')
        for name, count, need in unmatched:
            entry = contract.topic(name)
            consumers = ['every node (use_sim_time)'] if entry.consumed_by_all else list(entry.consumers)
            parts.append(f'{name} has {count} of {need} subscribers ({", ".join(consumers)}'
                         f'{", recorder" if self.recording else ""})')
        if self.rejected:
            parts.append(f'{len(self.rejected)} run info message(s) ignored, e.g. {self.rejected[0]!r}')
        return '; '.join(parts)
