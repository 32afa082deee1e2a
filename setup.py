"""Packaging for radar_lidar_loc: works with `pip install -e .` and with colcon (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "radar_lidar_loc"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Spinning-radar localization on lidar maps with a shared embedding (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(exclude=["test", "test.*"]),
    # The data the package reads at run time, listed: the shipped weights and the simulator presets
    # (test/test_python_api.py checks a wheel holds them). include_package_data would take the
    # same files but warns that setuptools may drop such data folders (not packages) in future.
    package_data={PACKAGE: ["nn/weights/*.pt", "nn/weights/*.onnx", "nn/weights/*.yaml", "sim/presets/*.yaml"]},
    include_package_data=False,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml") + glob("config/*.json")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    # The package's own requirements stay loose; the dev/CI install pins torch to the CPU wheel.
    install_requires=["numpy", "opencv-python-headless", "pyyaml", "rosbags>=0.11", "filterpy", "onnx",
                      "torch", "tqdm", "matplotlib", "scipy"],
    # "scale": the approximate keyframe descriptor search (FAISS) for large maps; without it the
    # exact search is used (docs/place_recognition.md, "Scaling").
    extras_require={"test": ["pytest", "ruff", "evo"], "scale": ["faiss-cpu"]},
    zip_safe=False,
    entry_points={
        "console_scripts": [
            "rll = radar_lidar_loc.cli:main",
            "tracker = radar_lidar_loc.ros.tracker_node:main",
            "map_server = radar_lidar_loc.ros.map_server_node:main",
            "global_localizer = radar_lidar_loc.ros.global_localizer_node:main",
            "player = radar_lidar_loc.ros.player_node:main",
        ],
    },
)
