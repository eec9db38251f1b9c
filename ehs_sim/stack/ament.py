"""The stack's executables found the way ``ros2 run`` finds them: the package's install prefix
from the ament resource index, then ``lib/<package>/<executable>``; the environment the nodes
run in (this interpreter's prefix on ``AMENT_PREFIX_PATH``, loopback-only discovery).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ehs_control.core.errors import EhsError
from ehs_control.ros.contract import FASTDDS_PROFILE

__all__ = ["resolve_executable"]


def ament_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: os.environ) with this interpreter's prefix on AMENT_PREFIX_PATH,
    loopback-only discovery and the stack's Fast DDS profile, unless they are set."""
    env = dict(os.environ if env is None else env)
    paths = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in paths:
        paths.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(paths)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if FASTDDS_PROFILE.exists():
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    return env


def resolve_executable(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>`` via the ament index, as ``ros2 run`` does."""
    os.environ.update({"AMENT_PREFIX_PATH": ament_env()["AMENT_PREFIX_PATH"]})
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as err:
        raise EhsError(
            f"package {package!r} is not in the ament index ({os.environ['AMENT_PREFIX_PATH']}); "
            "install the project with 'pip install .' (editable installs drop the index markers)"
        ) from err
    path = prefix / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise EhsError(f"{path} is missing or not executable")
    return path
