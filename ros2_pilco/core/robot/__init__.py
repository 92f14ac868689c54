"""The robot boundary: the hard actuator limit, the learning clock over a robot's state stream,
settling after a reset and the check of an episode's initial state.
"""
