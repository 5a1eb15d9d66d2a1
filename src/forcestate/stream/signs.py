"""The velocity reversals of the streamed engines, counted per chunk and merged.

The in-memory friction diagnostic (:func:`forcestate.fit.diagnostics.velocity_reversals`:
a sign term is not identifiable from fewer than 2 reversals) reads the used samples of
the whole record; the streamed engines keep a :class:`SignRun` per chunk in their
:class:`forcestate.stream.source.FitSums` and merge them with the sums.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NO_SIGNS", "SignRun", "sign_run"]


@dataclass(frozen=True)
class SignRun:
    """The velocity reversals of a run of used samples, mergeable across chunks.

    :func:`forcestate.fit.diagnostics.velocity_reversals` counts the sign changes of the
    non-zero velocities among the used samples of the whole record; a run keeps that
    count over its own samples, the signs of its first and last non-zero used velocity
    and the samples it spans, so that runs merged in any order of adjacent pieces
    (chunks forward, the smoother's chunks backward, Dask tasks in order) give the whole
    record's count.

    Attributes
    ----------
    reversals : int
        Sign changes within the run.
    first, last : int
        Record indices [samples] of the first and last row the run spans (-1: a run with
        no non-zero used velocity, which merges as nothing).
    first_sign, last_sign : float
        The signs (-1.0 or 1.0) of its first and last non-zero used velocity (0.0: none).
    """

    reversals: int = 0
    first: int = -1
    last: int = -1
    first_sign: float = 0.0
    last_sign: float = 0.0

    def merged(self, other: SignRun) -> SignRun:
        """The run of both pieces: ``other`` goes first when its samples all precede
        ``self``'s, else after (adjacent chunks either way; records pooled in turn)."""
        if other.first < 0:
            return self
        if self.first < 0:
            return other
        before, after = (other, self) if other.last < self.first else (self, other)
        change = int(before.last_sign != after.first_sign)
        return SignRun(
            before.reversals + after.reversals + change,
            before.first,
            after.last,
            before.first_sign,
            after.last_sign,
        )


NO_SIGNS = SignRun()  # a run with no non-zero used velocity (immutable: shared)


def sign_run(velocity: np.ndarray, used: np.ndarray, offset: int = 0) -> SignRun:
    """The :class:`SignRun` of one chunk, as :func:`~forcestate.fit.diagnostics.
    velocity_reversals` reads it: signs of the used velocities, zeros (and -0.0) dropped.

    Parameters
    ----------
    velocity : ndarray, shape (n,)
        x' [m/s] of the chunk's rows (finite: the engines refuse non-finite states).
    used : ndarray of bool, shape (n,)
        The chunk's used rows.
    offset : int
        Record index [samples] of the chunk's first row.
    """
    values = velocity[used]
    if values.size and not values.all():
        values = values[values != 0]
    if values.size == 0:
        return SignRun()
    negative = np.signbit(values)  # the sign of a non-zero value (a bool: cheaper)
    changes = int(np.count_nonzero(negative[1:] != negative[:-1]))
    signs = -1.0 if negative[0] else 1.0, -1.0 if negative[-1] else 1.0
    return SignRun(changes, int(offset), int(offset + velocity.size - 1), *signs)
