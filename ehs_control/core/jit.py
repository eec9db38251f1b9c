"""The one place that imports numba.

Kernels are plain Python on floats and float64 arrays, compiled with ``njit(cache=True)``. Set
``NUMBA_DISABLE_JIT=1`` to run the same code as ordinary Python (slow, but debuggable and
coverage-friendly); the tests pass on both paths.
"""

from __future__ import annotations

from numba import njit

__all__ = ["njit"]
