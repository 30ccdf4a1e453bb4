from glob import glob

from setuptools import find_packages, setup

package_name = "agv_hw_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The built-in world ships inside the Python package so the pure cores find it
    # without an install space (agv_hw_sim.world.default_world_path).
    package_data={package_name: ["worlds/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="AGV stack maintainers",
    maintainer_email="agv-stack@example.org",
    description="Simulated differential-drive AGV hardware (180 deg LMS, wheel encoders, drive) plus MCAP record and play nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'agv_sim = agv_hw_sim.sim_node:main',
            'record = agv_hw_sim.record_node:main',
            'play = agv_hw_sim.play_node:main',
            'robot_state = agv_hw_sim.robot_state_node:main',
            'live_view = agv_hw_sim.live_view_node:main',
        ],
    },
)
