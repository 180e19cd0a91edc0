"""Recorded runs after the fact, without a running graph (no rclpy).

* ``bag_writer`` (the recorder's rosbag2/MCAP writer), ``bag_tools`` (``ehra bag``: reindex a
  killed recorder's bag), ``bag_compat`` (contract-1 bags);
* ``bag_analysis`` (a bag back into step-indexed signals and the paper's metrics: ``ehra analyze``),
  ``figures`` (Figs. 3-7), ``fdi_replay`` (``ehra replay-fdi``), ``playback`` (the player's logic).
"""
