"""The SROS2 policy generated from the contract table (issue 14): one enclave per node allowing
exactly the topics the table gives it.  (Enforcing it needs an apt ROS 2 install: the PyPI Fast
DDS has no security plugins.)"""
from __future__ import annotations

import xml.etree.ElementTree as ElementTree

from ehra_ros.ros import contract
from ehra_ros.cli.main import main as ehra_main
from ehra_ros.ros.security_policy import NODE_COMMON_PUBLISH, NODE_COMMON_SUBSCRIBE, NODES, policy_xml


def _allowed(root, node: str, rule: str) -> set[str]:
    (profile,) = root.findall(f"./enclaves/enclave[@path='/ehra/{node}']/profiles/profile[@node='{node}']")
    return {t.text for topics in profile.findall(f"topics[@{rule}='ALLOW']") for t in topics.findall('topic')}


def test_each_node_may_publish_and_subscribe_exactly_its_contract_topics(capsys):
    assert ehra_main(['contract', '--sros2-policy']) == 0
    text = capsys.readouterr().out
    assert text == policy_xml()
    root = ElementTree.fromstring(text.encode())
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    assert {e.get('path') for e in root.findall('./enclaves/enclave')} == {f'/ehra/{n}' for n in NODES}
    for topic in contract.TOPICS:
        publishers = {n for n in NODES if topic.name in _allowed(root, n, 'publish')}
        subscribers = {n for n in NODES if topic.name in _allowed(root, n, 'subscribe')}
        if topic.name == contract.RUN_INFO:   # the recorder announces its readiness (start-up handshake)
            assert publishers == {*contract.GRAPH_NODES, contract.RECORDER}, topic.name
        elif topic.producer == '*':
            assert publishers == set(contract.GRAPH_NODES), topic.name
        else:
            assert publishers == {topic.producer}, topic.name   # nobody else may write a loop topic
        consumers = set(contract.GRAPH_NODES) - {'plant'} if topic.consumed_by_all else set(topic.consumers)
        if topic.name == contract.CLOCK:
            consumers.add('plant')   # use_sim_time: the plant reads its own clock
        assert subscribers == consumers | {contract.RECORDER}, topic.name
    for node in contract.GRAPH_NODES:   # and nothing outside the contract but rclpy's own
        extra = _allowed(root, node, 'publish') - {t.name for t in contract.TOPICS}
        assert extra == set(NODE_COMMON_PUBLISH), (node, extra)
        extra = _allowed(root, node, 'subscribe') - {t.name for t in contract.TOPICS}
        assert extra == set(NODE_COMMON_SUBSCRIBE), (node, extra)
    assert '/ehra/valve_command' not in _allowed(root, 'fdi', 'publish')
