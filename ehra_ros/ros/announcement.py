"""The start-up announcement of the contract's join protocol: a node's run info, latched on
``/ehra/run_info`` once its publishers are matched (``contract.ANNOUNCEMENT_SCHEMA``)."""

from __future__ import annotations

import json
import os
import secrets
import time

from std_msgs.msg import String

from . import contract
from .life_cycle import steady_clock
from .parameters import RigSettings
from .qos import LATCHED_QOS


class Announcer:
    """Publishes this node's run info (latched) once its publishers are matched: the
    announcement of the contract's join protocol (contract.ANNOUNCEMENT_SCHEMA: role = the
    node name, ``name`` = the label of its method, default the node name) plus ``run_info``."""

    def __init__(self, node, rig: RigSettings, requirements: list[tuple], run_info: dict, on_ready=None,
                 name: str | None = None):
        self.node = node
        self.requirements = requirements  # (publisher, minimum subscriber count)
        self.publisher = node.create_publisher(String, contract.RUN_INFO, LATCHED_QOS)
        self.run_info = dict(run_info, node=node.get_name(), name=name or node.get_name(),
                             contract_version=contract.CONTRACT_VERSION, rig={
            'control_period_s': rig.control_period_s, 'scenario_file': rig.scenario_path,
            'duration_s': rig.scenario.duration_s, 'recording': rig.recording})
        self.run_info.update(identity_fields(node.get_name()))
        self.instance = self.run_info['instance']
        self.on_ready = on_ready
        self.ready = False
        self.timer = node.create_timer(0.02, self._check, clock=steady_clock())

    def _check(self) -> None:
        if self.ready:
            return
        if all(pub.get_subscription_count() >= need for pub, need in self.requirements):
            self.ready = True
            self.timer.cancel()
            self.node.ready_cpu_s = time.process_time()  # start-up ends here (CPU after it: `ehra bench`)
            self.publisher.publish(String(data=json.dumps(self.run_info, default=_jsonable)))
            if self.on_ready is not None:
                self.on_ready()


def _jsonable(value):
    if isinstance(value, tuple):
        return list(value)
    if hasattr(value, '__dataclass_fields__'):
        from dataclasses import asdict

        return asdict(value)
    raise TypeError(f'cannot serialise {value!r}')


def identity_fields(role: str) -> dict:
    """The fields that tie an announcement to this process and run (ros.startup): a random
    ``instance`` of this process, and with the run's token in the environment (run_rig.sh) the
    ``rig_proof`` of the role."""
    from .startup import RUN_TOKEN_ENV, rig_proof

    fields = {'instance': secrets.token_hex(8)}
    token = os.environ.get(RUN_TOKEN_ENV, '')
    if token:
        fields['rig_proof'] = rig_proof(token, role)
    return fields
