"""Process set-up: BLAS on one thread (the linear algebra is on small matrices), and numpy's
large arrays on ordinary pages for the command line."""

from __future__ import annotations

import functools
import os
import sys


@functools.cache
def _blas_controller():
    """The threadpoolctl controller of the loaded BLAS libraries (inspected once)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def single_threaded_blas():
    """Context in which BLAS runs on one thread.

    The estimator design and the fit do their linear algebra on tiny matrices (the 7 x 7
    exponential of the Van Loan discretisation, the 4 x 4 Riccati equation, the normal
    equations) or on tall thin ones; a multi-threaded OpenBLAS wakes its threads for each
    call, which costs milliseconds a call when the cores are busy (measured: the smoother's
    design on a 1e6-sample record took 10.9 s with the default threads on a loaded 2-core
    machine, 1.7 s on one).  The heavy loops are numba kernels and FFTs, which are not BLAS.
    """
    return _blas_controller().limit(limits=1, user_api="blas")


def one_blas_thread_at_load() -> bool:
    """Have OpenBLAS start one thread when it loads, for a process that runs forcestate.

    For the command line, called before numpy is imported; a no-op (returns False) when
    numpy is already loaded or ``OPENBLAS_NUM_THREADS`` is set (the user's choice wins).
    Every BLAS call of identify runs inside :func:`single_threaded_blas` anyway, so the
    worker threads that numpy's and scipy's OpenBLAS start at load are only a cost: about
    0.2-0.3 CPU-s and 0.05-0.1 s of wall time per command on the 2-core machine (measured
    on ``forcestate identify`` of a 2e4-sample record).
    """
    if "numpy" in sys.modules or "OPENBLAS_NUM_THREADS" in os.environ:
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    return True


def on_one_blas_thread(function):
    """Decorator: run ``function`` inside :func:`single_threaded_blas`."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with single_threaded_blas():
            return function(*args, **kwargs)

    return wrapper
