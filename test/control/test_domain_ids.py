"""The tests' ROS domain ids: disjoint between the workers of one pytest-xdist session, and
drawn afresh by each session (a crashed session's leftover nodes must not answer the next)."""

from __future__ import annotations

import itertools

import pytest

from ehs_control.driver.conformance import domain_ids, session_offset


def _first(n: int, monkeypatch: pytest.MonkeyPatch, worker: int, uid: str) -> list[int]:
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    monkeypatch.setenv("PYTEST_XDIST_WORKER", f"gw{worker}")
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", uid)
    return list(itertools.islice(domain_ids(10, 179), n))


def test_workers_of_one_session_never_share_a_domain(monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = (_first(85, monkeypatch, w, "run-1") for w in (0, 1))
    assert set(a).isdisjoint(b)
    assert sorted(a) == list(range(10, 95)) and sorted(b) == list(range(95, 180))


def test_each_session_starts_elsewhere_in_its_slice(monkeypatch: pytest.MonkeyPatch) -> None:
    starts = {_first(1, monkeypatch, 0, f"run-{i}")[0] for i in range(20)}
    assert len(starts) > 10 and starts <= set(range(10, 95))
    assert session_offset(30) in range(30)
