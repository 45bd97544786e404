"""numba's threading layer for the project's compiled kernels (semantics, registration.planar).

numba picks its layer at the first parallel launch. By default it probes TBB first, and Debian 12's TBB is
older than numba wants (a warning). OpenMP (Debian's ``libgomp1``, installed by tools/setup_system.sh) runs the
planar ICP's parallel loop about 2x faster than numba's own ``workqueue`` pool on 2 cores; without libgomp the
workqueue pool is used.
"""

from __future__ import annotations


def choose_threading_layer() -> str:
    """Set numba's threading layer unless the user chose one (NUMBA_THREADING_LAYER); returns the choice."""
    import numba

    if numba.config.THREADING_LAYER == "default":
        try:
            from numba.np.ufunc import omppool  # noqa: F401  (fails without libgomp)

            numba.config.THREADING_LAYER = "omp"
        except ImportError:
            numba.config.THREADING_LAYER = "workqueue"
    return str(numba.config.THREADING_LAYER)
