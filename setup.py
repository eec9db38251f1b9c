"""ament_python-compatible setup: one distribution, two ROS package names (ehs_control, ehs_sim).

``pip install .`` and ``colcon build`` both install the ament resource markers, package.xml and
config files (data_files). Editable installs drop data_files (see README).
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ehs_stack"
ROS_PACKAGES = ("ehs_control", "ehs_sim")

CONFIG = sorted(
    glob("config/*.yaml") + glob("config/*.xml") + glob("config/*.json") + glob("config/*.eds")
)

data_files = [
    (
        "share/ament_index/resource_index/packages",
        [f"resource/{p}" for p in (PACKAGE, *ROS_PACKAGES)],
    ),
    (f"share/{PACKAGE}/config", CONFIG),
]
for pkg in ROS_PACKAGES:
    data_files += [
        (f"share/{pkg}", ["package.xml"]),
        (f"share/{pkg}/config", CONFIG),
        # `ros2 run <pkg> <exe>` looks for <prefix>/lib/<pkg>/<exe> (executable bit kept)
        (f"lib/{pkg}", sorted(glob(f"executables/{pkg}/*"))),
        # `ros2 launch ehs_control ehs.launch.py` (and ehs_sim) finds them here
        (f"share/{pkg}/launch", sorted(glob("launch/*.launch.*"))),
    ]
# the distribution's own package.xml, explicitly and last: colcon-ros maps each source file to
# one destination (the last listed) and checks that package.xml goes to share/ehs_stack
data_files.append((f"share/{PACKAGE}", ["package.xml"]))

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["ehs_control", "ehs_control.*", "ehs_sim", "ehs_sim.*"]),
    package_data={"ehs_sim.data": ["*.json"]},
    data_files=data_files,
    python_requires=">=3.10",
    install_requires=[
        "numpy>=1.26",
        "numba>=0.59",
        "scipy>=1.11",
        "pyyaml>=6",
        "matplotlib>=3.7",
        "tqdm>=4.60",
        "mcap>=1.1",
        "zstandard>=0.19",  # the MCAP writer compresses its chunks itself
        # the canopen402 driver: CANopen (CiA 301/402) on python-can; python-can-remote
        # serves a bus to other processes (ehs drive-sim)
        "canopen>=2.3",
        "python-can>=4.3",
        "python-can-remote>=0.3",
        # ehs montecarlo / sweep: runs.parquet
        "pandas>=2",
        "pyarrow>=14",
    ],
    extras_require={
        # ROS 2 Jazzy from PyPI wheels; on a full ROS install, rclpy comes from the distro
        # instead and this extra is not needed.
        "ros": [
            "ros-jazzy-rclpy[fastrtps]",
            "ros-jazzy-common-interfaces",
            "foxglove-sdk>=0.30",  # ehs view: the live WebSocket server of the Foxglove app
        ],
        # independent MCAP readers the tests check our files against
        "test": [
            "pytest>=7",
            "pytest-timeout>=2.2",
            "pytest-xdist>=3.5",  # the suite on every core (scripts/test.sh: -n auto)
            "pandas>=2",
            "ruff==0.17.7",
            "mcap-ros2-support>=0.5",
            "rosbags>=0.10",
            "pymcap-cli>=0.34",  # a second MCAP checker (its doctor)
            "websockets>=12",  # a Foxglove WebSocket client for the ehs view test
            "yourdfpy>=0.0.56",  # a URDF parser (with trimesh) for the robot description
            # the ROS user's way: colcon build / test / test-result in a workspace
            "colcon-common-extensions>=0.3",
        ],
        # ehs montecarlo / sweep --scheduler tcp://HOST:8786: a Dask distributed cluster
        "cluster": ["distributed>=2024.1"],
        # ehs tune --method optuna
        "tune": ["optuna>=3.6"],
        # the Sphinx site in docs/ (scripts/test.sh builds it with warnings as errors)
        "docs": [
            "sphinx==8.1.3",
            "myst-parser==4.0.1",
            "furo==2025.12.19",
            "sphinx-argparse==0.6.1",
        ],
    },
    zip_safe=False,
    maintainer="EHS stack maintainers",
    maintainer_email="ehs-stack@example.com",
    description="ROS 2 control stack and offline engine for an electro-hydrostatic actuator",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ehs = ehs_sim.cli.main:main",
        ],
        # driver plugins (ehs_control.driver.interface): name = module:ActuatorDriver class
        "ehs_control.drivers": [
            "sim = ehs_sim.drivers.sim:SimDriver",
            "canopen402 = ehs_control.driver.canopen402:Canopen402Driver",
        ],
        # parameter sections (ehs_control.core.params.registry): section name = the module that
        # registers it; all are imported on the schema's first use, whatever was imported first
        "ehs_control.parameters": [
            "plant = ehs_sim.core.plant_params",
            "controller = ehs_control.nodes.controller_params",
            "trajectory = ehs_control.core.trajectory_params",
            "run = ehs_sim.core.run_params",
            "recorder = ehs_sim.nodes.recorder_params",
            "canopen = ehs_control.driver.canopen402_params",
        ],
        # simulated drives the canopen402 driver starts on an in-process bus
        "ehs_control.bus_simulators": [
            "canopen402 = ehs_sim.drivers.cia402_drive:SimulatedCia402Drive",
        ],
    },
)
