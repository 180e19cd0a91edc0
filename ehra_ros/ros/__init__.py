"""The node graph's side of ROS 2: the contract and everything the nodes share.

* ``contract`` (the one table of topics, types, QoS, producers and consumers; the rig
  parameters), ``contract_v1`` (the first contract, to read old bags);
* ``messages`` and ``cdr`` (the model's values to and from the wire, pure Python);
* the nodes' rclpy plumbing: ``qos`` (the profiles by contract name), ``parameters``
  (declared and checked, from specs or model dataclasses, and the rig-wide ones),
  ``life_cycle`` (executor, ``run_node``: signals, finalize, exit code), ``graph_io`` (a node's
  contract topics, CDR fast paths, foreign publishers), ``announcement`` (the join protocol's
  start-up message), ``publisher_identity`` (who sent a sample);
* ROS-free helpers beside them: ``rig_check`` (run_rig.sh's validation), ``dds_env``
  (loopback and domain choice), ``node_reports`` (log lines the bench reads), ``security_policy``.

Only that plumbing imports rclpy (test_layout checks it).
"""
