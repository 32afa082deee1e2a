"""Launch the radar localization nodes (full ROS 2 installs with `ros2 launch`).

    ros2 launch radar_lidar_loc localization.launch.py map_dir:=/path/to/map use_sim_time:=true

Starts map_server, global_localizer and tracker with the parameter files in
share/radar_lidar_loc/config; remap the radar topic with `radar_topic:=/your/driver/topic`.
The map server and the global localizer read the map store; the tracker gets its map from the
map server (/map/local, asked for on /map/request), as the shipped tracker.yaml says.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory("radar_lidar_loc")
    map_dir = LaunchConfiguration("map_dir")
    use_sim_time = LaunchConfiguration("use_sim_time")
    radar_topic = LaunchConfiguration("radar_topic")
    common = {"use_sim_time": use_sim_time}

    def node(executable: str) -> Node:
        extra = [{"map_dir": map_dir}] if executable != "tracker" else []
        return Node(
            package="radar_lidar_loc",
            executable=executable,
            name=executable,
            output="screen",
            parameters=[os.path.join(share, "config", f"{executable}.yaml"), common, *extra],
            remappings=[("/radar/polar", radar_topic)],
        )

    return LaunchDescription([
        DeclareLaunchArgument("map_dir", description="map store directory (rll build-map output)"),
        DeclareLaunchArgument("use_sim_time", default_value="false"),
        DeclareLaunchArgument("radar_topic", default_value="/radar/polar"),
        node("map_server"),
        node("global_localizer"),
        node("tracker"),
    ])
