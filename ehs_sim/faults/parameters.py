"""The cases that are not one stack run: an invalid parameter refused at start (the node exits,
naming it) and at run time (the set refused, the loop never stalled).
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from ehs_control.core.params import defaults
from ehs_control.ros.tool_node import LEAN_NODE
from ehs_sim.faults.fault_run import Outcome

#: How long the driver's loop may stall after a controller is killed (wall mode) [s]: a
#: loaded 2-core machine stalls Python loops 50-100 ms; the bug seen was 3 s.
LOOP_STALL_BOUND_S = 0.5


# -- standalone parameter cases ---------------------------------------------------------------
def bad_parameter_at_start(out: Path, env: dict[str, str]) -> Outcome:
    from ehs_sim.stack.ament import resolve_executable

    exe = resolve_executable("ehs_control", "ofnbsmc")
    t0 = time.monotonic()
    done = subprocess.run(
        [str(exe), "--ros-args", "-p", "safety.voltage_limit:=-1.0"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    dt = time.monotonic() - t0
    named = "safety.voltage_limit" in done.stderr and "outside" in done.stderr
    ok = done.returncode == 2 and named
    return Outcome(
        f"exit {done.returncode} after {dt:.1f} s",
        ok,
        done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "",
    )


def bad_parameter_at_run_time(out: Path, env: dict[str, str]) -> Outcome:
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParametersAtomically
    from rclpy.signals import SignalHandlerOptions

    from ehs_sim.stack.ament import resolve_executable

    exe = resolve_executable("ehs_control", "ofnbsmc")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    with (out / "logs" / "controller.log").open("w") as log:
        proc = subprocess.Popen(
            [str(exe)], env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("param_probe", context=context, **LEAN_NODE)
    try:
        set_c = node.create_client(SetParametersAtomically, "/controller/set_parameters_atomically")
        get_c = node.create_client(GetParameters, "/controller/get_parameters")
        if not set_c.wait_for_service(timeout_sec=30) or not get_c.wait_for_service(timeout_sec=5):
            return Outcome("no parameter service", False)

        def _call(client: Any, req: Any) -> Any:
            from rclpy.executors import SingleThreadedExecutor

            future = client.call_async(req)
            ex = SingleThreadedExecutor(context=context)
            ex.add_node(node)
            ex.spin_until_future_complete(future, timeout_sec=10)
            ex.remove_node(node)
            return future.result()

        def _p(name: str, value: Any) -> Parameter:
            if isinstance(value, float):
                v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
            else:
                v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
            return Parameter(name=name, value=v)

        # one good and one bad value in one atomic request: neither may be applied
        req = SetParametersAtomically.Request(
            parameters=[_p("safety.voltage_limit", 24.0), _p("safety.hold_ticks", -3)]
        )
        res = _call(set_c, req).result
        got = _call(get_c, GetParameters.Request(names=["safety.voltage_limit"])).values[0]
        kept = got.double_value == float(defaults()["controller"]["safety.voltage_limit"])
        ok = not res.successful and "read-only" in res.reason and kept  # nothing can change
        return Outcome(
            "rejected with a reason, nothing applied" if ok else "accepted",
            ok,
            f"reason: {res.reason}; voltage_limit still {got.double_value}",
        )
    finally:
        node.destroy_node()
        context.try_shutdown()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
