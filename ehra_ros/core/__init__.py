"""Pure numerical core (plant, faults, observer, controllers, metrics).

Nothing in this package imports ROS: it is usable and testable with numpy, PyYAML and
(for the observer design only) cvxpy.  The ROS nodes in ``ehra_ros.nodes`` are thin
shells around these objects, and ``ehra_ros.core.runner`` wires the very same objects
in-process.
"""
