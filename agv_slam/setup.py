from glob import glob

import numpy
from setuptools import Extension, find_packages, setup

package_name = "agv_slam"

# The detector's compiled hot path (agv_slam/_detector_c.c): results identical to its numpy
# code, so no floating-point contraction (fused multiply-adds) and no fast-math.
detector_c = Extension(
    "agv_slam._detector_c",
    sources=["agv_slam/_detector_c.c"],
    include_dirs=[numpy.get_include()],
    extra_compile_args=["-ffp-contract=off", "-fno-fast-math"],
)
# The EKF's per-scan kernels (agv_slam/_ekf_c.c): the same floats as the numpy code.
ekf_c = Extension(
    "agv_slam._ekf_c",
    sources=["agv_slam/_ekf_c.c"],
    include_dirs=[numpy.get_include()],
    extra_compile_args=["-ffp-contract=off", "-fno-fast-math"],
)

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    ext_modules=[detector_c, ekf_c],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="AGV stack maintainers",
    maintainer_email="agv-stack@example.org",
    description="Pole-landmark detection (spike and cluster) and EKF-SLAM from wheel encoders and a 2D laser, live and offline.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'landmark_detector = agv_slam.detector_node:main',
            'ekf_slam = agv_slam.ekf_node:main',
            'slam_offline = agv_slam.offline:main',
            'mrclam_to_mcap = agv_slam.mrclam_convert:main',
        ],
    },
)
