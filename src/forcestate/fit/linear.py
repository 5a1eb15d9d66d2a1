"""Scaled linear least squares for the force components.

The columns of a force-state design differ by many orders of magnitude (x^3 with
x ~ 1e-3 m is ~1e-9), which breaks naive normal equations.  Each column is
divided by its RMS before an SVD-based solve (``numpy.linalg.lstsq``) and the
coefficients are scaled back; the condition number reported is that of the
scaled design.

Terms with sign(x') (friction) are undefined at zero velocity and, for measured
data, uncertain near it: :func:`sample_mask` drops samples with
|x'| < max(``sign_velocity_fraction`` * max|x'|, 3 * std(x'_estimate)) whenever
such a term is in the model (default fraction 5 %; the standard deviation is the
estimator's, when it reports one), and always drops the estimator's start-up
transient.  With 1 % sensor noise a 2 % threshold lets sign errors of the
estimated velocity leak friction into the damper (b1 biased by +40 %); 5 %
keeps the bias within 3 %.  With ``guard_samples`` (0 by default, 1 under
automatic term selection) the samples next to every dropped sample go too: at a
stick-slip breakaway the acceleration jumps by f_s / M, the smoother spreads the
jump, and the first sample past the threshold carries a force error of tens of N
(measured: 2-20 N RMS against 0.3 N elsewhere on the Stribeck joints of
``benchmarks/selection.py``; no excess without sticking).  The guard halves the
wrong extra terms of the selection battery; it is off for named terms because the
streamed pipeline (:mod:`forcestate.stream`), which must equal the in-memory one,
does not implement it yet.

Rank: one rule for every engine (:func:`numerical_rank`).  A streamed fit knows the design
only through its Gram matrix X^T X, whose eigenvalues s_i^2 carry an absolute rounding error
of a few eps s_max^2: its singular values resolve only down to about sqrt(eps) s_max
(measured: an exactly collinear pair of columns gives s_min between 0 and 1.2 sqrt(eps)
s_max, depending on how the record is cut into chunks).  The rank therefore counts the
singular values above ``RANK_TOLERANCE`` = 10 sqrt(eps) (1.5e-7) of the largest, whether
they come from an SVD of the design (in memory) or from a Gram matrix (streamed, chunked):
a design whose column-scaled condition number exceeds 6.7e6 is rank deficient in every
engine and every chunking.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.forcemap import ForceStateMap, cell_index
from forcestate.terms import get_term

DEFAULT_SIGN_VELOCITY_FRACTION = 0.05
NOISE_MULTIPLE = 3.0  # sign terms also skip |v| < 3 x the estimated velocity std
DEFAULT_GUARD_SAMPLES = 0  # samples next to a skipped one also dropped (see the notes)
AUTO_GUARD_SAMPLES = 1  # the same under automatic term selection
MIN_STICK_SAMPLES = 10  # shortest run of |x'| < 3 sigma_v taken as a stick
# singular values of the column-scaled design below this fraction of the largest are zero
RANK_TOLERANCE = 10.0 * float(np.sqrt(np.finfo(float).eps))


@dataclass(frozen=True)
class FitStatistics:
    """Goodness of fit.

    Attributes
    ----------
    rms_residual : float
        RMS of the residual F_T - F_T,model [N].
    r2 : float
        Coefficient of determination.
    normalised_residual : float
        RMS residual over the RMS of the fitted F_T.
    n_used : int
        Rows (samples or cells) in the fit.
    n_excluded : int
        Rows left out (start-up transient, near-zero velocity, holes).
    condition_number : float
        Condition number of the column-scaled design.
    on : str
        ``"samples"`` or ``"map"``.
    """

    rms_residual: float
    r2: float
    normalised_residual: float
    n_used: int
    n_excluded: int
    condition_number: float
    on: str = "samples"

    def to_dict(self) -> dict:
        return {
            "rms_residual": self.rms_residual,
            "rms_residual_unit": "N",
            "r2": self.r2,
            "normalised_residual": self.normalised_residual,
            "n_used": self.n_used,
            "n_excluded": self.n_excluded,
            "condition_number": self.condition_number,
            "on": self.on,
        }


@dataclass(frozen=True)
class LinearFit:
    """Coefficients of a linear least-squares fit.

    Attributes
    ----------
    names : tuple of str
        Coefficient names, in column order.
    coefficients : ndarray, shape (n_terms,)
        Fitted values (SI units of each term).
    residual : ndarray, shape (n_used,)
        Target minus prediction on the used rows [N].
    statistics : FitStatistics
        Goodness of fit.
    scale : ndarray, shape (n_terms,)
        RMS of each design column (the scaling used).
    rank : int
        Numerical rank of the scaled design.
    """

    names: tuple[str, ...]
    coefficients: np.ndarray
    residual: np.ndarray
    statistics: FitStatistics
    scale: np.ndarray
    rank: int

    def as_dict(self) -> dict:
        return dict(zip(self.names, (float(c) for c in self.coefficients), strict=True))


def fit_statistics(
    target: np.ndarray, residual: np.ndarray, *, n_excluded: int, condition_number: float, on: str
) -> FitStatistics:
    """Goodness-of-fit figures of a residual against its target."""
    rms = float(np.sqrt(np.mean(residual**2)))
    centred = target - np.mean(target)
    ss_tot = float(np.sum(centred**2))
    r2 = 1.0 - float(np.sum(residual**2)) / ss_tot if ss_tot > 0 else float("nan")
    rms_target = float(np.sqrt(np.mean(target**2)))
    return FitStatistics(
        rms,
        r2,
        rms / rms_target if rms_target > 0 else float("nan"),
        int(target.size),
        int(n_excluded),
        float(condition_number),
        on,
    )


def numerical_rank(singular: np.ndarray) -> int:
    """Rank of the column-scaled design from its singular values (any order): those above
    ``RANK_TOLERANCE`` times the largest (the rule of every engine, see the module notes)."""
    singular = np.asarray(singular, dtype=float)
    if singular.size == 0 or not np.max(singular) > 0:
        return 0
    return int(np.count_nonzero(singular > RANK_TOLERANCE * np.max(singular)))


def condition_of(singular: np.ndarray, rank: int) -> float:
    """Condition number of the column-scaled design from its singular values, infinite
    when the design is rank deficient (every engine reports the same number)."""
    if rank < len(singular) or singular[-1] <= 0:
        return float("inf")
    return float(singular[0] / singular[-1])


def fit_linear(
    design: np.ndarray,
    target: np.ndarray,
    names,
    *,
    weights=None,
    n_excluded: int = 0,
    on: str = "samples",
) -> LinearFit:
    """Column-scaled least squares ``design @ c ~ target``.

    Parameters
    ----------
    design : ndarray, shape (n_rows, n_terms)
        Basis columns.
    target : ndarray, shape (n_rows,)
        Transmitted force (or applied force) [N].
    names : sequence of str
        Names of the columns.
    weights : ndarray, shape (n_rows,), optional
        Row weights (multiplying the residual).
    n_excluded : int
        Rows already removed by the caller, for the statistics.
    on : str
        What the rows are (``"samples"`` or ``"map"``).

    Returns
    -------
    LinearFit

    Raises
    ------
    InputError
        When there are fewer rows than terms or a column is identically zero.
    """
    design = np.asarray(design, dtype=float)
    target = np.asarray(target, dtype=float)
    names = tuple(names)
    n_rows, n_terms = design.shape
    if n_rows <= n_terms:
        raise InputError(f"only {n_rows} usable rows for {n_terms} terms")
    scale = np.sqrt(np.einsum("ij,ij->j", design, design) / n_rows)  # column RMS, no temporary
    zero = [names[i] for i in np.flatnonzero(scale == 0)]
    if zero:
        raise InputError(
            f"term(s) {', '.join(zero)} are zero on every used sample; "
            "the data cannot identify them"
        )
    scaled = design / scale
    rhs = target
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        scaled = scaled * w[:, None]
        rhs = target * w
    solution, _, _, singular = np.linalg.lstsq(scaled, rhs, rcond=None)
    coefficients = solution / scale
    residual = target - design @ coefficients
    rank = numerical_rank(singular)
    condition = condition_of(singular, rank)
    stats = fit_statistics(
        target, residual, n_excluded=n_excluded, condition_number=condition, on=on
    )
    return LinearFit(names, coefficients, residual, stats, scale, int(rank))


def sample_mask(
    velocity: np.ndarray,
    terms,
    *,
    settle_samples: int = 0,
    tail_samples: int = 0,
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION,
    velocity_std: float | None = None,
    guard_samples: int = DEFAULT_GUARD_SAMPLES,
) -> np.ndarray:
    """Samples used by the fit, shape (n_samples,), dtype bool.

    Drops the first ``settle_samples`` and last ``tail_samples`` (estimator transients),
    and, when any term uses sign(x'), every sample with
    |x'| < max(``sign_velocity_fraction`` * max|x'|, 3 * ``velocity_std``) together
    with the ``guard_samples`` either side of every such sample.
    """
    mask = np.ones(velocity.size, dtype=bool)
    mask[:settle_samples] = False
    if tail_samples:
        mask[velocity.size - tail_samples :] = False
    if any(get_term(name).uses_sign for name in terms):
        if not 0.0 <= sign_velocity_fraction < 1.0:
            raise InputError("sign_velocity_fraction must be in [0, 1)")
        kept = velocity[settle_samples : velocity.size - tail_samples]  # the mask so far
        peak = max(abs(float(kept.min())), abs(float(kept.max()))) if kept.size else np.nan
        threshold = sign_velocity_fraction * peak
        if velocity_std is not None:
            threshold = max(threshold, NOISE_MULTIPLE * velocity_std)
        low = (velocity < threshold) & (velocity > -threshold)  # |x'| < threshold
        if guard_samples > 0 and low.any():
            width = 2 * int(guard_samples) + 1
            low = np.convolve(low.astype(float), np.ones(width), mode="same") > 0.5
        mask &= ~low
    return mask


def breakaway_samples(
    velocity: np.ndarray,
    used: np.ndarray,
    velocity_std: float | None,
    *,
    min_stick: int = MIN_STICK_SAMPLES,
) -> tuple:
    """Last samples of the sticking intervals that end in a slip, and its direction.

    A stick is a run of at least ``min_stick`` samples with |x'| < 3 ``velocity_std``
    that is followed, before any fitted sample (``used``) of the other sign, by a
    fitted sample: the slip that ends it.  During a stick the friction force is
    whatever holds the joint; its largest magnitude, reached just before the
    breakaway, is the static level, which the model gives at x' -> 0 in the
    direction of the slip (f_f + f_s for Stribeck friction, f_f for Coulomb).  The
    stick's largest |F_T| is at its last sample while the drive keeps loading it.

    Returns
    -------
    index : ndarray of int
        The last stick sample of every such stick.
    direction : ndarray of float
        sign(x') of the slip that follows (+1 or -1).
    """
    velocity = np.asarray(velocity, float)
    if velocity_std is None or not velocity_std > 0:
        return np.empty(0, int), np.empty(0)
    low = np.abs(velocity) < NOISE_MULTIPLE * velocity_std
    edges = np.diff(np.concatenate([[0], low.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    fitted = np.flatnonzero(used)
    index, direction = [], []
    for start, end in zip(starts, ends, strict=True):
        if end - start < min_stick or start == 0 or end >= velocity.size:
            continue
        after = fitted[np.searchsorted(fitted, end) :]
        if after.size == 0 or after[0] - end > min_stick:
            continue
        sign = np.sign(velocity[after[0]])
        if np.any(np.sign(velocity[end : after[0]]) != sign):  # a reversal, not a slip
            continue
        index.append(end - 1)
        direction.append(float(sign))
    return np.asarray(index, int), np.asarray(direction, float)


def map_design(
    force_map: ForceStateMap, displacement, velocity, columns: np.ndarray, target: np.ndarray
) -> tuple:
    """Cell means of the design columns and of the target for a fit on the map.

    Each non-hole cell gives one row: the mean of every basis column over the samples
    in that cell (exact for any term) and the mean transmitted force.

    Returns
    -------
    design : ndarray, shape (n_cells_used, n_terms)
    target : ndarray, shape (n_cells_used,)
    n_holes : int
    """
    index = cell_index(
        displacement, velocity, force_map.displacement_edges, force_map.velocity_edges
    )
    keep = index >= 0
    size = force_map.count.size
    count = np.bincount(index[keep], minlength=size)
    used = count >= force_map.min_count
    design = np.column_stack(
        [
            np.bincount(index[keep], weights=col[keep], minlength=size)[used] / count[used]
            for col in columns.T
        ]
    )
    means = np.bincount(index[keep], weights=target[keep], minlength=size)[used] / count[used]
    return design, means, int((~used).sum())
