"""The EHS stack with ``ros2 launch``: trajectory, controller and (with ``driver:=topic``) the
plant node and the recorder, from the installed ``config/ehs.yaml``.

    ros2 launch ehs_control ehs.launch.py law:=pid mode:=wall namespace:=ehs1
    ros2 launch ehs_control ehs.launch.py driver:=sim record:=out/run.mcap

Arguments (``ros2 launch ehs_control ehs.launch.py --show-args``): ``law``, ``mode``
(``sim`` lockstep | ``wall``), ``trajectory`` (low | high | multisine | p2p), ``duration`` [s],
``driver`` (``topic`` = the plant as its own node over DDS; a driver plugin such as ``sim`` =
inside the controller's process), ``record`` (an MCAP path, '' = none), ``namespace``,
``params_file``, ``arm`` (the actuator side starts armed: the plant node's gate, or with an
in-process driver the controller's; false = arm it yourself with ``ehs arm``, a request signed
with the stack's key, in process ``ehs arm --node controller``). When the plant (in process:
the controller) has run ``duration`` it exits and the launch shuts the rest down; Ctrl-C stops
every node cleanly.
"""

from __future__ import annotations

import os
import tempfile
import time

from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    OpaqueFunction,
    RegisterEventHandler,
    SetEnvironmentVariable,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

ARGUMENTS = {
    "law": ("ofnbsmc", "control law: ofnbsmc, pid, eso-bsmc, dual-eso-bsmc, model-bsc"),
    "mode": ("sim", "sim = lockstep on simulated time (deterministic); wall = real time"),
    "trajectory": ("low", "reference: low, high, multisine, p2p"),
    "duration": ("5.0", "run length [s]"),
    "driver": ("topic", "topic = plant node over DDS; a driver plugin (sim) = in-process"),
    "record": ("", "MCAP path to record to ('' = no recording)"),
    "namespace": ("", "namespace of every node: topics and services move with it"),
    "params_file": ("", "parameter file (default: the installed config/ehs.yaml)"),
    "arm": ("true", "the actuator side starts armed (false: call ~/arm yourself)"),
}


def _nodes(context: LaunchContext) -> list:
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    share = FindPackageShare("ehs_control").perform(context)
    params = arg["params_file"] or os.path.join(share, "config", "ehs.yaml")
    mode, driver, record = arg["mode"], arg["driver"], arg["record"]
    duration = float(arg["duration"])
    arm = arg["arm"].lower() in ("true", "1", "yes")
    common = {"ros.clock_mode": mode}
    trajectory = {**common, "kind": arg["trajectory"]}
    controller = {**common, "law": arg["law"]}
    plant = {**common, "run.duration": duration, "safety.arm_on_start": arm}
    if mode == "wall":  # plant and reference start together, on a whole second 4 s ahead
        start = (time.time_ns() // 10**9 + 4) * 10**9
        trajectory["ros.start_ns"] = plant["ros.start_ns"] = start
    ns = arg["namespace"]
    if ns.strip("/"):  # rcl gives a node in /ns only the entries keyed /ns/<node> (or /**)
        from ehs_control.core.params import load_config

        with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
            f.write(load_config([params]).to_ros_yaml(namespace=ns))
        params = f.name

    from ehs_control.ros.contract import namespace_of, sim_time_args

    # lockstep: use_sim_time on the stack's clock (/clock; <ns>/clock in a namespace)
    sim_time = list(sim_time_args(mode, namespace_of(ns)))

    def node(package: str, executable: str, name: str, overrides: dict) -> Node:
        return Node(
            package=package,
            executable=executable,
            name=name,
            namespace=ns,
            parameters=[params, overrides],
            ros_arguments=sim_time,
            output="screen",
        )

    out = []
    if driver == "topic":
        if record:  # in lockstep every tick reaches the log, as under ``ehs up``
            from ehs_control.ros.contract import lockstep_recording

            held = lockstep_recording(mode)
            plant |= held["plant"]
            controller |= held["controller"]
            recorder = {"path": record, **common, **held["recorder"]}
            out.append(node("ehs_sim", "recorder", "recorder", recorder))
        main = node("ehs_sim", "plant", "plant", plant)
        out.append(main)
    else:  # the driver in the controller's process: its section holds the actuator gate
        from ehs_control.driver.interface import driver_class

        section = driver_class(driver).section
        controller.update(
            {"driver": driver, "run.duration": duration, f"{section}.safety.arm_on_start": arm}
        )
        if record:
            controller["executive.mcap"] = record
    ctl = node("ehs_control", "ofnbsmc", "controller", controller)
    if driver != "topic":
        main = ctl  # the loop's process: when it has run, the launch ends
    return [
        *out,
        node("ehs_control", "trajectory", "trajectory", trajectory),
        ctl,
        RegisterEventHandler(
            OnProcessExit(target_action=main, on_exit=[EmitEvent(event=Shutdown())])
        ),
    ]


def generate_launch_description() -> LaunchDescription:
    profile = FindPackageShare("ehs_control")
    return LaunchDescription(
        [
            *(
                DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()
            ),
            # loopback unless the caller says otherwise; the stack's Fast DDS profile
            SetEnvironmentVariable(
                "ROS_AUTOMATIC_DISCOVERY_RANGE",
                os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
            ),
            SetEnvironmentVariable(
                "FASTRTPS_DEFAULT_PROFILES_FILE",
                os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")
                or [profile, "/config/fastdds.xml"],
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
