"""ros2_pilco: PILCO and A-PILCO learning control as ROS 2 Jazzy nodes.

The pure numerical core lives in :mod:`ros2_pilco.core` (no ROS imports);
the ROS 2 node wrappers live in :mod:`ros2_pilco.nodes`.
"""

__version__ = "0.1.0"
