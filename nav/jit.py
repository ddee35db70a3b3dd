"""Compiled scalar kernels: numba when it is installed, the same code as plain Python if not.

The flight software's hot loops (the segment check of the planner, the scan matcher's
Gauss-Newton iterations, the mapper's scan update) are written once as scalar loops over
numpy arrays and decorated with :func:`kernel`. Without numba they run unchanged, only slower.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable)

try:  # numba is a dependency, but the kernels do not need it to be correct
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is absent
    HAVE_NUMBA = False


def kernel(fn: F) -> F:
    """``fn`` compiled with ``numba.njit(cache=True, nogil=True)``, or ``fn`` itself."""
    if not HAVE_NUMBA:
        return fn
    return njit(cache=True, nogil=True)(fn)  # type: ignore[return-value]
