"""Thin ROS 2 node wrappers around :mod:`ros2_pilco.core` (the only place rclpy is imported)."""
