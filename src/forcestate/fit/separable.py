"""Separable nonlinear least squares (variable projection) for shape parameters.

A model F_T = sum_j c_j basis_j(x, x'; theta) is linear in the coefficients c and
nonlinear in the few shape parameters theta (``x_db``, ``p``, ``v_s``).  For every
trial theta the coefficients are solved exactly by the column-scaled least squares
of :func:`forcestate.fit.linear.fit_linear`, so the search runs only over theta,
on the profiled residual sum of squares RSS(theta) = |(I - P(theta)) y|^2.

The search is bounded and starts from the data:

* ``x_db`` [m]: a grid over quantiles of |x| (2 %..95 %), linear scale;
* ``v_s`` [m/s]: a grid over quantiles of |x'| (2 %..90 %) and, below the smallest
  fitted |x'| (the friction mask removes low velocities), a geometric grid down to
  a quarter of it, log scale.  A Stribeck velocity below the mask threshold still
  acts on the fitted samples through exp(-(x'/v_s)^2): with a stick-slip record
  (ringing at the natural frequency after breakaway) the threshold, 5 % of max|x'|,
  can exceed v_s, and a range starting at the 1 % quantile of |x'| put the true
  value out of reach (the optimum then sat on the bound and selection dropped f_s);
* ``p`` [1/s]: a log grid from omega_0 / 30 to 30 omega_0 around the dominant
  angular test frequency omega_0 (outside it the memory term is collinear with
  the spring, p -> 0, or the damper, p -> inf).

The best grid point brackets a bounded Brent search
(:func:`forcestate.fit.bounded.minimize_bounded`, scipy's ``minimize_scalar(method="bounded")``
step for step); several shape parameters are refined by cyclic coordinate searches until
no value moves by more than 1e-7 of its range (at most ``MAX_SWEEPS`` sweeps), then
searched jointly to convergence by Levenberg-Marquardt on the profiled residual
(:func:`forcestate.fit.shape_newton.refine_jointly`): correlated shapes (Bouc-Wen's
``beta_gamma`` and ``beta_delta``) leave the coordinate search far from the optimum.
A joint search that does not converge within its budget says so in
:attr:`SeparableFit.warnings` ("shape search not converged: ...").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.linear import LinearFit, fit_linear
from forcestate.fit.shape_newton import STEP_TOLERANCE, JointRefinement, refine_jointly

GRID_POINTS = 24
MAX_SWEEPS = 4  # coordinate sweeps before the joint search (and in the selection's scorer)
RSS_ROUNDING = 1e-24  # an RSS below this fraction of |y|^2 is rounding: converged there
V_S_BELOW_MASK = 4.0  # v_s is searched down to min|x'| / 4 of the fitted samples


@dataclass(frozen=True)
class ShapeSearch:
    """The bounded search of one shape parameter.

    Attributes
    ----------
    name : str
        Shape parameter name.
    value : float
        The optimum (SI unit of the parameter).
    lower, upper : float
        Search bounds.
    log_scale : bool
        Whether the search ran on log(value).
    grid : ndarray, shape (n_grid,)
        Start grid (SI).
    profile : ndarray, shape (n_grid,)
        RSS on the grid with the other shape parameters at their values of the last
        coordinate sweep (their optimum for a single parameter) [N^2].
    at_bound : bool
        True when the optimum lies within 1 % of the search range of a bound
        (the shape parameter is then poorly determined by the data).
    """

    name: str
    value: float
    lower: float
    upper: float
    log_scale: bool
    grid: np.ndarray
    profile: np.ndarray
    at_bound: bool

    def to_dict(self) -> dict:
        return {
            "value": self.value,
            "bounds": [self.lower, self.upper],
            "log_scale": self.log_scale,
            "at_bound": self.at_bound,
        }


@dataclass(frozen=True)
class SeparableFit:
    """Result of a variable-projection fit.

    Attributes
    ----------
    linear : LinearFit
        The coefficients at the optimal shape values.
    shape : dict of str to float
        Optimal shape values (plus any fixed ones).
    searches : tuple of ShapeSearch
        One per searched shape parameter.
    design : ndarray, shape (n_rows, n_terms)
        The design at the optimum.
    evaluations : int
        Linear solves performed.
    joint : JointRefinement or None
        The joint search of several shape parameters (None for one).
    """

    linear: LinearFit
    shape: dict[str, float]
    searches: tuple[ShapeSearch, ...]
    design: np.ndarray
    evaluations: int
    joint: JointRefinement | None = None

    @property
    def converged(self) -> bool:
        """False when the joint search ended before its convergence test was met."""
        return self.joint is None or self.joint.converged

    @property
    def warnings(self) -> tuple[str, ...]:
        """The warning ``shape search not converged: ...`` when it did not; else none."""
        if self.converged:
            return ()
        names = ", ".join(s.name for s in self.searches)
        return (
            f"shape search not converged: {self.joint.reason}; the remaining Gauss-Newton "
            f"step of ({names}) is {self.joint.step_in_errors:.3g} standard errors (below "
            f"{STEP_TOLERANCE:g} when converged), so these shape values and the "
            "coefficients may lie outside their intervals",
        )

    def to_dict(self) -> dict:
        out = {
            "shape": dict(self.shape),
            "searches": {s.name: s.to_dict() for s in self.searches},
            "evaluations": self.evaluations,
        }
        if self.joint is not None:
            out["joint_search"] = {
                "converged": self.joint.converged,
                "iterations": self.joint.iterations,
                "step_in_standard_errors": self.joint.step_in_errors,
                "reason": self.joint.reason,
            }
        return out


@dataclass(frozen=True)
class ShapeRange:
    """Bounds and start grid of a shape parameter.

    Attributes
    ----------
    lower, upper : float
        Bounds (SI), 0 <= lower < upper (lower > 0 on a log scale).
    grid : ndarray, shape (n_grid,)
        Increasing start values within the bounds.
    log_scale : bool
        Search on log(value).
    """

    lower: float
    upper: float
    grid: np.ndarray
    log_scale: bool


def projected_residual(design: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(I - P) y [N]: the residual of the column-scaled design, shape (n_rows,)."""
    if design.shape[1] == 0:
        return target
    scale = np.sqrt(np.mean(design**2, axis=0))
    scale[scale == 0] = 1.0
    basis, triangle = np.linalg.qr(design / scale)
    keep = np.abs(np.diag(triangle)) > 1e-10 * np.max(np.abs(np.diag(triangle)))
    return target - basis[:, keep] @ (basis[:, keep].T @ target)


def projected_rss(design: np.ndarray, target: np.ndarray) -> float:
    """|(I - P) y|^2 [N^2]: the residual sum of squares of the column-scaled design."""
    residual = projected_residual(design, target)
    return float(residual @ residual)


def _middle_of_masked(values: np.ndarray, mask: np.ndarray, size: int) -> np.ndarray:
    """``values[mask]``, or its middle ``size`` samples when longer, without the whole copy."""
    step = 1 << 16
    counts = [int(np.count_nonzero(mask[lo : lo + step])) for lo in range(0, mask.size, step)]
    total = sum(counts)
    first = max(0, (total - size) // 2)  # position of the first kept sample among the masked
    out = np.empty(min(size, total))
    seen = filled = 0
    for chunk, count in enumerate(counts):
        if seen + count > first and seen < first + size:
            lo = chunk * step
            picked = values[lo : lo + step][mask[lo : lo + step]]
            piece = picked[max(0, first - seen) : first + size - seen]
            out[filled : filled + piece.size] = piece
            filled += piece.size
        seen += count
    return out


def _fast_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n: a length numpy's FFT takes without Bluestein's
    algorithm (which for a length with a large prime factor needs buffers of 2^22 complex
    values and more: 100 MB for 7.7e5 samples)."""
    best, two = 2 * n, 1
    while two < best:
        three = two
        while three < best:
            five = three
            while five < n:
                five *= 5
            best = min(best, five)
            three *= 3
        two *= 2
    return best


def dominant_frequency(
    displacement: np.ndarray,
    sample_rate: float,
    max_samples: int = 1 << 20,
    mask: np.ndarray | None = None,
) -> float:
    """Frequency [Hz] of the largest spectral peak of the displacement.

    A record longer than ``max_samples`` is read on its middle ``max_samples`` samples
    (a resolution of fs / 2^20, at a bounded cost); the spectrum is that of the samples
    zero-padded to :func:`_fast_length` (at most 7 % longer beyond 1000 samples: the same
    spectrum sampled on a slightly finer grid).  With ``mask`` (bool, shape
    (n_samples,)) the record is ``displacement[mask]``, taken without copying all of it.
    """
    if mask is not None:  # a new array: centred in place
        centred = _middle_of_masked(np.asarray(displacement, float), mask, max_samples)
        centred -= np.mean(centred)
    else:
        displacement = np.asarray(displacement, dtype=float)
        if displacement.size > max_samples:
            start = (displacement.size - max_samples) // 2
            displacement = displacement[start : start + max_samples]
        centred = displacement - np.mean(displacement)
    length = _fast_length(centred.size)  # zero-padded to a fast FFT length
    spectrum = np.abs(np.fft.rfft(centred, n=length))
    freqs = np.fft.rfftfreq(length, 1.0 / sample_rate)
    spectrum[0] = 0.0
    return float(freqs[int(np.argmax(spectrum))]) or float(freqs[1])


def default_shape_range(
    name: str,
    displacement: np.ndarray,
    velocity: np.ndarray,
    sample_rate: float | None,
    n_grid: int = GRID_POINTS,
) -> ShapeRange:
    """Data-driven bounds and start grid of shape parameter ``name``.

    Parameters
    ----------
    name : str
        ``x_db``, ``v_s`` or ``p``.
    displacement, velocity : ndarray, shape (n_used,)
        States of the samples in the fit [m], [m/s].
    sample_rate : float or None
        fs [Hz], needed for ``p``.
    n_grid : int
        Points of the start grid.
    """
    if name == "x_db":  # the grid's quantiles and the bound's from one partition
        levels = np.quantile(np.abs(displacement), [*np.linspace(0.02, 0.9, n_grid), 0.95])
        return ShapeRange(0.0, float(levels[-1]), np.unique(levels[:-1]), False)
    if name == "v_s":
        magnitude = np.abs(velocity)
        smallest = max(float(np.min(magnitude)), 1e-12)
        lower = smallest / V_S_BELOW_MASK
        below = np.geomspace(lower, smallest, n_grid // 4 + 2)[1:-1]
        above = np.quantile(magnitude, np.linspace(0.02, 0.9, n_grid - below.size))
        grid = np.unique(np.concatenate([below, above]))
        return ShapeRange(lower, float(np.max(magnitude)), grid, True)
    if name == "p":
        if sample_rate is None:
            raise InputError("the memory term needs the sample rate")
        omega = 2.0 * np.pi * dominant_frequency(displacement, sample_rate)
        lower, upper = omega / 30.0, min(30.0 * omega, 0.5 * np.pi * sample_rate)
        return ShapeRange(lower, upper, np.geomspace(lower, upper, n_grid)[1:-1], True)
    if name in ("beta_gamma", "beta_delta"):
        # Bouc-Wen products: |beta| w ~ 1 at saturation, w ~ the displacement amplitude
        reach = 8.0 / max(float(np.max(np.abs(displacement))), 1e-300)
        return ShapeRange(-reach, reach, np.linspace(-reach, reach, n_grid), False)
    raise InputError(f"no search range for shape parameter '{name}'")


def _to_search(value, log_scale):
    return np.log(value) if log_scale else value


def _from_search(value, log_scale):
    return float(np.exp(value)) if log_scale else float(value)


def _search_low(rng: ShapeRange) -> float:
    """The lower bound on the search scale (log(max(lower, 1e-300)) on a log scale)."""
    return _to_search(max(rng.lower, 1e-300), rng.log_scale) if rng.log_scale else rng.lower


def _search_span(rng: ShapeRange) -> float:
    """Width of the search range on the search scale."""
    return _to_search(rng.upper, rng.log_scale) - _search_low(rng)


def _start_values(ranges: Mapping) -> dict:
    """Start of the search: every shape parameter at the middle point of its grid."""
    return {name: float(ranges[name].grid[len(ranges[name].grid) // 2]) for name in ranges}


def _line_search(rss, name: str, rng: ShapeRange, current: dict, span: float):
    """One coordinate of the search, the others held at ``current``.

    The RSS on the start grid, then a bounded Brent search between the neighbours of its
    best point (the bounds at the ends); the grid point when Brent finds no lower RSS.
    Returns (value, RSS profile on the grid [N^2]).
    """
    from forcestate.fit.bounded import minimize_bounded  # only a shape search needs it

    grid = rng.grid
    profile = np.array([rss({**current, name: float(g)}) for g in grid])
    best = int(np.argmin(profile))
    lo = grid[best - 1] if best > 0 else rng.lower
    hi = grid[best + 1] if best < grid.size - 1 else rng.upper
    if rng.log_scale:
        lo = max(lo, rng.lower, 1e-300)
    a, b = _to_search(lo, rng.log_scale), _to_search(hi, rng.log_scale)
    result = minimize_bounded(
        lambda s: rss({**current, name: _from_search(s, rng.log_scale)}),
        (a, b),
        xatol=1e-9 * max(span, 1e-300),
    )
    value = _from_search(result.x, rng.log_scale)
    if result.fun > profile[best]:
        value = float(grid[best])
    return value, profile


def _coordinate_search(rss, ranges: Mapping, start: dict, spans: dict):
    """Cyclic line searches from ``start`` until no value moves by 1e-7 of its span
    (at most ``MAX_SWEEPS`` sweeps; one for a single parameter).

    Returns (values, last RSS profile of each parameter on its grid).
    """
    current = dict(start)
    profiles = {}
    for _sweep in range(MAX_SWEEPS if len(ranges) > 1 else 1):
        moved = 0.0
        for name in ranges:
            log_scale = ranges[name].log_scale
            value, profiles[name] = _line_search(rss, name, ranges[name], current, spans[name])
            step = abs(_to_search(value, log_scale) - _to_search(current[name], log_scale))
            moved = max(moved, step / spans[name])
            current[name] = value
        if moved < 1e-7:
            break
    return current, profiles


def _fractions(values: Mapping, ranges: Mapping, spans: Mapping) -> np.ndarray:
    """The values as fractions of their search ranges (on the search scale)."""
    return np.array(
        [
            (_to_search(values[name], ranges[name].log_scale) - _search_low(ranges[name]))
            / spans[name]
            for name in ranges
        ]
    )


def _values_at(fractions: np.ndarray, ranges: Mapping, spans: Mapping) -> dict:
    """The shape values at ``fractions`` of their search ranges, within the bounds."""
    values = {}
    for name, fraction in zip(ranges, fractions, strict=True):
        rng = ranges[name]
        value = _from_search(_search_low(rng) + fraction * spans[name], rng.log_scale)
        values[name] = min(max(value, rng.lower), rng.upper)
    return values


def _joint_search(residual, ranges: Mapping, current: dict, spans: Mapping, rss_floor: float):
    """Levenberg-Marquardt over every shape parameter from the coordinate search's
    ``current``: (values, JointRefinement); ``current`` itself when no step was taken."""
    joint = refine_jointly(
        lambda u: residual(_values_at(u, ranges, spans)),
        _fractions(current, ranges, spans),
        rss_floor=rss_floor,
    )
    values = _values_at(joint.position, ranges, spans) if joint.iterations else dict(current)
    return values, joint


def _shape_search(name: str, rng: ShapeRange, value: float, profile, span: float) -> ShapeSearch:
    """The record of one searched parameter (at a bound: within 1 % of ``span`` of one)."""
    pos = _to_search(value, rng.log_scale)
    high = _to_search(rng.upper, rng.log_scale)
    at_bound = min(pos - _search_low(rng), high - pos) < 0.01 * span
    grid = np.asarray(rng.grid, float)
    return ShapeSearch(
        name, value, rng.lower, rng.upper, rng.log_scale, grid, profile, bool(at_bound)
    )


def fit_separable(
    build_design: Callable[[Mapping], np.ndarray],
    target: np.ndarray,
    names,
    ranges: Mapping,
    *,
    fixed_shape: Mapping | None = None,
    n_excluded: int = 0,
) -> SeparableFit:
    """Variable-projection fit of coefficients and shape parameters.

    Parameters
    ----------
    build_design : callable
        ``build_design(shape) -> ndarray (n_rows, n_terms)``: the design columns for a
        mapping of every shape parameter to its value.
    target : ndarray, shape (n_rows,)
        Fitted force [N].
    names : sequence of str
        Column names.
    ranges : mapping of str to ShapeRange
        The shape parameters to search, with their bounds and start grids.
    fixed_shape : mapping of str to float, optional
        Shape parameters held at given values.
    n_excluded : int
        Rows removed by the caller, for the statistics.

    Returns
    -------
    SeparableFit
    """
    target = np.asarray(target, dtype=float)
    names = tuple(names)
    shape = dict(fixed_shape or {})
    counter = [0]

    def residual(values: dict) -> np.ndarray:
        counter[0] += 1
        return projected_residual(build_design({**shape, **values}), target)

    def rss(values: dict) -> float:
        r = residual(values)
        return float(r @ r)

    start_values = _start_values(ranges)
    spans = {name: _search_span(ranges[name]) for name in ranges}
    current, profiles = _coordinate_search(rss, ranges, start_values, spans)
    joint = None
    if len(ranges) > 1:
        floor = RSS_ROUNDING * float(target @ target)
        current, joint = _joint_search(residual, ranges, current, spans, floor)
    shape.update(current)
    design = build_design(shape)
    linear = fit_linear(design, target, names, n_excluded=n_excluded)
    searches = tuple(
        _shape_search(name, ranges[name], current[name], profiles[name], spans[name])
        for name in ranges
    )
    return SeparableFit(linear, shape, searches, design, counter[0], joint)
