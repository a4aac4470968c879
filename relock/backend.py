"""Which implementation runs a hot path: the compiled kernels (``relock.kernels``, numba) or
the pure-numpy reference. numba is optional; importing this module does not import it.
``RELOCK_BACKEND=numpy`` (or ``numba``) in the environment decides every "auto" choice, in
relock and in the simulator's kernels."""

from __future__ import annotations

import os
from functools import cache

__all__ = ["BACKENDS", "ENV_VAR", "numba_available", "use_numba"]

#: "auto": the kernels when numba is installed, else numpy; "numpy": the reference path;
#: "numba": the kernels (an error without numba)
BACKENDS = ("auto", "numpy", "numba")
#: environment variable that decides what "auto" means ("numpy" or "numba"; unset: auto)
ENV_VAR = "RELOCK_BACKEND"


@cache
def numba_available() -> bool:
    """numba imports (a broken install counts as absent). Imports it: call this only on
    the way to a kernel."""
    try:
        import numba  # noqa: F401
    except Exception:   # ImportError, or a numba / llvmlite mismatch at import
        return False
    return True


def use_numba(backend: str) -> bool:
    """Whether ``backend`` runs the compiled kernels; "numba" without numba installed raises
    ``ImportError``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}; allowed: {', '.join(BACKENDS)}")
    if backend == "auto":
        backend = os.environ.get(ENV_VAR, "auto") or "auto"
        if backend not in BACKENDS:
            raise ValueError(f"{ENV_VAR}={backend!r}; allowed: {', '.join(BACKENDS)}")
    if backend == "numpy":
        return False
    if not numba_available():
        if backend == "numba":
            raise ImportError("backend='numba' needs numba installed (pip install numba)")
        return False
    return True
