"""Micro-benchmarks of the ROS 2 transport (no simulation numerics)."""
