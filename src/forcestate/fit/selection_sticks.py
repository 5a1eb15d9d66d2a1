"""The breakaway rows of the streamed term selection (:mod:`forcestate.fit.selection_stats`).

The sticks are found chunk by chunk in pass 1 (:class:`_StickScanner`, the rule of
:func:`forcestate.fit.linear.breakaway_samples`), stacked when their weight at the plain
fit's RMS residual exists (:func:`_candidate_sticks`, which fixes the rows' ranks and so
the cells), and weighted at the residual's autocorrelation time and RMS once pass 2 has
read them (:func:`_weighted_sticks`), as :func:`forcestate.fit.sticks.stick_stack` stacks
them in memory.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import MIN_STICK_SAMPLES, NOISE_MULTIPLE
from forcestate.fit.sticks import stick_weight

if TYPE_CHECKING:
    from forcestate.fit.selection_stats import LagSums, SelectionChunk, _PlainFit


class _StickScanner:
    """:func:`forcestate.fit.linear.breakaway_samples` chunk by chunk (the same rule).

    A low run (|x'| < NOISE_MULTIPLE scale) of at least ``min_stick`` samples, not at the
    record's start or end, is a stick when a fitted sample follows within ``min_stick``
    samples of its end with no sign change before it; its last sample is the breakaway
    row.  The open run and each candidate's look-ahead are carried across chunks.
    """

    def __init__(self, scale: float | None, min_stick: int = MIN_STICK_SAMPLES):
        self.scale = scale if scale is not None and scale > 0 else None
        self.min_stick = min_stick
        self.look = min_stick + 1  # samples end .. end + min_stick
        self.run_start = None
        self.last = None  # (x, target, extra) of the previous chunk's last sample
        self.candidates = []

    def feed(self, chunk: SelectionChunk) -> None:
        if self.scale is None:
            return
        v, used = np.asarray(chunk.velocity, float), np.asarray(chunk.used, bool)
        for cand in self.candidates:  # look-ahead through the boundary
            need = self.look - cand["v"].size
            if need > 0:
                cand["v"] = np.concatenate([cand["v"], v[:need]])
                cand["used"] = np.concatenate([cand["used"], used[:need]])
        low = np.abs(v) < NOISE_MULTIPLE * self.scale
        edges = np.diff(np.concatenate([[int(self.run_start is not None)], low.astype(np.int8)]))
        events = sorted(
            [(int(i), 1) for i in np.flatnonzero(edges == 1)]
            + [(int(i), -1) for i in np.flatnonzero(edges == -1)]
        )
        first = chunk.first
        for local, kind in events:
            if kind == 1:
                self.run_start = first + local
                continue
            start, end = self.run_start, first + local
            self.run_start = None
            if end - start < self.min_stick or start == 0:
                continue
            if local > 0:
                extra = None if chunk.extra is None else float(chunk.extra[local - 1])
                at = (
                    float(chunk.displacement[local - 1]),
                    float(chunk.target[local - 1]),
                    extra,
                )
            else:
                at = self.last
            self.candidates.append(
                {
                    "index": end - 1,
                    "at": at,
                    "v": v[local : local + self.look].copy(),
                    "used": used[local : local + self.look].copy(),
                }
            )
        extra = None if chunk.extra is None else float(chunk.extra[-1])
        self.last = (float(chunk.displacement[-1]), float(chunk.target[-1]), extra)

    def sticks(self) -> tuple:
        """(index, direction, x, target, extra) of the breakaway rows, in record order."""
        out = []
        for cand in self.candidates:
            fitted = np.flatnonzero(cand["used"])
            if fitted.size == 0 or fitted[0] > self.min_stick:
                continue
            after = int(fitted[0])
            sign = np.sign(cand["v"][after])
            if np.any(np.sign(cand["v"][:after]) != sign):  # a reversal, not a slip
                continue
            out.append((cand["index"], float(sign), *cand["at"]))
        if not out:
            return np.empty(0, int), np.empty(0), np.empty(0), np.empty(0), np.empty(0)
        index, direction, x, target, extra = zip(*out, strict=True)
        extra = np.array([np.nan if e is None else e for e in extra])
        return np.array(index), np.array(direction), np.array(x), np.array(target), extra


@dataclass(frozen=True)
class _Sticks:
    """The breakaway rows found by pass 1 (:func:`_candidate_sticks`).

    Attributes
    ----------
    build : callable
        Their columns (:func:`forcestate.fit.problem.stick_builder`).
    target, extra : ndarray, shape (n_sticks,)
        Their fitted force [N] and extra column (NaN without one), every stick found.
    stacked : bool
        Whether they enter the selection (enough of them, scattered about the plain fit).
    positions, ranks : ndarray of int, shape (m,)
        The sample positions of those that enter and their ranks among all the rows
        (none when not stacked).
    """

    build: Callable[[Sequence[str], Mapping[str, float]], np.ndarray]
    target: np.ndarray
    extra: np.ndarray
    stacked: bool
    positions: np.ndarray
    ranks: np.ndarray


def _candidate_sticks(fit: _PlainFit, plain, sample_rate, fixed_shape) -> _Sticks:
    """The breakaway rows of ``fit.scanner``, stacked when their weight at the plain fit's
    RMS residual (tau = 1) exists, and their ranks among the used rows."""
    stick_index, direction, stick_x, stick_target, stick_extra = fit.scanner.sticks()
    stick_state = SimpleNamespace(
        displacement=stick_x, velocity=np.zeros(stick_x.size), sample_rate=sample_rate
    )
    from forcestate.fit.problem import stick_builder

    build_stick = stick_builder(stick_state, np.arange(stick_x.size), direction, fixed_shape)
    sigma_guess = np.sqrt(fit.rss / fit.n_used)
    stacked = stick_weight(build_stick, stick_target, plain, 1.0, sigma_guess) is not None
    m = stick_target.size if stacked else 0
    stick_rank = fit.runs.at_most(stick_index[:m]) + np.arange(m)
    return _Sticks(build_stick, stick_target, stick_extra, stacked, stick_index[:m], stick_rank)


def _weighted_sticks(
    sticks: _Sticks, fit: _PlainFit, every_plain, plain, tau: float, lags: LagSums
) -> tuple:
    """(n_bic, path, stick_base, weight): the breakaway rows weighted at the plain
    residual's tau [samples] and RMS [N]; the BIC's rows, the search path's first step,
    the rows' weighted base columns [every shape-free, extra, target(, mass)] for the
    cells, and their weight (None, None unless stacked).  One line when the residual
    vanishes (the rows were stacked at the first guess, not at the residual's RMS)."""
    path: list = []
    n_used = fit.n_used
    weighted = stick_weight(
        sticks.build, sticks.target, plain, tau, np.sqrt(lags.lagged[0] / n_used)
    )
    if (weighted is not None) != sticks.stacked:
        raise InputError("the plain library's residual vanishes; select in memory")
    n_bic, stick_base, weight = float(n_used), None, None
    if sticks.stacked:
        m = sticks.positions.size
        _, sigma_b, weight = weighted
        stick_rows = [weight * sticks.build(every_plain, {})]
        if fit.has_extra:
            stick_rows.append(weight * sticks.extra[:, None])
        stick_rows.append(weight * sticks.target[:, None])
        if fit.has_mass:
            stick_rows.append(np.zeros((m, 1)))
        stick_base = np.hstack(stick_rows)
        n_bic = n_used + tau * m
        path.append(f"stick rows = {m}, sigma_b = {sigma_b:.3g}")
    return n_bic, path, stick_base, weight
