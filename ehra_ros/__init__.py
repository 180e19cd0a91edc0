"""ehra_ros: electro-hydraulic rotary actuator rig emulator with NUIO-based fault-tolerant control.

model/ (pure numerics) <- sim/ (in-process runs, studies, the sweep) <- ros/ (the contract and
the nodes' ROS plumbing) <- nodes/ (thin rclpy shells); offline/ reads the bags; cli/ and bench/
are the ``ehra`` command.  Imports only run that way (test_layout checks it).
"""
from . import _moved

_moved.install()
