"""The SROS2 access-control policy of the graph, generated from the contract table (no ROS import).

Each of our nodes gets one enclave ``/ehra/<node>`` whose profile allows exactly the topics
the contract lists for it: publish what it produces (plus its announcement on /ehra/run_info
and /diagnostics), subscribe to what it consumes (and /clock with use_sim_time); the recorder
subscribes to everything it records.  Every rclpy node also needs /rosout, /parameter_events
and its parameter services, which the policy allows too.

Enforcing it needs a Fast DDS built with its security plugins (an apt ROS 2 Jazzy install):
the PyPI wheels our machines use have none (``Enforce`` fails with "doesn't have the security
libraries"), so there this file is documentation, not protection (docs/guarantees.md, "SROS2").
"""
from __future__ import annotations

from xml.sax.saxutils import escape

from . import contract

#: Policy format of sros2's ``ros2 security create_permission`` (Foxy and later: enclaves).
POLICY_VERSION = '0.2.0'
ENCLAVE_ROOT = '/ehra'
#: Topics and services every rclpy node uses beside the contract's (relative names are
#: resolved in the node's namespace by sros2: '~' is the node).
NODE_COMMON_PUBLISH = ('/rosout', '/parameter_events')
NODE_COMMON_SUBSCRIBE = ('/parameter_events',)
PARAMETER_SERVICES = ('~/describe_parameters', '~/get_parameter_types', '~/get_parameters', '~/list_parameters',
                      '~/set_parameters', '~/set_parameters_atomically', '~/get_type_description')
NODES = (*contract.GRAPH_NODES, contract.RECORDER)


def permitted_topics(node: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(topics ``node`` may publish, topics it may subscribe to) by the contract table."""
    if node == contract.RECORDER:
        # Its readiness on /ehra/run_info (the start-up handshake), nothing of the loop.
        return (contract.RUN_INFO,), tuple(t.name for t in contract.TOPICS if contract.is_recorded(t.name))
    publish = [t.name for t in contract.published_by(node)] + [contract.RUN_INFO, contract.DIAGNOSTICS]
    subscribe = [t.name for t in contract.subscribed_by(node)] + [contract.CLOCK]   # use_sim_time, the plant too
    return tuple(dict.fromkeys(publish)), tuple(dict.fromkeys(subscribe))


def enclave(node: str) -> str:
    return f'{ENCLAVE_ROOT}/{node}'


def policy_xml() -> str:
    """The policy document (``ehra contract --sros2-policy``)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<!-- generated from the contract table, ehra_ros/ros/contract.py (ehra contract, option sros2-policy): do not edit -->',
             f'<policy version="{POLICY_VERSION}">', '  <enclaves>']

    def topics(rule: str, names) -> None:
        lines.append(f'          <topics {rule}="ALLOW">')
        lines.extend(f'            <topic>{escape(name)}</topic>' for name in names)
        lines.append('          </topics>')

    for node in NODES:
        publish, subscribe = permitted_topics(node)
        lines += [f'    <enclave path="{enclave(node)}">', '      <profiles>', f'        <profile ns="/" node="{node}">']
        topics('publish', (*publish, *NODE_COMMON_PUBLISH))
        topics('subscribe', (*subscribe, *NODE_COMMON_SUBSCRIBE))
        lines.append('          <services reply="ALLOW">')
        lines.extend(f'            <service>{name}</service>' for name in PARAMETER_SERVICES)
        lines += ['          </services>', '        </profile>', '      </profiles>', '    </enclave>']
    lines += ['  </enclaves>', '</policy>']
    return '\n'.join(lines) + '\n'
