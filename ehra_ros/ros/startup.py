"""The plant's start-up policy, without ROS: it steps once every simulation role has announced
itself (the contract's join protocol), the recorder (when recording) has said it matched every
step topic, and its own publishers are matched by the rig's own subscribers, node by node; or
it gives up after a wall-time deadline with one line saying what is missing.

Every count and announcement is tied to the rig's own nodes:

* an announcement counts only from a publisher (node name and GID, known per sample) whose
  node is the role it claims, or for a role the user named with ``--external`` any node
  that is none of ours; when the rig launched its nodes with a run token
  (``EHRA_RUN_TOKEN``), each of ours also proves it (``rig_proof``, :func:`rig_proof`), so
  a node of another process with the same name (a second graph's) cannot stand in for it;
* a valid announcement from anyone else (a foreign node, a second graph's node) refuses the
  start-up at once, naming its node and GID; another plant's announcement (its ``instance``
  differs from ours) is a second graph on the domain: named, and the run stops, before or
  after it started;
* an invalid message from a foreign node is only logged (named) and ignored; an invalid
  announcement from the node of a role the plant waits for ends the start-up at once;
* subscribers are counted per node (:func:`missing_subscribers`): a foreign subscriber never
  stands in for one of the rig's.
"""
from __future__ import annotations

import collections
import hashlib
import hmac
from typing import NamedTuple, Optional

from . import contract

#: Exit status of a start-up that timed out, met an invalid announcement or a foreign one.
STARTUP_FAILED_EXIT_CODE = 3
#: Exit status of a plant that saw a second graph's plant on its domain.
SECOND_GRAPH_EXIT_CODE = 11
#: The environment variable through which run_rig.sh hands its nodes the run's token.
RUN_TOKEN_ENV = 'EHRA_RUN_TOKEN'
#: The role the recorder announces its readiness as (it is no simulation role).
RECORDER_ROLE = contract.RECORDER


def rig_proof(token: str, role: str) -> str:
    """What a node of the rig adds to its announcement (``rig_proof``): an HMAC of its role
    under the run's token, so it cannot be copied to another role, and a node without the
    token (another process, another graph) cannot make one."""
    return hmac.new(token.encode(), f'ehra-announcement:{role}'.encode(), hashlib.sha256).hexdigest()[:32]


class Sender(NamedTuple):
    """The publisher a run info message came from (graph API): '/ns/node' and its GID (hex)."""
    node: str
    gid: str

    @property
    def node_name(self) -> str:
        return self.node.rsplit('/', 1)[-1]

    def text(self) -> str:
        return f'node {self.node} (gid {self.gid})'


def missing_subscribers(required: list[str], present: list[str], aliases: dict[str, str] | None = None) -> list[str]:
    """The subscriptions of ``required`` (node names, one per subscription) that ``present``
    (the node names of a topic's subscriptions, graph API) lacks; ``aliases`` maps a role to
    the node name of the user's node playing it.  A node not required never counts."""
    aliases = aliases or {}
    need = collections.Counter(aliases.get(name, name) for name in required)
    have = collections.Counter(name.rsplit('/', 1)[-1] for name in present)
    return sorted((need - have).elements())


class Event(NamedTuple):
    """What the node logs about one run info message: level ('info', 'warning', 'error') and
    text; ``fail`` ends the start-up (exit status 3)."""
    level: str
    text: str
    fail: bool = False
    code: int = STARTUP_FAILED_EXIT_CODE


class StartupGate:
    """Announcements received, roles still missing, and the deadline.

    Args:
        external: the roles a user's node plays (named "external" in the messages).
        control_period_s: the rig's period, which every announcement must state.
        recording: the recorder subscribes too (named in the unmatched-topic text).
        deadline_s: monotonic time after which the start-up has timed out.
    """

    def __init__(self, external: list[str], control_period_s: float, recording: bool, deadline_s: float,
                 token: str = '', instance: str = '', recorder_announces: bool = False):
        unknown = [n for n in external if n not in contract.EXTERNAL_ROLES]
        if unknown:
            raise ValueError(f'parameter external_nodes = {unknown}: allowed {", ".join(contract.EXTERNAL_ROLES)}')
        self.external = list(external)
        self.control_period_s = control_period_s
        self.recording = recording
        self.deadline_s = deadline_s
        self.token = token                     # the run's token ('' : nodes started by hand)
        self.instance = instance               # this plant's own announcement's instance
        self.recorder_announces = recording and recorder_announces
        self.recorder_ready = False
        self.announced: dict[str, dict] = {}   # role -> its (valid) announcement
        self.senders: dict[str, Sender] = {}   # role -> the publisher its announcement came from
        self.rejected: list[str] = []          # run info texts that are no announcement of a role
        self.foreign: list[str] = []           # foreign senders logged

    def role_text(self, role: str) -> str:
        return f'external {role}' if role in self.external else role

    def aliases(self) -> dict[str, str]:
        """role -> node name of the user's node playing an external role (once it announced)."""
        return {role: sender.node_name for role, sender in self.senders.items() if role in self.external}

    def _is_ours(self, role: str, info: dict, sender: Optional[Sender]) -> bool:
        """Whether an announcement of ``role`` can be the rig's own node's (module docstring)."""
        if role in self.external:
            ours = {*contract.GRAPH_NODES, RECORDER_ROLE} - {role}
            return sender is None or sender.node_name not in ours
        if sender is not None and sender.node_name != role:
            return False
        return not self.token or hmac.compare_digest(str(info.get('rig_proof', '')), rig_proof(self.token, role))

    def on_run_info(self, text: str, started: bool, sender: Optional[Sender] = None) -> list[Event]:
        """What one run info message means; ``sender``: its publisher, None when unknown (then
        the message is taken on its word, as before per-sample identity)."""
        info, errors = contract.read_announcement(text, self.control_period_s)
        role = info.get('node') if info is not None else None
        who = f' from {sender.text()}' if sender is not None else ''
        if role == 'plant' and info is not None:
            if self.instance and info.get('instance') != self.instance:
                return [Event('error', f'second graph on this domain: another plant announced itself on '
                                       f'{contract.RUN_INFO}{who}; stopping (each run on its own ROS_DOMAIN_ID)',
                              fail=True, code=SECOND_GRAPH_EXIT_CODE)]
            return []
        if role == RECORDER_ROLE and info is not None:
            if self._is_ours(role, info, sender):
                self.recorder_ready = True
                return []
            return self._foreign(role, who, started, valid=True)
        if not errors and role in contract.SIMULATION_NODES and not self._is_ours(role, info, sender):
            return self._foreign(role, who, started, valid=True)
        if errors and role in contract.SIMULATION_NODES and info is not None and sender is not None \
                and not self._is_ours(role, info, sender):
            return self._foreign(role, who, started, valid=False, errors=errors, text=text)
        if not errors:
            if sender is not None:
                previous_sender = self.senders.get(role)
                if previous_sender is not None and previous_sender.gid != sender.gid:
                    return [Event('error', f'start-up refused: two nodes announced the role {role}: '
                                           f'{previous_sender.text()} and {sender.text()}', fail=not started)]
                self.senders[role] = sender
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

    def _foreign(self, role: str, who: str, started: bool, valid: bool, errors=(), text: str = '') -> list[Event]:
        """A message claiming ``role`` that is not from the rig's node of it."""
        self.foreign.append(who)
        if valid and not started:
            return [Event('error', f'start-up refused: a foreign announcement of the {self.role_text(role)} on '
                                   f'{contract.RUN_INFO}{who or " (its publisher unknown)"}: not the rig\'s own node '
                                   f'of that role (a foreign process or a second graph on this domain)', fail=True)]
        what = 'announcement' if valid else 'invalid announcement'
        self.rejected.append(text[:80] or what)
        problems = f' ({"; ".join(errors)})' if errors else ''
        return [Event('warning', f'ignoring a foreign {what} of the {role} on {contract.RUN_INFO}{who}{problems}')]

    def missing(self) -> list[str]:
        return [n for n in contract.SIMULATION_NODES if n not in self.announced]

    def check(self, now_s: float, unmatched: list[tuple[str, int, int]]) -> tuple[str, str]:
        """('start', ''), ('wait', '') or ('timeout', the line); ``unmatched`` lists the plant's
        publishers below their subscriber count or lacking a node's subscription: (topic,
        count, needed[, the node names lacking])."""
        missing = self.missing()
        if self.recorder_announces and not self.recorder_ready:
            missing = missing + [RECORDER_ROLE]
        if not missing and not unmatched:
            return 'start', ''
        if now_s > self.deadline_s:
            return 'timeout', 'start-up timed out: ' + self.waiting_text(missing, unmatched)
        return 'wait', ''

    def waiting_text(self, missing: list[str], unmatched: list[tuple[str, int, int]]) -> str:
        parts = []
        if RECORDER_ROLE in missing:
            missing = [n for n in missing if n != RECORDER_ROLE]
            parts.append(f'the recorder has not said on {contract.RUN_INFO} that it matched every step topic')
        external = [n for n in missing if n in self.external]
        ours = [n for n in missing if n not in self.external]
        if external:
            parts.append(f'no announcement on {contract.RUN_INFO} from the ' +
                         ', '.join(self.role_text(n) for n in external) +
                         (f' (and from {", ".join(ours)}, which announce once it subscribed to their outputs)'
                          if ours else ''))
        elif ours:
            parts.append(f'no announcement on {contract.RUN_INFO} from the {", ".join(ours)}')
        for name, count, need, *lacking in unmatched:
            entry = contract.topic(name)
            consumers = ['every node (use_sim_time)'] if entry.consumed_by_all else list(entry.consumers)
            lacking = lacking[0] if lacking else []
            parts.append(f'{name} has {count} of {need} subscribers ({", ".join(consumers)}'
                         f'{", recorder" if self.recording else ""})'
                         + (f', none from {", ".join(sorted(set(lacking)))}' if lacking else ''))
        if self.rejected:
            parts.append(f'{len(self.rejected)} run info message(s) ignored, e.g. {self.rejected[0]!r}')
        return '; '.join(parts)
