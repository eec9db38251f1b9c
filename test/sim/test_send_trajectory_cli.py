"""``ehs send-trajectory --start-in S`` says when the start had passed before the controller
acknowledged the message (it then takes the trajectory over at once), and only then (issue 26)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from ehs_sim.cli.main import main


class _FakeOperator:
    """An operator whose controller takes ``ack_s`` [s] to be found and to acknowledge."""

    ack_s = 0.0
    sent: list[int] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        del args, kwargs

    def parameters(self, node: str) -> Any:
        del node

        class _Params:
            def get(self, names: list[str], timeout: float) -> dict[str, int]:
                del timeout
                return dict.fromkeys(names, 1000)

        return _Params()

    def send_trajectory(self, points: Any, start_ns: int, node: str, timeout: float) -> int:
        del points, node, timeout
        time.sleep(self.ack_s)
        _FakeOperator.sent.append(start_ns)
        return 1

    def close(self) -> None:
        pass


@pytest.mark.parametrize(("start_in", "ack_s", "noted"), [(2.0, 0.0, False), (0.2, 0.5, True)])
def test_a_start_passed_before_the_ack_is_noted(  # noqa: PLR0913
    start_in: float, ack_s: float, noted: bool, tmp_path: Path, monkeypatch, capsys
) -> None:  # noqa: ANN001
    import ehs_sim.stack.operator as operator

    monkeypatch.setattr(operator, "Operator", _FakeOperator)
    monkeypatch.setattr(_FakeOperator, "ack_s", ack_s)
    csv = tmp_path / "moves.csv"
    csv.write_text("t,position\n1.0,0.3\n2.0,0.0\n")
    before = time.time_ns()
    assert main(["send-trajectory", str(csv), "--start-in", str(start_in)]) == 0
    after = time.time_ns()
    out = capsys.readouterr().out
    assert "sent 2 points" in out
    lead = round(start_in * 1e9)  # from the command's start, not from the acknowledgement
    assert before + lead <= _FakeOperator.sent[-1] <= after + lead - 10**9 * ack_s
    assert ("its start passed" in out) is noted, out
