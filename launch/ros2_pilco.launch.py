"""Launch plant, controller, monitor and learner on a ROS 2 install (`ros2 launch ros2_pilco ros2_pilco.launch.py`).

Same graph as `ros2-pilco launch` (ros2_pilco/launcher.py): every node in one namespace
(default /pilco) with the packaged parameters file, e.g.

    ros2 launch ros2_pilco ros2_pilco.launch.py scenario:=cartpole namespace:=pilco respawn:=true
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from launch import LaunchDescription

NODES = ("plant", "controller", "monitor", "learner")
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")  # as ros2_pilco/launcher.py


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("ros2_pilco"), "config", "pilco.yaml")
    args = [
        DeclareLaunchArgument("namespace", default_value="pilco", description="namespace of all nodes"),
        DeclareLaunchArgument("params_file", default_value=default_params, description="ROS 2 parameters YAML"),
        DeclareLaunchArgument("scenario", default_value="cartpole", description="scenario name or YAML path"),
        DeclareLaunchArgument("respawn", default_value="false", description="restart a node that dies"),
        DeclareLaunchArgument("blas_threads", default_value="1",
                              description="BLAS/OpenMP threads per node unless the environment sets them"),
        DeclareLaunchArgument("record", default_value="", description="also record to this MCAP file (as --record)"),
        DeclareLaunchArgument("dashboard", default_value="false", description="also serve the live dashboard"),
        DeclareLaunchArgument("dashboard_port", default_value="8080", description="TCP port of the dashboard"),
    ]
    # One BLAS thread per node unless the user's environment says otherwise: four node
    # processes with a thread per core each oversubscribe a small machine.
    blas_env = {v: EnvironmentVariable(v, default_value=LaunchConfiguration("blas_threads")) for v in BLAS_THREAD_VARS}
    nodes = [
        Node(
            package="ros2_pilco",
            executable=name,
            name=name,
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file"), {"scenario": LaunchConfiguration("scenario")}],
            respawn=LaunchConfiguration("respawn"),
            respawn_delay=1.0,
            additional_env=blas_env,
            output="screen",
        )
        for name in NODES
    ]
    # as `ros2-pilco launch --record FILE --dashboard PORT` (ros2_pilco/telemetry/cli.py: launch_specs)
    ns = ["/", LaunchConfiguration("namespace")]
    record = LaunchConfiguration("record")
    telemetry = [
        Node(package="ros2_pilco", executable="recorder", name="recorder", namespace=LaunchConfiguration("namespace"),
             arguments=["-o", record, "--namespace", ns, "--scenario", LaunchConfiguration("scenario")],
             condition=IfCondition(PythonExpression(["'", record, "' != ''"])), output="screen"),
        Node(package="ros2_pilco", executable="dashboard", name="dashboard", namespace=LaunchConfiguration("namespace"),
             arguments=["--port", LaunchConfiguration("dashboard_port"), "--namespace", ns,
                        "--scenario", LaunchConfiguration("scenario")],
             condition=IfCondition(LaunchConfiguration("dashboard")), output="screen"),
    ]
    return LaunchDescription(args + telemetry + nodes)
