"""Signed operator requests on live nodes (issue 25, "arm/reset"): the in-process executive
(``ofnbsmc -p driver:=sim``, lockstep: time holds while disarmed) refuses the plain Trigger arm
(``ros2 service call``), a request signed with another key and an unsigned e-stop release,
takes the signed ones; with ``auth.insecure`` the plain ones act as before. The topic
controller's reset likewise. The driver node's side is in the conformance suite."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_control.core.errors import EhsError  # noqa: E402
from ehs_control.core.params import load_config  # noqa: E402
from ehs_control.ros.auth import create_key  # noqa: E402


def _stack(tmp_path: Path, ros_env: dict[str, str], reap, *settings: str) -> None:  # noqa: ANN001
    """The in-process executive (lockstep, a long run: it stays up) and the trajectory node."""
    from ehs_sim.stack.processes import launch

    (tmp_path / "logs").mkdir(exist_ok=True)
    mcap = tmp_path / "run.mcap"
    cfg = load_config([], ["controller.law=pid", "run.duration=600.0", "controller.driver=sim",
                           f"controller.executive.mcap={mcap}", *settings])  # fmt: skip
    params = tmp_path / "params.yaml"
    params.write_text(cfg.to_ros_yaml())
    reap(launch("ehs_control", "ofnbsmc", "controller", params, tmp_path, ros_env))
    reap(launch("ehs_control", "trajectory", "trajectory", params, tmp_path, ros_env))


def _arm_when_running(op, deadline_s: float = 120.0) -> tuple[bool, str]:  # noqa: ANN001
    """Arm (as ``ehs arm --retry``): the loop exists once the reference has come."""
    deadline = time.monotonic() + deadline_s
    while True:
        ok, message = op.trigger("controller/arm", timeout=60)
        if ok or "not running yet" not in message or time.monotonic() > deadline:
            return ok, message
        time.sleep(0.2)


def _counters(tmp_path: Path) -> str:
    return (tmp_path / "logs" / "controller.log").read_text()


def test_in_process_arm_and_release_need_signed_requests(ros_env, tmp_path: Path, reap) -> None:  # noqa: ANN001
    from ehs_sim.stack.operator import Operator

    key = create_key(tmp_path / "stack.key")
    other = create_key(tmp_path / "other" / "stack.key")
    _stack(tmp_path, ros_env, reap, f"controller.auth.key_file={key}")
    op, plain, rogue = Operator(key_file=key), Operator(insecure=True), Operator(key_file=other)
    try:
        ok, message = plain.trigger("controller/arm", timeout=60)  # = ros2 service call
        assert not ok and "authenticated request" in message, message
        with pytest.raises(EhsError, match="no authenticated answer"):
            rogue.requests.retry_s = 0.5
            rogue.trigger("controller/arm", timeout=3)
        ok, message = _arm_when_running(op)
        assert ok, message
        assert op.trigger("controller/disarm")[0]  # open to anyone; time holds again
        assert plain.estop(True)[0] >= 1  # anyone may stop
        plain.estop(False)  # an unsigned release: ignored
        time.sleep(0.5)
        ok, message = op.trigger("controller/arm")
        assert not ok and "e-stop" in message, f"armed after an unsigned release: {message}"
        op.estop(False)  # the signed release
        ok, message = op.trigger("controller/arm")
        assert ok, message
        assert op.trigger("controller/disarm")[0]
    finally:
        for o in (op, plain, rogue):
            o.close()
    log = _counters(tmp_path)
    assert "refused plain ~/arm Trigger" in log, log[-2000:]
    assert "arm (signed request): ok" in log and "estop_release (signed request): ok" in log


def test_in_process_insecure_takes_the_plain_trigger(ros_env, tmp_path: Path, reap) -> None:  # noqa: ANN001
    from ehs_sim.stack.operator import Operator

    _stack(tmp_path, ros_env, reap, "controller.auth.insecure=true")
    plain = Operator(insecure=True)
    try:
        ok, message = _arm_when_running(plain)
        assert ok, message
        assert plain.trigger("controller/disarm")[0]
        plain.estop(True)
        time.sleep(0.5)
        assert not plain.trigger("controller/arm")[0]
        plain.estop(False)
        time.sleep(0.5)
        ok, message = plain.trigger("controller/arm")
        assert ok, message
        assert plain.trigger("controller/disarm")[0]
    finally:
        plain.close()


def test_topic_controller_reset_needs_a_signed_request(ros_env, tmp_path: Path) -> None:  # noqa: ANN001
    """The topic controller, in this process: the plain ``~/reset`` is refused with a key; a
    signed reset request is taken once and answered (signed); a replay of it is refused."""
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from ehs_control.nodes.controller import ControllerNode
    from ehs_control.ros.auth import RequestSigner, load_key

    key = create_key(tmp_path / "stack.key")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(
        "controller",
        context=context,
        parameter_overrides=[Parameter("auth.key_file", value=str(key))],
        enable_rosout=False,
    )
    c = ControllerNode(node, [])
    try:
        answered: list[str] = []
        c.requests.pub.publish = lambda msg: answered.append(msg.data)  # what it would send
        response = c.on_reset(Trigger.Request(), Trigger.Response())
        assert not response.success and "authenticated request" in response.message
        assert c.counters["resets"] == 0
        signer = RequestSigner(load_key(key), "/controller/request")
        _, text = signer.request("reset")
        c.requests.on_request(String(data=text))
        assert c.counters["resets"] == 1
        assert signer.answer(answered[-1]) == ("reset", 1, True, "no fault")
        c.requests.on_request(String(data=text))  # replayed
        assert c.counters["resets"] == 1 and len(answered) == 1
        assert c.requests.values()["replayed_requests"] == 1
        assert c.requests.values()["unsigned_triggers"] == 1
    finally:
        c.close()
        node.destroy_node()
        context.try_shutdown()
