"""Named exceptions of the project; the ``ehs`` command maps every :class:`EhsError` to exit 2."""

from __future__ import annotations

__all__ = ["ConfigError", "EhsError", "OutputError", "TrajectoryError"]


class EhsError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(EhsError, ValueError):
    """A parameter file or override is invalid; the message names the offending key."""


class OutputError(EhsError):
    """An output file or directory cannot be written (disk full, permissions, not a directory);
    the message names the path and the cause."""


class TrajectoryError(EhsError, ValueError):
    """A reference trajectory is ill-defined (for example non-increasing times)."""
