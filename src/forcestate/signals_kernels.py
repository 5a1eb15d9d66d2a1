"""The compiled (numba) interpolation the simulators' kernels call between samples.

Apart from :mod:`forcestate.signals` so that importing the signal helpers (as every
identification does) does not load numba; :mod:`forcestate.signals` still gives
``cubic_lagrange`` (a lazy attribute that imports this module).
"""

from __future__ import annotations

import numba


@numba.njit(cache=True)
def cubic_lagrange(values, index, fraction):
    """Value between samples ``index`` and ``index + 1`` by 4-point cubic Lagrange.

    ``fraction`` in [0, 1] is the position between the two samples; the four nearest
    samples inside the record are used (one-sided at the ends).  Local error O(h^4).
    """
    n = values.size
    j = min(max(index - 1, 0), n - 4)
    t = index + fraction - j
    f0, f1, f2, f3 = values[j], values[j + 1], values[j + 2], values[j + 3]
    return (
        -f0 * (t - 1.0) * (t - 2.0) * (t - 3.0) / 6.0
        + f1 * t * (t - 2.0) * (t - 3.0) / 2.0
        - f2 * t * (t - 1.0) * (t - 3.0) / 2.0
        + f3 * t * (t - 1.0) * (t - 2.0) / 6.0
    )
