"""The five-tap filter of the gain restoration (:mod:`forcestate.fit.consistency`), in numpy.

It was a numba loop; numpy in blocks of ``BLOCK`` samples takes the same products and sums
them in the same order (bitwise the same result) in about twice its time (0.06 against
0.03 CPU-s per channel of 1e7 samples), and a run that imports no numba saves ~1.7 CPU-s
of start-up.  ``numpy.convolve`` is not used: it makes a call per output sample
(0.7 s for 1e7 samples).
"""

from __future__ import annotations

import numpy as np

BLOCK = 1 << 16  # samples filtered per block (a padded copy and a product of this size)


def five_taps(values, taps, before, after, out) -> None:
    """out[k] = sum_j taps[4 - j] values[k - 2 + j], j = 0..4, summed in that order.

    Parameters
    ----------
    values : ndarray, shape (n,)
        The samples (any unit).
    taps : ndarray, shape (5,)
        The filter's taps (dimensionless).
    before, after : ndarray, shape (2,)
        The two samples past either end (values[-2], values[-1] and values[n],
        values[n + 1]).
    out : ndarray, shape (n,)
        Written with the filtered samples; it may be ``values`` itself (each block's
        samples are copied, with the two behind it as they were, before it is written).
    """
    n = values.size
    padded = np.empty(min(n, BLOCK) + 4)  # values[lo - 2 : hi + 2] of a block lo:hi
    product = np.empty(min(n, BLOCK))
    padded[:2] = before
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        m = hi - lo
        padded[2 : m + 2] = values[lo:hi]
        ahead = values[hi : hi + 2]  # not written yet; past the end, ``after``
        padded[m + 2 : m + 2 + ahead.size] = ahead
        padded[m + 2 + ahead.size : m + 4] = after[: 2 - ahead.size]
        # summed straight into out[lo:hi]: the block is in ``padded`` and its two ahead
        # are read, so writing it changes no sample still to be read
        total = out[lo:hi]
        np.multiply(padded[:m], taps[4], out=total)
        for j in (1, 2, 3, 4):
            np.multiply(taps[4 - j], padded[j : j + m], out=product[:m])
            total += product[:m]
        padded[:2] = padded[m : m + 2]  # the next block's two behind, as they were
