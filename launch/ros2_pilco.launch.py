"""Launch plant, controller, monitor and learner on a ROS 2 install (`ros2 launch ros2_pilco ros2_pilco.launch.py`).

The same graph as `ros2-pilco launch`, from the same description (ros2_pilco/launcher.py):
every node in one namespace (default /pilco) with the packaged parameters file, the scenario,
use_sim_time (on while the simulated plant runs: it publishes /clock) and its SROS2 enclave
<namespace>/<node>, e.g.

    ros2 launch ros2_pilco ros2_pilco.launch.py scenario:=cartpole respawn:=true
    ros2 launch ros2_pilco ros2_pilco.launch.py scenario:=my_robot.yaml plant_node:=bridge   # a robot

`ros2 launch ros2_pilco ros2_pilco.launch.py --show-args` lists the arguments.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node

from launch import LaunchDescription
from ros2_pilco.launcher import LAUNCH_ARGUMENTS, launch_file_nodes


def _nodes(context):
    packaged = os.path.join(get_package_share_directory("ros2_pilco"), "config", "pilco.yaml")
    return [Node(**kwargs) for kwargs in launch_file_nodes(context.launch_configurations, packaged_params=packaged)]


def generate_launch_description():
    arguments = [DeclareLaunchArgument(name, default_value=default, description=text)
                 for name, default, text in LAUNCH_ARGUMENTS]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes)])
