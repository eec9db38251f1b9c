"""The simulated plant passes the driver conformance suite (as a real pump driver must)."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from ehs_control.driver.conformance import *  # noqa: E402, F403 - the suite's tests and fixtures
