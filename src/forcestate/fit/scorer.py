"""RSS of candidate term sets from per-block statistics (for the selection).

Used by :mod:`forcestate.fit.selection`: the integrated autocorrelation time of a
residual, an orthonormal basis of a design's column space, and the scorer that
evaluates a candidate set (with a 1-D grid-then-Brent search of each new shape
parameter) by a small solve on the cached per-block statistics.
"""

from __future__ import annotations

import numpy as np

from forcestate.fit.blockstats import Blocks, ColumnStats, rss, solve
from forcestate.fit.bounded import minimize_bounded
from forcestate.fit.separable import MAX_SWEEPS
from forcestate.terms import get_term, shape_names

DIRECT_LAGS = 64  # autocovariances summed directly up to this lag, beyond by one FFT


def _autocovariance(r: np.ndarray, lags: int | None) -> np.ndarray:
    """sum_i r_i r_(i+k) / n for k < ``lags`` (every lag when None: by FFT)."""
    n = r.size
    if lags is not None:
        return np.array([np.dot(r[: n - k], r[k:]) for k in range(min(lags, n))]) / n
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(r, n=size)
    return np.fft.irfft(spectrum * np.conj(spectrum), n=size)[:n] / n


def autocorrelation_time(residual: np.ndarray) -> float:
    """Integrated autocorrelation time [samples], Geyer's initial positive sequence.

    The sequence usually ends within a few lags: the first ``DIRECT_LAGS`` autocovariances
    are dot products; a sequence that runs past them is redone on every lag from one
    zero-padded FFT.
    """
    r = np.asarray(residual, float) - np.mean(residual)
    n = r.size
    for lags in (DIRECT_LAGS, None):
        tau = time_from_autocovariance(_autocovariance(r, lags), n)
        if tau is not None:
            return tau
    return 1.0  # not reached: every lag ends the sequence


def time_from_autocovariance(acov: np.ndarray, n_rows: int) -> float | None:
    """Geyer's initial positive sequence from the autocovariances ``acov`` [samples].

    ``acov[k]`` is the lag-k autocovariance of a mean-free series of ``n_rows`` rows
    (lags 0 .. len(acov) - 1).  None when the sequence has not ended within the lags
    given and they are fewer than ``n_rows`` (more lags are needed).  The one rule of
    the in-memory residual (:func:`autocorrelation_time`) and of the streamed one, whose
    autocovariances are merged from per-chunk lagged sums
    (:mod:`forcestate.fit.selection_stats`).
    """
    if acov[0] <= 0:
        return 1.0
    rho = acov / acov[0]
    tau, ended = -1.0, False
    for start in range(0, rho.size - 1, 2):
        pair = rho[start] + rho[start + 1]
        if pair <= 0:
            ended = True
            break
        tau += 2.0 * pair
    if not ended and rho.size < n_rows:
        return None
    return float(max(tau, 1.0))


def _orthonormal(design: np.ndarray, reference_scale: np.ndarray | None = None) -> np.ndarray:
    """Orthonormal basis of the column space, shape (n_rows, rank).

    Columns are scaled by ``reference_scale`` (their RMS when None) before the QR;
    a direction whose |R_ii| is below 1e-10 sqrt(n_rows) is dropped (collinear).
    """
    n = design.shape[0]
    if design.shape[1] == 0:
        return np.empty((n, 0))
    scale = np.sqrt(np.mean(design**2, axis=0)) if reference_scale is None else reference_scale
    scale = np.where(scale > 0, scale, 1.0)
    basis, triangle = np.linalg.qr(design / scale)
    keep = np.abs(np.diag(triangle)) > 1e-10 * np.sqrt(n)
    return basis[:, keep]


def _stacked_in_order(blocks: tuple, order: np.ndarray | None) -> np.ndarray:
    """``np.vstack(blocks)[order]`` (``order`` None: as stacked), written into one array."""
    if order is None:
        return blocks[0] if len(blocks) == 1 else np.vstack(blocks)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    out = np.empty((order.size, blocks[0].shape[1]))
    start = 0
    for block in blocks:
        out[rank[start : start + block.shape[0]]] = block
        start += block.shape[0]
    return out


SEARCH_TOLERANCE = 1e-5  # Brent's tolerance, fraction of the range (the final fit refines)
TARGET, EXTRA, MASS = ("target",), ("extra",), ("mass",)  # keys of the special columns


class _Scorer:
    """RSS of candidate sets from per-block statistics (not part of the API).

    The columns that need no shape value (and the target, the always-present extra
    column and the mass-error force) are summed per block in one pass
    (:class:`forcestate.fit.blockstats.ColumnStats`); a term at a shape value is
    built once, on first use, and cached by value.  A candidate's RSS is then a
    small solve, whatever the number of rows.

    Parameters
    ----------
    build : callable
        ``build(names, shape) -> ndarray (n, len(names))``, rows as ``target``.
    target : ndarray, shape (n,)
    extra : ndarray, shape (n,) or None
        Column always in the model (the acceleration, mass fitted).
    ranges : mapping of str to ShapeRange
    library : sequence of str
    order : ndarray of int, shape (n,), optional
        Record order of the rows (blocks, folds and halves follow it).
    half : ndarray of int, shape (n,), optional
        Half label of each row, in record order.
    mass_force : ndarray, shape (n,), optional
        dM x'' on the rows (the mass test).
    plain : ndarray, shape (n, n_plain), or tuple of such row blocks, optional
        The library's shape-free columns, when already built (library order); a tuple
        of row blocks is stacked (taken in ``order``) in one allocation.
    pointwise : bool
        ``build(names, shape, rows=...)`` accepts rows (a slice or index array): a
        shape column is then built cell by cell.
    """

    def __init__(
        self,
        build,
        target,
        extra,
        ranges,
        library,
        *,
        order=None,
        half=None,
        mass_force=None,
        plain=None,
        pointwise=False,
    ):
        n = target.size
        self.build, self.target, self.extra, self.ranges = build, target, extra, ranges
        self.library = tuple(library)
        order = np.arange(n) if order is None else np.asarray(order)
        self.order = None if np.array_equal(order, np.arange(n)) else order  # None: as given
        self.blocks = Blocks(np.zeros(n, int) if half is None else half)
        names = [name for name in self.library if not get_term(name).shape]
        if plain is None:
            plain = build(tuple(names), {}) if names else np.empty((n, 0))
        keys = [(name, ()) for name in names]
        parts = [_stacked_in_order(plain if isinstance(plain, tuple) else (plain,), self.order)]
        for key, column in ((EXTRA, extra), (TARGET, target), (MASS, mass_force)):
            if column is not None:
                keys.append(key)
                column = np.asarray(column, float)[:, None]
                parts.append(column if self.order is None else column[self.order])
        self.pointwise = pointwise
        builder = self._build_rows if pointwise else self._build_key
        self.stats = ColumnStats(self.blocks, keys, parts, builder, chunked=pointwise)
        self.open_below = set()  # shape names whose lower bound is not degenerate
        self.held = {}  # shape values given: held there, never searched

    @classmethod
    def of_stats(cls, stats: ColumnStats, *, has_extra: bool, ranges, library) -> _Scorer:
        """A scorer on statistics merged elsewhere (the streamed selection), no rows.

        Only shape-free candidates: a term at a new shape value would need a pass over
        the rows, which this scorer does not have.
        """
        self = cls.__new__(cls)
        self.build, self.target, self.ranges = None, None, ranges
        self.extra = EXTRA if has_extra else None  # only tested against None
        self.library, self.order, self.blocks = tuple(library), None, stats.blocks
        self.pointwise, self.stats, self.open_below = False, stats, set()
        self.held = {}
        return self

    def _build_rows(self, key, start, stop):
        """Rows start:stop (record order) of a term at a shape value."""
        name, values = key
        rows = slice(start, stop) if self.order is None else self.order[start:stop]
        return self.build((name,), dict(values), rows=rows)[:, 0]

    def _build_key(self, key):
        name, values = key
        column = self.build((name,), dict(values))[:, 0]
        return column if self.order is None else column[self.order]

    def keys(self, names, shape, *, extra=True) -> list:
        """Column keys of ``names`` at ``shape`` (the extra column last)."""
        out = [(n, tuple((p, float(shape[p])) for p in get_term(n).shape)) for n in names]
        if extra and self.extra is not None:
            out.append(EXTRA)
        return out

    def rss(self, names, shape) -> float:
        G, g, yy = self.stats.total(self.keys(names, shape), TARGET)
        coefficients, _ = solve(G, g, self.blocks.n_rows)
        return rss(G, g, yy, coefficients)

    def residual(self, names, shape) -> np.ndarray:
        """Residual rows of the fit of ``names`` (input row order)."""
        keys = self.keys(names, shape)
        G, g, _ = self.stats.gram(keys, TARGET)
        coefficients, _ = solve(G.sum(axis=0), g.sum(axis=0), self.blocks.n_rows)
        columns = self.build(tuple(names), shape) if names else np.empty((self.target.size, 0))
        if self.extra is not None:
            columns = np.column_stack([columns, self.extra])
        return self.target - columns @ coefficients

    def fit(self, names, shape, search=(), base=None, refine=True):
        """(rss, shape, None) with the shape parameters in ``search`` re-optimised.

        The rss is infinite when a searched shape value ends at a bound of its range:
        the term then degenerates into a simpler one already in the library (k_db
        and b_db into k1 and b1 as x_db -> 0, kappa into k1 or b1, f_s into f_f).
        With ``refine`` False the search stays on the start grid (whose columns are
        cached, so a search costs no pass over the rows), and a best value at the
        first (unless the lower bound is open) or last grid point counts as at the
        bound.  ``base`` is accepted for the call form of the earlier scorer.
        """
        names = tuple(names)
        needed = shape_names(names)
        held = {k: v for k, v in self.held.items() if k in needed}
        shape = {**{k: v for k, v in shape.items() if k in needed}, **held}
        search = [s for s in needed if (s in search or s not in shape) and s not in held]

        def evaluate(values):
            return self.rss(names, {**shape, **values})

        if not search:
            return evaluate({}), shape, None
        current = {}
        for name in search:
            grid = self.ranges[name].grid
            current[name] = shape.get(name, float(grid[len(grid) // 2]))
        for _sweep in range(MAX_SWEEPS if len(search) > 1 else 1):
            moved = 0.0
            for name in search:
                grid = self.ranges[name].grid  # its columns' products in one pass
                self.stats.prepare(
                    [self.keys(names, {**shape, **current, name: float(g)}) for g in grid]
                )
                value, step = _search_one(
                    lambda v, name=name: evaluate({**current, name: v}),
                    self.ranges[name],
                    refine=refine,
                )
                moved = max(moved, step(current[name]))
                current[name] = value
            if moved < 1e-6:
                break
        shape.update(current)
        at_bound = any(
            _near_bound(current[name], self.ranges[name], upper_only=name in self.open_below)
            if refine
            else _at_grid_end(current[name], self.ranges[name], name in self.open_below)
            for name in search
        )
        return (float("inf") if at_bound else evaluate(current)), shape, None


def _span(shape_range):
    low = max(shape_range.lower, 1e-300) if shape_range.log_scale else shape_range.lower
    return _to(shape_range.upper, shape_range) - _to(low, shape_range)


def _to(value, shape_range):
    return float(np.log(value)) if shape_range.log_scale else float(value)


def _near_bound(value, shape_range, upper_only=False) -> bool:
    low = max(shape_range.lower, 1e-300) if shape_range.log_scale else shape_range.lower
    pos = _to(value, shape_range)
    gap = _to(shape_range.upper, shape_range) - pos
    if not upper_only:
        gap = min(gap, pos - _to(low, shape_range))
    return gap < 0.01 * _span(shape_range)


def _at_grid_end(value, shape_range, open_below) -> bool:
    grid = shape_range.grid
    return bool(value >= grid[-1] or (not open_below and value <= grid[0]))


def _search_one(objective, shape_range, refine=True):
    """Grid then bounded Brent on one shape parameter: (value, fraction-of-range moved fn).

    Without ``refine`` the best grid value.
    """
    grid = shape_range.grid
    profile = np.array([objective(float(g)) for g in grid])
    best = int(np.argmin(profile))
    span = _span(shape_range)
    if not refine:
        value = float(grid[best])
        return (
            value,
            lambda previous: (
                abs(_to(value, shape_range) - _to(previous, shape_range)) / max(span, 1e-300)
            ),
        )
    lo = grid[best - 1] if best > 0 else shape_range.lower
    hi = grid[best + 1] if best < grid.size - 1 else shape_range.upper
    if shape_range.log_scale:
        lo = max(lo, shape_range.lower, 1e-300)

    def back(x):
        return float(np.exp(x)) if shape_range.log_scale else float(x)

    result = minimize_bounded(
        lambda x: objective(back(x)),
        (_to(lo, shape_range), _to(hi, shape_range)),
        xatol=SEARCH_TOLERANCE * max(span, 1e-300),
    )
    value = back(result.x) if result.fun <= profile[best] else float(grid[best])

    def step(previous):
        return abs(_to(value, shape_range) - _to(previous, shape_range)) / max(span, 1e-300)

    return value, step
