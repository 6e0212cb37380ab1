"""ament_python package definition for structctl_ros.

``colcon build`` installs every node executable into ``lib/structctl_ros`` (setup.cfg),
which is where ``ros2 run structctl_ros <node>`` looks; a plain ``pip install .`` works too.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "structctl_ros"

NODES = ("plant_sim", "estimator", "controller", "supervisor", "recorder", "player")

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="structctl_ros developers",
    maintainer_email="structctl@example.com",
    description="Active control of flexible structures as ROS 2 nodes.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"{node} = {PACKAGE}.nodes.{node}:main" for node in NODES]
        + [f"structctl = {PACKAGE}.cli:main"],
    },
)
