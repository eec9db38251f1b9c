"""Fixtures for the tests at the top of test/ (the README's blocks)."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session")
def ros_domain() -> str:
    """The README blocks' ROS_DOMAIN_ID (they run one after another, each stopping what it
    started): EHS_DOC_DOMAIN if set, else 200 + this process's id modulo 30."""
    return os.environ.get("EHS_DOC_DOMAIN") or str(200 + os.getpid() % 30)
