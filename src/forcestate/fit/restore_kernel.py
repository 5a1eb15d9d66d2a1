"""The compiled (numba) five-tap filter of the gain restoration (:mod:`forcestate.fit.consistency`).

Kept apart so that importing the consistency check does not load numba.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, nogil=True)
def five_taps(values, taps, before, after, out):  # pragma: no cover
    """out[k] = sum_j taps[4 - j] values[k - 2 + j], j = 0..4, summed in that order.

    ``before`` and ``after``: the two samples past either end (values[-2], values[-1] and
    values[n], values[n + 1]).  ``out`` may be ``values`` itself: the two samples behind are
    kept as they were, the two ahead are not written yet.
    """
    n = values.size
    back2, back1 = before[0], before[1]
    for k in range(n):
        here = values[k]
        if k + 2 < n:  # the interior (the branch is predicted)
            ahead1, ahead2 = values[k + 1], values[k + 2]
        elif k + 1 < n:
            ahead1, ahead2 = values[k + 1], after[0]
        else:
            ahead1, ahead2 = after[0], after[1]
        total = back2 * taps[4]
        total += taps[3] * back1
        total += taps[2] * here
        total += taps[1] * ahead1
        total += taps[0] * ahead2
        out[k] = total
        back2, back1 = back1, here
