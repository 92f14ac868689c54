"""Telemetry: MCAP recording in the ROS 2 bag format, plots from recordings, the live dashboard.

* :mod:`.schemas` - ``ros2msg`` message definitions and QoS descriptions as rosbag2 writes them.
* :mod:`.recorder` - ``ros2-pilco record``: an rclpy node writing every topic of the graph to MCAP.
* :mod:`.recording` - reading a recording back (complete or cut short by a crash).
* :mod:`.derive` - trials, events and series derived from status messages (recording and live).
* :mod:`.replay` - ``ros2-pilco plot``: the learning-curve, chi-squared and sigma-hat figures.
* :mod:`.dashboard` - ``ros2-pilco dashboard``: an rclpy node and a local web server in one process.
"""
