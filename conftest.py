"""Before any test module: keep the source folder off ``sys.path``. ``python -m pytest`` (as
``colcon test`` runs it, from this folder) puts the folder first, and the tests would then import
the checkout's modules instead of the installed package (``pip install .``, or a colcon
workspace's ``install/``), whose ament index, config files and executables they drive."""

from __future__ import annotations

import os
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or os.getcwd()).resolve() != _HERE]
