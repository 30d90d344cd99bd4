"""ament_python package airdamper_rig: executables go to lib/airdamper_rig so `ros2 run` finds them."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "airdamper_rig"

# executable name -> module with a main(); the contract of DESIGN.md. Each console script starts through
# airdamper_rig.nodes.entry (the stop signals caught before the module's imports), which runs that main().
NODE_EXECUTABLES = {
    "cam_motor": "airdamper_rig.nodes.cam_motor",
    "lvdt_publisher": "airdamper_rig.nodes.lvdt_publisher",
    "pressure_controller": "airdamper_rig.nodes.pressure_controller",
    "transmissibility_estimator": "airdamper_rig.nodes.transmissibility_estimator",
    "sim_plant": "airdamper_rig.nodes.sim_plant",
    "bag_recorder": "airdamper_rig.nodes.bag_recorder",
    "foxglove_bridge": "airdamper_rig.nodes.foxglove_bridge",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.json")),
        (f"share/{PACKAGE}/config/campaigns", glob("config/campaigns/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    package_data={"airdamper_rig.view": ["static/*"], "airdamper_rig.net": ["fastdds_discovery.xml"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="airdamper_rig developers",
    maintainer_email="airdamper-rig@example.org",
    description="ROS 2 node graph for the air-damped quarter-car rig",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"{exe} = airdamper_rig.nodes.entry:{exe}" for exe in NODE_EXECUTABLES]
        + ["airdamper = airdamper_rig.cli.main:main"],
    },
)
