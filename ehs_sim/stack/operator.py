"""Operator actions over ROS 2 (PyPI has no ``ros2 service call``): arm, disarm, reset, e-stop.

``ehs arm|disarm|reset|estop`` call these; ``ehs up`` arms the plant with :func:`call_trigger`
once the nodes are up, as an operator would. DDS stays on loopback unless the environment says
otherwise. What lets the pump move again (arm, reset, the e-stop's release) goes as a signed
request (:mod:`ehs_control.ros.requests`) with the stack's key: ``key_file``, else the user's
default key (as the nodes started by hand); ``insecure`` uses the plain Trigger and the
unsigned release instead (nodes with ``auth.insecure``). Stopping needs no key.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.ros.auth import REQUEST_OPS, node_key
from ehs_control.ros.contract import TOPIC_ESTOP, latched_qos, node_topic
from ehs_control.ros.tool_node import LEAN_NODE

__all__ = ["Operator", "call_trigger", "publish_estop"]

#: A Trigger request unanswered this long is sent again [s].
RETRY_S = 2.0


class Operator:
    """One lean tool node for a series of operator actions (services, e-stop).

    Joining the graph is what costs the running nodes (see ``LEAN_NODE``): a script that acts
    during a run creates one Operator before the run and reuses it. Close it when done.
    """

    def __init__(
        self, namespace: str = "/", key_file: str | os.PathLike[str] = "", insecure: bool = False
    ) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from ehs_control.ros.requests import RequestClient
        from ehs_sim.stack.ament import ament_env

        #: the stack's key (None: insecure); ConfigError naming the file if it is unusable
        self.key, _ = node_key({"auth.key_file": str(key_file), "auth.insecure": insecure})
        os.environ.update(ament_env())  # loopback, the stack's DDS profile (before rclpy.init)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        #: relative service and topic names (``plant/arm``) resolve in this namespace
        self.node = rclpy.create_node(
            f"ehs_ops_{os.getpid()}", namespace=namespace, context=self.context, **LEAN_NODE
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.estop_pub: Any = None
        self.requests = RequestClient(self.node, self.key, self._spin)

    def _spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def trigger(
        self, service: str, timeout: float = 30.0, alive: Callable[[], str] | None = None
    ) -> tuple[bool, str]:
        """``<node>/<op>``: arm and reset as a signed request to the node (with a key), the
        others (disarm) as a std_srvs/Trigger call; (success, message). EhsError if it never
        answers, or as soon as ``alive()`` names a reason to give up (the process exited)."""
        node_path, _, operation = service.rpartition("/")
        if self.key is not None and operation in REQUEST_OPS and node_path:
            return self.requests.call(node_path, operation, timeout, alive)
        return self.call_service(service, timeout, alive)

    def call_service(
        self, service: str, timeout: float = 30.0, alive: Callable[[], str] | None = None
    ) -> tuple[bool, str]:
        """Call the std_srvs/Trigger ``service`` as it is (unsigned); (success, message)."""
        from std_srvs.srv import Trigger

        # a client per call: one made for a server that has since restarted waits for ever
        client = self.node.create_client(Trigger, service)
        try:
            deadline = time.monotonic() + timeout
            while not client.wait_for_service(timeout_sec=min(0.5, timeout)):
                why = alive() if alive is not None else ""
                if why:
                    raise EhsError(f"service {service}: {why}")
                if time.monotonic() >= deadline:
                    raise EhsError(f"service {service} did not appear within {timeout:g} s")
            deadline = time.monotonic() + timeout
            pending: list[Any] = []
            while True:
                # a request sent before the server's reply writer has matched us is lost (DDS
                # discovery is not atomic), so ask again; Trigger services here are idempotent.
                # Earlier requests stay pending: a server slower than RETRY_S (a loaded loop
                # answers between its blocks) still gets its answer taken.
                pending.append(client.call_async(Trigger.Request()))
                retry_at = min(time.monotonic() + RETRY_S, deadline)
                while time.monotonic() < retry_at:
                    done = next((f for f in pending if f.done() and f.result() is not None), None)
                    if done is not None:
                        for f in pending:
                            if f is not done:
                                client.remove_pending_request(f)
                        result = done.result()
                        return bool(result.success), str(result.message)
                    self.executor.spin_once(timeout_sec=min(0.05, RETRY_S))
                if time.monotonic() >= deadline:
                    for f in pending:
                        client.remove_pending_request(f)
                    raise EhsError(f"service {service} did not answer within {timeout:g} s")
        finally:
            self.node.destroy_client(client)

    def estop(self, engaged: bool, timeout: float = 10.0) -> tuple[int, int]:
        """Engage (True) or release the e-stop; returns (how many e-stop subscribers there
        were, system time [ns] of the publish or the first release request).

        Engaging publishes the latched ``/ehs/estop`` true and waits until every current
        subscriber acknowledged it. With a key, releasing sends a signed ``estop_release`` to
        every node on the e-stop with a request channel (:meth:`release`); without one
        (``insecure``) it publishes false."""
        if engaged or self.key is None:
            return self.publish_estop(engaged, timeout)
        return self.release(timeout)

    def release(self, timeout: float = 10.0) -> tuple[int, int]:
        """The signed e-stop release: first this node's own latched true is withdrawn (a node
        joining later must not read it), then each e-stop subscriber that has a request channel
        is asked; EhsError unless every one released. (subscribers, time [ns] of the first
        request)."""
        if self.estop_pub is not None:
            self.node.destroy_publisher(self.estop_pub)
            self.estop_pub = None
        topic = self.node.resolve_topic_name(node_topic(TOPIC_ESTOP))
        deadline = time.monotonic() + min(timeout, 2.0)
        while not (nodes := self._estop_nodes(topic)) and time.monotonic() < deadline:
            self._spin(0.05)  # discovery
        published, answered = 0, 0
        for path in nodes:
            wait = time.monotonic() + min(timeout, 2.0)  # its channel: a recorder has none
            while not self.requests.has_channel(path) and time.monotonic() < wait:
                self._spin(0.05)
            if not self.requests.has_channel(path):
                continue
            published = published or time.time_ns()
            ok, message = self.requests.call(path, "estop_release", timeout)
            if not ok:
                raise EhsError(f"{path}: the e-stop release was refused: {message}")
            answered += 1
        if nodes and not answered:
            raise EhsError(f"no node on {topic} took a signed release ({', '.join(nodes)})")
        return len(nodes), published

    def _estop_nodes(self, topic: str) -> list[str]:
        """The full names of the nodes subscribed to ``topic`` (this one excluded)."""
        own = self.node.get_fully_qualified_name()
        names = set()
        for info in self.node.get_subscriptions_info_by_topic(topic):
            ns = info.node_namespace.rstrip("/")
            names.add(f"{ns}/{info.node_name}")
        return sorted(names - {own})

    def publish_estop(self, engaged: bool, timeout: float = 10.0) -> tuple[int, int]:
        """Publish the latched ``/ehs/estop`` (True = stop; False, unsigned, releases only
        nodes with ``auth.insecure``) and wait until every current subscriber acknowledged it;
        returns (how many subscribers there were, system time [ns] of the publish)."""
        from std_msgs.msg import Bool

        if self.estop_pub is None:
            self.estop_pub = self.node.create_publisher(
                Bool, node_topic(TOPIC_ESTOP), latched_qos()
            )
            deadline = time.monotonic() + min(timeout, 2.0)
            while self.estop_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)  # discovery
        published = time.time_ns()
        self.estop_pub.publish(Bool(data=engaged))
        self.estop_pub.wait_for_all_acked(timeout=_duration(timeout))
        return self.estop_pub.get_subscription_count(), published

    def parameters(self, node: str) -> Any:
        """Node ``node``'s parameters through rclpy's parameter client, as ``ros2 param set``
        and ``get`` reach them (:class:`~ehs_control.ros.remote_parameters.RemoteParameters`:
        ``.set({name: value})`` -> {name: (successful, reason)}, ``.get(names)``)."""
        from ehs_control.ros.remote_parameters import RemoteParameters

        def wait(future: Any, timeout: float) -> None:
            self.executor.spin_until_future_complete(future, timeout_sec=timeout)

        return RemoteParameters(self.node, node, wait)

    def send_trajectory(
        self, points: dict[str, Any], start_ns: int, node: str = "controller", timeout: float = 10.0
    ) -> int:
        """Publish a ``trajectory_msgs/JointTrajectory`` (``times`` [s], ``positions`` and
        optional ``velocities`` / ``accelerations``) to ``<node>/joint_trajectory``, stamped
        ``start_ns`` (run clock; 0 = the next period); returns the subscribers that got it."""
        from builtin_interfaces.msg import Duration, Time
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from ehs_control.ros.contract import JOINT_NAME

        pub = self.node.create_publisher(JointTrajectory, f"{node}/joint_trajectory", 10)
        try:
            deadline = time.monotonic() + timeout
            while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)  # discovery
            msg = JointTrajectory(joint_names=[JOINT_NAME])
            msg.header.stamp = Time(sec=start_ns // 10**9, nanosec=start_ns % 10**9)
            for i, t in enumerate(points["times"]):
                ns = round(t * 1e9)
                pt = JointTrajectoryPoint(
                    positions=[points["positions"][i]],
                    time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9),
                )
                for field in ("velocities", "accelerations"):
                    if points.get(field) is not None:
                        setattr(pt, field, [points[field][i]])
                msg.points.append(pt)
            pub.publish(msg)
            if not pub.wait_for_all_acked(timeout=_duration(timeout)):
                raise EhsError(
                    f"{node}/joint_trajectory: not acknowledged within {timeout:g} s (the "
                    "controller may not have it)"
                )
            return pub.get_subscription_count()
        finally:
            self.node.destroy_publisher(pub)

    def close(self) -> None:
        # the executor first: left to the garbage collector after the context's shutdown, its
        # __del__ prints "Exception ignored ... InvalidHandle" at exit
        self.requests.close()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def call_trigger(
    service: str,
    timeout: float = 30.0,
    alive: Callable[[], str] | None = None,
    namespace: str = "/",
    key_file: str | os.PathLike[str] = "",
    insecure: bool = False,
) -> tuple[bool, str]:
    """One operator action from a fresh :class:`Operator` in ``namespace`` (see
    :meth:`Operator.trigger`: arm and reset signed; a relative ``service`` resolves there)."""
    operator = Operator(namespace, key_file, insecure)
    try:
        return operator.trigger(service, timeout, alive)
    finally:
        operator.close()


def publish_estop(
    engaged: bool,
    timeout: float = 10.0,
    namespace: str = "/",
    key_file: str | os.PathLike[str] = "",
    insecure: bool = False,
) -> tuple[int, int]:
    """One e-stop engage or release from a fresh :class:`Operator` in ``namespace``
    (:meth:`Operator.estop`)."""
    operator = Operator(namespace, key_file, insecure)
    try:
        return operator.estop(engaged, timeout)
    finally:
        operator.close()


def _duration(seconds: float) -> Any:
    from rclpy.duration import Duration

    return Duration(nanoseconds=int(seconds * 1e9))
