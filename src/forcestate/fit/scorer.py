"""RSS of candidate term sets by projection on cached QR bases (for the selection).

Used by :mod:`forcestate.fit.selection`: the integrated autocorrelation time of a
residual, an orthonormal basis of a design's column space, and the scorer that
evaluates a candidate set (with a 1-D grid-then-Brent search of each new shape
parameter) in O(n k) per evaluation.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from forcestate.fit.separable import MAX_SWEEPS
from forcestate.terms import get_term, shape_names


def autocorrelation_time(residual: np.ndarray) -> float:
    """Integrated autocorrelation time [samples], Geyer's initial positive sequence."""
    r = np.asarray(residual, float) - np.mean(residual)
    n = r.size
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(r, n=size)
    acov = np.fft.irfft(spectrum * np.conj(spectrum), n=size)[:n] / n
    if acov[0] <= 0:
        return 1.0
    rho = acov / acov[0]
    tau = -1.0
    for start in range(0, n - 1, 2):
        pair = rho[start] + rho[start + 1]
        if pair <= 0:
            break
        tau += 2.0 * pair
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


class _Scorer:
    """RSS of candidate sets by projection on cached bases (not part of the API).

    A candidate is the current model (whose orthonormal basis Q and residual r are
    cached) plus a few columns C: RSS = |r - Q2 Q2^T r|^2 with Q2 the basis of
    C - Q Q^T C.  A shape search re-evaluates only the columns that depend on the
    searched shape parameters, O(n k) per evaluation instead of a QR of the design.
    """

    def __init__(self, build, target, extra, ranges, library):
        self.build = build
        self.target = target
        self.extra = extra
        self.ranges = ranges
        plain = [n for n in library if not get_term(n).shape]
        self.plain = dict(zip(plain, build(tuple(plain), {}).T, strict=True)) if plain else {}
        self._bases = {}
        self.open_below = set()  # shape names whose lower bound is not degenerate

    def columns(self, names, shape, *, extra=True):
        out = [self.plain[n] if n in self.plain else self.build((n,), shape)[:, 0] for n in names]
        if extra and self.extra is not None:
            out.append(self.extra)
        return np.column_stack(out) if out else np.empty((self.target.size, 0))

    def _base(self, names, shape):
        key = (names, tuple(sorted((k, shape[k]) for k in shape_names(names))))
        if key not in self._bases:
            if len(self._bases) > 64:
                self._bases.clear()
            basis = _orthonormal(self.columns(names, shape))
            self._bases[key] = (basis, self.target - basis @ (basis.T @ self.target))
        return self._bases[key]

    @staticmethod
    def _with(basis, residual, columns):
        if columns.shape[1] == 0:
            return float(residual @ residual), residual
        scale = np.sqrt(np.mean(columns**2, axis=0))
        extra = _orthonormal(columns - basis @ (basis.T @ columns), scale)
        out = residual - extra @ (extra.T @ residual)
        return float(out @ out), out

    def fit(self, names, shape, search=(), base=None):
        """(rss, shape, residual) with the shape parameters in ``search`` re-optimised.

        ``base`` names the terms whose (cached) basis the candidate extends; the terms
        outside it, and those depending on a searched shape parameter, are the varied
        columns.  The rss is infinite when a searched shape value ends at a bound of
        its range: the term then degenerates into a simpler one already in the
        library (k_db and b_db into k1 and b1 as x_db -> 0, kappa into k1 or b1,
        f_s into f_f).
        """
        names = tuple(names)
        needed = shape_names(names)
        shape = {k: v for k, v in shape.items() if k in needed}
        search = [s for s in needed if s in search or s not in shape]
        base = names if base is None else tuple(base)
        fixed = tuple(n for n in names if n in base and not set(get_term(n).shape) & set(search))
        varied = tuple(n for n in names if n not in fixed)
        basis, residual = self._base(fixed, shape)

        def evaluate(values):
            columns = self.columns(varied, {**shape, **values}, extra=False)
            return self._with(basis, residual, columns)

        if not search:
            rss, out = evaluate({})
            return rss, shape, out
        current = {}
        for name in search:
            grid = self.ranges[name].grid
            current[name] = shape.get(name, float(grid[len(grid) // 2]))
        at_bound = False
        for _sweep in range(MAX_SWEEPS if len(search) > 1 else 1):
            moved = 0.0
            for name in search:
                value, step = _search_one(
                    lambda v, name=name: evaluate({**current, name: v})[0],
                    self.ranges[name],
                )
                moved = max(moved, step(current[name]))
                current[name] = value
            if moved < 1e-6:
                break
        shape.update(current)
        rss, out = evaluate(current)
        for name in search:
            at_bound = at_bound or _near_bound(
                current[name], self.ranges[name], upper_only=name in self.open_below
            )
        return (float("inf") if at_bound else rss), shape, out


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


def _search_one(objective, shape_range):
    """Grid then bounded Brent on one shape parameter: (value, fraction-of-range moved fn)."""
    grid = shape_range.grid
    profile = np.array([objective(float(g)) for g in grid])
    best = int(np.argmin(profile))
    lo = grid[best - 1] if best > 0 else shape_range.lower
    hi = grid[best + 1] if best < grid.size - 1 else shape_range.upper
    if shape_range.log_scale:
        lo = max(lo, shape_range.lower, 1e-300)

    def back(x):
        return float(np.exp(x)) if shape_range.log_scale else float(x)

    span = _span(shape_range)
    result = minimize_scalar(
        lambda x: objective(back(x)),
        bounds=(_to(lo, shape_range), _to(hi, shape_range)),
        method="bounded",
        options={"xatol": 1e-6 * max(span, 1e-300)},
    )
    value = back(result.x) if result.fun <= profile[best] else float(grid[best])

    def step(previous):
        return abs(_to(value, shape_range) - _to(previous, shape_range)) / max(span, 1e-300)

    return value, step
