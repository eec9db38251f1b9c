"""The verbs on the ROS 2 stack: ``ehs up``, the operator calls (``arm``, ``disarm``, ``reset``,
``estop``, ``send-trajectory``), ``ehs view`` and ``ehs drive-sim``.
"""

from __future__ import annotations

import argparse
import os
import threading
from pathlib import Path
from typing import Any

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.ros.contract import TOPIC_ESTOP, namespaced
from ehs_sim.cli.args import (
    Progress,
    add_config_args,
    add_key_args,
    add_namespace_arg,
    add_output_args,
    add_run_args,
    config_from_args,
    num,
)
from ehs_sim.cli.limits import check_run_size
from ehs_sim.cli.simulate import run_overrides, verdict_status


def cmd_trigger(args: argparse.Namespace) -> int:
    """``ehs arm``, ``disarm``, ``reset``: one operator call to a running stack."""
    import time

    from ehs_sim.stack.operator import Operator

    service = f"{args.node.strip('/')}/{args.command}"
    deadline = time.monotonic() + args.timeout
    operator = Operator(args.namespace, args.key_file, args.insecure)
    try:
        while True:
            left = max(deadline - time.monotonic(), 0.1)
            ok, message = operator.trigger(service, timeout=left)
            if ok or not args.retry or time.monotonic() >= deadline:
                break
            time.sleep(0.1)  # refused (say "not running yet"): ask again until the timeout
    finally:
        operator.close()
    print(f"{args.command} {args.node}: {'ok' if ok else 'REFUSED'}: {message}")
    return 0 if ok else 1


def cmd_estop(args: argparse.Namespace) -> int:
    """``ehs estop``: engage (or release) the e-stop."""
    from ehs_sim.stack.operator import publish_estop

    n, _ = publish_estop(
        not args.release, args.timeout, args.namespace, args.key_file, args.insecure
    )
    what = "released" if args.release else "ENGAGED"
    topic = namespaced(TOPIC_ESTOP, args.namespace)
    print(f"e-stop {what} on {topic} ({n} subscriber(s) acknowledged)")
    return 0 if n else 1


def cmd_send_trajectory(args: argparse.Namespace) -> int:
    """``ehs send-trajectory``: a CSV of waypoints to a running controller."""
    import time

    from ehs_control.core.trajectories import Waypoints
    from ehs_sim.stack.operator import Operator

    traj = Waypoints.from_csv(args.file)  # checked here first: the message is well formed
    if args.at is not None:
        start_ns = round(args.at * 1e9)
    elif args.start_in is not None:
        start_ns = time.time_ns() + round(args.start_in * 1e9)
    else:
        start_ns = 0
    points = {
        "times": traj.times.tolist(),
        "positions": traj.positions.tolist(),
        "velocities": traj.velocities.tolist(),
        "accelerations": traj.accelerations.tolist(),
    }
    node = args.node.strip("/")
    operator = Operator(args.namespace)
    try:
        # the controller refuses a trajectory over its cap (logged there, unseen here): ask first
        try:
            cap = operator.parameters(node).get(["ros.max_trajectory_points"], timeout=args.timeout)
        except TimeoutError as err:
            raise EhsError(f"{err} within {args.timeout:g} s: is the controller running?") from None
        limit = int(cap["ros.max_trajectory_points"])
        if traj.times.size > limit:
            raise ConfigError(
                f"{args.file}: {traj.times.size} points, more than {node}'s "
                f"ros.max_trajectory_points = {limit}: it would refuse the trajectory"
            )
        n = operator.send_trajectory(points, start_ns, node=node, timeout=args.timeout)
    finally:
        operator.close()
    topic = f"{args.namespace.rstrip('/')}/{node}/joint_trajectory"
    print(f"sent {traj.times.size} points to {topic} ({n} subscriber(s) acknowledged)")
    if args.start_in is not None and n:
        _note_a_passed_start(start_ns, time.time_ns())
    return 0 if n else 1


def _note_a_passed_start(start_ns: int, acked_ns: int) -> None:
    """Say so when the wall-clock start had passed once the message was acknowledged (finding
    the controller took longer than ``--start-in``): the controller then takes the trajectory
    over at once (ehs_control.ros.trajectory_planner.LEAD_TICKS periods after it arrives),
    from the reference in force there, and its times count from that tick."""
    late_s = (acked_ns - start_ns) / 1e9
    if late_s > 0:
        print(
            f"note: its start passed {late_s:.2f} s before it was acknowledged (finding the "
            "controller took longer than --start-in): the controller starts it at once, from "
            "where the reference is then"
        )


def cmd_view(args: argparse.Namespace) -> int:
    """``ehs view``: a running stack served live to the Foxglove app."""
    import signal

    from ehs_sim.stack.ament import ament_env
    from ehs_sim.stack.view import serve

    os.environ.update(ament_env())
    stop = {"now": False}

    def _stop(signum: int, frame: object) -> None:
        del signum, frame
        stop["now"] = True

    previous = signal.signal(signal.SIGINT, _stop)

    def ready(port: int) -> None:
        if not args.quiet:
            print(
                f"serving the stack in {args.namespace} to Foxglove on ws://{args.host}:{port} "
                "(Open connection > Foxglove WebSocket; layout: config/foxglove_layout.json); "
                "Ctrl-C stops",
                flush=True,
            )

    try:
        sent = serve(
            args.namespace, args.host, args.port, args.rate, lambda: stop["now"], args.duration,
            ready,
        )  # fmt: skip
    finally:
        signal.signal(signal.SIGINT, previous)
    if not args.quiet:
        print(f"sent {sum(sent.values())} messages: {sent}")
    return 0


def cmd_drive_sim(args: argparse.Namespace) -> int:
    """``ehs drive-sim``: the simulated CiA 402 drive served on a CAN bus."""
    import signal

    from ehs_sim.stack.drive_server import CHANNEL, DriveServer

    cfg = config_from_args(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    server = DriveServer(cfg, args.port, args.socketcand_port).start()
    node_id = cfg["canopen"]["node_id"]
    print(
        f"ehs drive-sim: simulated CiA 402 drive, node {node_id}, on {server.url}\n"
        f"  driver side: -p canopen.bus.interface:=remote -p canopen.bus.channel:={server.url}",
        flush=True,
    )
    if server.socketcand is not None:
        print(
            f"  socketcand: interface='socketcand', host='127.0.0.1', "
            f"port={server.socketcand.port}, channel='{CHANNEL}' (any python-can master)",
            flush=True,
        )

    def note(figures: dict) -> None:
        if not args.quiet:
            print("  " + ", ".join(f"{k} {v}" for k, v in figures.items()), flush=True)

    inject = None if args.inject is None else (args.inject, args.inject_at)
    try:
        server.serve(args.duration, inject, stop.is_set, note)
    finally:
        server.stop()
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    """``ehs up``: the node stack run on the configuration, with ``simulate``'s outputs."""
    from ehs_sim.output.writers import RUN_FILES, prepare_out_dir
    from ehs_sim.stack.launch import up

    cfg = config_from_args(args, run_overrides(args))
    check_run_size(cfg)
    prepare_out_dir(Path(args.out), RUN_FILES)
    period = cfg["plant"]["period"]
    with Progress(f"ehs up ({args.mode})", "sim-s", period, not args.quiet) as bar:
        res = up(
            cfg,
            Path(args.out),
            mode=args.mode,
            timeout=args.timeout,
            progress=bar,
            every=args.every,
            plots=not args.no_plots,
            record=not args.no_record,
            state_every=args.state_every,
            driver=args.driver,
            namespace=args.namespace,
            view_port=args.view,
        )
    m, ros = res.metrics, res.nodes
    if not args.quiet:
        ctl = ros.get("controller", {})
        print(
            f"{res.result.law} on {m['trajectory']} ({args.mode}): RMSE {num(m['rmse_deg'])} deg, "
            f"{res.result.t.size} ticks at {ros['ticks_per_s']:.0f} ticks/s "
            f"(real-time factor {ros['real_time_factor']:.2f}); controller ticks "
            f"{ctl.get('ticks')}, gaps {ctl.get('tick_gaps')}, missed deadlines "
            f"{ctl.get('missed_deadlines')} -> {args.out}/"
        )
    return verdict_status(m, args.quiet)


def add_up(sub: Any) -> None:
    """The subparser of ``ehs up``."""
    p = sub.add_parser(
        "up",
        help="run recorder, trajectory, controller and plant as ROS 2 processes",
        description="Bring up the nodes (found through the ament index, as ros2 run does), arm "
        "the plant, run for --duration, stop them cleanly (also on Ctrl-C) and write the same "
        "outputs as 'simulate' from what the nodes exchanged, plus the recorder's run.mcap. "
        "DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set).",
    )
    p.add_argument(
        "--mode",
        choices=("sim", "wall"),
        default="sim",
        help="sim = lockstep on simulated time (deterministic, default); wall = real time",
    )
    add_run_args(p)
    p.add_argument(
        "--timeout",
        type=float,
        help="give up after this many seconds of wall time (default: wall mode 60 s + 1.5 x the "
        "duration; lockstep none, however slow the machine, but a run that shows no new tick "
        "for 60 s is given up)",
    )
    p.add_argument(
        "--driver",
        default="topic",
        metavar="NAME",
        help="topic = the actuator side as its own node over DDS (plant node, default); a driver "
        "plugin (sim) = that driver inside the controller's process: one real-time loop, every "
        "tick recorded to run.mcap from its ring (no recorder node)",
    )
    add_namespace_arg(p, "run every node in this namespace (-r __ns:=/NS): topics, services "
                       "and the log's channel names move there")  # fmt: skip
    p.add_argument(
        "--view",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="also serve the run live to the Foxglove app (ehs view) on PORT (default 8765)",
    )
    p.add_argument("--no-record", action="store_true", help="do not run the recorder (no run.mcap)")
    p.add_argument(
        "--state-every",
        type=int,
        metavar="N",
        help="publish (and so record) the per-tick read-outs /ehs/sim/truth, /ehs/driver/state "
        "and /ehs/controller/state every N ticks (default: 1 in sim, 10 in wall mode, where "
        "full rate costs the loops their periods); angle and command stay at full rate",
    )
    add_output_args(p)
    add_config_args(p)
    p.set_defaults(func=cmd_up)


def add_triggers(sub: Any) -> None:
    """The subparsers of ``arm``, ``disarm`` and ``reset``: operator calls to a running stack."""
    for name, node, what in (
        ("arm", "plant", "arm the actuator side (it starts disarmed and moves nothing)"),
        ("disarm", "plant", "disarm the actuator side (0 V)"),
        ("reset", "controller", "clear the controller's latched fault and reset its law"),
    ):
        text = (
            f"Call the std_srvs/Trigger service /NODE/{name}; exit 1 if it refuses."
            if name == "disarm"
            else f"Ask NODE to {name} by a request signed with the stack's key (/NODE/request; "
            f"the plain Trigger /NODE/{name} is refused unless auth.insecure); exit 1 if it "
            "refuses."
        )
        p = sub.add_parser(name, help=what, description=text)
        add_key_args(p)
        p.add_argument("--node", default=node, help=f"node name (default {node})")
        add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
        p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait (default 10)")
        p.add_argument(
            "--retry",
            action="store_true",
            help="ask again while the node refuses (e.g. 'not running yet'), until --timeout",
        )
        p.set_defaults(func=cmd_trigger, command=name)


def add_estop(sub: Any) -> None:
    """The subparser of ``ehs estop``."""
    p = sub.add_parser(
        "estop",
        help="engage (or --release) the e-stop on /ehs/estop",
        description="Publish std_msgs/Bool on the latched /ehs/estop: every actuator side goes to "
        "0 V and disarms at once, and refuses to arm until released. --release sends a signed "
        "request to every node on the e-stop (an unsigned false is ignored unless "
        "auth.insecure). Exit 1 if nobody listened.",
    )
    p.add_argument("--release", action="store_true", help="release instead (then re-arm)")
    add_key_args(p)
    add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for acks")
    p.set_defaults(func=cmd_estop)


def add_send_trajectory(sub: Any) -> None:
    """The subparser of ``ehs send-trajectory``."""
    p = sub.add_parser(
        "send-trajectory",
        help="send a CSV of waypoints to a running controller as a JointTrajectory",
        description="Read FILE.csv (header t,position[,velocity,acceleration]; t in s from the "
        "start), check it, and publish it as trajectory_msgs/JointTrajectory on "
        "/controller/joint_trajectory. The controller follows it from its start, reached from "
        "the reference in force, and holds the last point; it refuses (and logs why) a "
        "trajectory beyond its limits. Exit 1 if nobody listened.",
    )
    p.add_argument("file", metavar="FILE.csv")
    when = p.add_mutually_exclusive_group()
    when.add_argument(
        "--start-in", type=float, metavar="S", help="start S seconds from now (wall clock)"
    )
    when.add_argument(
        "--at", type=float, metavar="T", help="start at run-clock time T [s] (lockstep)"
    )
    p.add_argument("--node", default="controller", help="controller node name")
    add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for acks")
    p.set_defaults(func=cmd_send_trajectory)


def add_view(sub: Any) -> None:
    """The subparser of ``ehs view``."""
    p = sub.add_parser(
        "view",
        help="serve a running stack live to the Foxglove app (WebSocket)",
        description="Subscribe to the stack's topics and serve them over Foxglove's WebSocket "
        "protocol (foxglove-sdk): raw CDR with the ros2msg schemas, the per-tick topics "
        "decimated to --rate per topic, plus /ehs/view/tracking (e1 in deg). In the app: Open "
        "connection > Foxglove WebSocket > ws://127.0.0.1:8765, then import "
        "config/foxglove_layout.json. The same layout plays back run.mcap.",
    )
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument(
        "--rate", type=float, default=50.0, help="per-tick topics per second (default 50)"
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
    p.add_argument("--quiet", action="store_true", help="no messages")
    p.set_defaults(func=cmd_view)


def add_drive_sim(sub: Any) -> None:
    """The subparser of ``ehs drive-sim``."""
    p = sub.add_parser(
        "drive-sim",
        help="the simulated CiA 402 pump drive on a CAN bus served to other processes",
        description="Run the simulated CANopen CiA 402 drive (the plant behind its object "
        "dictionary) on a virtual CAN bus served by python-can-remote on 127.0.0.1, for the "
        "canopen402 driver in another process (canopen.bus.interface:=remote, "
        "canopen.bus.channel:=ws://127.0.0.1:PORT/). Ctrl-C stops it.",
    )
    p.add_argument("--port", type=int, default=54701, help="TCP port (default 54701; 0 = any)")
    p.add_argument(
        "--socketcand-port", type=int, metavar="P",
        help="also serve the bus socketcand-style on 127.0.0.1:P (0 = any) for third-party "
        "masters (python-can interface 'socketcand'; docs/canopen.md)",
    )  # fmt: skip
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: never)")
    p.add_argument(
        "--inject",
        choices=("over_current", "lost_heartbeat", "frozen_position", "bus_off"),
        help="inject this drive fault ...",
    )
    p.add_argument(
        "--inject-at", type=float, default=5.0, metavar="S",
        help="... when the drive's simulated time reaches S seconds (default 5)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no once-a-second status lines")
    add_config_args(p)
    p.set_defaults(func=cmd_drive_sim)
