"""Launch plant, controller, monitor and learner on a ROS 2 install (`ros2 launch ros2_pilco ros2_pilco.launch.py`).

Same graph as `ros2-pilco launch` (ros2_pilco/launcher.py): every node in one namespace
(default /pilco) with the packaged parameters file, e.g.

    ros2 launch ros2_pilco ros2_pilco.launch.py scenario:=cartpole namespace:=pilco respawn:=true
    ros2 launch ros2_pilco ros2_pilco.launch.py scenario:=my_robot.yaml plant_node:=bridge
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node

NODES = ("plant", "controller", "monitor", "learner")
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")  # as ros2_pilco/launcher.py


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("ros2_pilco"), "config", "pilco.yaml")
    args = [
        DeclareLaunchArgument("namespace", default_value="pilco", description="namespace of all nodes"),
        DeclareLaunchArgument("params_file", default_value=default_params, description="ROS 2 parameters YAML"),
        DeclareLaunchArgument("scenario", default_value="cartpole", description="scenario name or YAML path"),
        DeclareLaunchArgument("plant_node", default_value="plant", choices=["plant", "bridge"],
                              description="the node in the plant's place: the simulation, or the bridge to a robot"),
        DeclareLaunchArgument("respawn", default_value="false", description="restart a node that dies"),
        DeclareLaunchArgument("blas_threads", default_value="1",
                              description="BLAS/OpenMP threads per node unless the environment sets them"),
    ]
    # One BLAS thread per node unless the user's environment says otherwise: four node
    # processes with a thread per core each oversubscribe a small machine.
    blas_env = {v: EnvironmentVariable(v, default_value=LaunchConfiguration("blas_threads")) for v in BLAS_THREAD_VARS}
    nodes = [
        Node(
            package="ros2_pilco",
            executable=LaunchConfiguration("plant_node") if name == "plant" else name,
            name=LaunchConfiguration("plant_node") if name == "plant" else name,
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file"), {"scenario": LaunchConfiguration("scenario")}],
            respawn=LaunchConfiguration("respawn"),
            respawn_delay=1.0,
            additional_env=blas_env,
            output="screen",
        )
        for name in NODES
    ]
    return LaunchDescription(args + nodes)
