"""Another node's parameters, the way ``ros2 param set`` / ``get`` reach them (rclpy's
parameter client), and what ``/parameter_events`` says about them: an operator's or an
attacker's view, for the conformance suite, the fault suite and tests."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["RemoteParameters"]


def _poll(future: Any, timeout: float) -> None:
    """Wait for ``future`` while another thread spins its node."""
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.005)


class RemoteParameters:
    """Set and get the parameters of node ``target`` from ``node``. ``wait(future, timeout)``
    completes a request: by default the caller spins ``node`` from another thread; an
    executor's ``spin_until_future_complete`` fits too."""

    def __init__(
        self,
        node: Any,
        target: str,
        wait: Callable[[Any, float], None] = _poll,
    ) -> None:
        from rclpy.parameter_client import AsyncParameterClient

        self.target = target if target.startswith("/") else f"/{target}"
        self.client = AsyncParameterClient(node, self.target)
        self.wait = wait
        #: names of target's parameters that an event said were changed (its declarations at
        #: start are events of new parameters, not changes)
        self.changed: list[str] = []
        self.events = self.client.on_parameter_event(self._on_event)

    def _on_event(self, msg: Any) -> None:
        if msg.node == self.target:
            self.changed += [p.name for p in msg.changed_parameters]

    def _result(self, future: Any, timeout: float) -> Any:
        self.wait(future, timeout)
        if not future.done() or future.result() is None:
            raise TimeoutError(f"{self.target}'s parameter service did not answer")
        return future.result()

    def _ready(self, timeout: float) -> None:
        if not self.client.wait_for_services(timeout_sec=timeout):
            raise TimeoutError(f"no parameter services of {self.target}")
        deadline = time.monotonic() + timeout  # the target's events must be heard (2 writers)
        while self.events.get_publisher_count() < 2 and time.monotonic() < deadline:
            time.sleep(0.01)

    def set(self, values: dict[str, Any], timeout: float = 10.0) -> dict[str, tuple[bool, str]]:
        """Set each of ``values`` (one request); {name: (successful, reason)}."""
        from rclpy.parameter import Parameter

        self._ready(timeout)
        params = [Parameter(k, value=v) for k, v in values.items()]
        done = self._result(self.client.set_parameters(params), timeout)
        return {p.name: (r.successful, r.reason) for p, r in zip(params, done.results, strict=True)}

    def get(self, names: Sequence[str], timeout: float = 10.0) -> dict[str, Any]:
        """The values of ``names`` as the target node reports them."""
        from rclpy.parameter import parameter_value_to_python

        self._ready(timeout)
        done = self._result(self.client.get_parameters(list(names)), timeout)
        return {n: parameter_value_to_python(v) for n, v in zip(names, done.values, strict=True)}
