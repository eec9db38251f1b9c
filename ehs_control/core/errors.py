"""Named exceptions of the controller core."""

from __future__ import annotations

__all__ = ["ConfigError", "EhsError", "TrajectoryError"]


class EhsError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(EhsError, ValueError):
    """A parameter file or override is invalid; the message names the offending key."""


class TrajectoryError(EhsError, ValueError):
    """A reference trajectory is ill-defined (for example non-increasing times)."""
