"""Operator actions over ROS 2 (PyPI has no ``ros2 service call``): arm, disarm, reset, e-stop.

``ehs arm|disarm|reset|estop`` call these; ``ehs up`` arms the plant with :func:`call_trigger`
once the nodes are up, as an operator would. DDS stays on loopback unless the environment says
otherwise.
"""

from __future__ import annotations

import os
import time
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.ros.contract import TOPIC_ESTOP, latched_qos

__all__ = ["LEAN_NODE", "call_trigger", "publish_estop"]

#: Options of the short-lived tool nodes: no parameter services, no /rosout. Each endpoint of a
#: new participant has to be matched by every running node; measured here, a full rclpy node
#: joining stalled both 10 kHz Python loops by up to 250 ms.
LEAN_NODE = {"start_parameter_services": False, "enable_rosout": False}


def _context() -> tuple[Any, Any]:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ehs_sim.tools.up import ament_env

    os.environ.update(ament_env())  # loopback, the stack's DDS profile (before rclpy.init)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"ehs_ops_{os.getpid()}", context=context, **LEAN_NODE)
    return context, node


def call_trigger(service: str, timeout: float = 30.0) -> tuple[bool, str]:
    """Call a std_srvs/Trigger service; (success, message). EhsError if it never answers."""
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    context, node = _context()
    try:
        client = node.create_client(Trigger, service)
        if not client.wait_for_service(timeout_sec=timeout):
            raise EhsError(f"service {service} did not appear within {timeout:g} s")
        future = client.call_async(Trigger.Request())
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done() or future.result() is None:
            raise EhsError(f"service {service} did not answer within {timeout:g} s")
        result = future.result()
        return bool(result.success), str(result.message)
    finally:
        node.destroy_node()
        context.try_shutdown()


def publish_estop(engaged: bool, timeout: float = 10.0) -> tuple[int, int]:
    """Publish the latched e-stop (True = stop) and wait until every current subscriber
    acknowledged it; returns (how many subscribers there were, system time [ns] of the
    publish)."""
    from std_msgs.msg import Bool

    context, node = _context()
    try:
        pub = node.create_publisher(Bool, TOPIC_ESTOP, latched_qos())
        deadline = time.monotonic() + min(timeout, 2.0)
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)  # discovery
        published = time.time_ns()
        pub.publish(Bool(data=engaged))
        pub.wait_for_all_acked(timeout=_duration(timeout))
        return pub.get_subscription_count(), published
    finally:
        node.destroy_node()
        context.try_shutdown()


def _duration(seconds: float) -> Any:
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(seconds * 1e9))
