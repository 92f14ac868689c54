"""Pure PILCO / A-PILCO core: no ROS imports anywhere below this package."""
