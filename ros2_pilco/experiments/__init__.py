"""Runnable studies that regenerate the thesis's figures (`ros2-pilco experiment <name>`)."""
