"""Parameter uncertainty that is honest for correlated residuals.

The residual of a force-state fit is far from white: the state estimator filters
the sensor noise, and unmodelled physics leaves periodic structure.  The
covariance of the least-squares estimate is therefore the heteroskedasticity-
and autocorrelation-consistent (HAC, Newey-West) sandwich

    cov = (J^T J)^-1  [ sum_{|l| <= L} w_l Gamma_l ]  (J^T J)^-1,
    Gamma_l = sum_t s_{t+l} s_t^T,   s_t = J_t r_t,   w_l = 1 - |l| / (L + 1),

where J is the Jacobian of the model force with respect to every fitted
parameter (the design columns for the coefficients and the mass, a central
difference for shape parameters) and r the residual.  The scores are placed on
the full time axis (zero at samples left out of the fit), so lags are true time
lags.  The bandwidth L follows Andrews (1991): an AR(1) is fitted to each score
column and L = 1.1447 (alpha n)^(1/3) for the Bartlett kernel, limited to n / 4.
The 95 % interval is value +- 1.96 stderr.

A rank-deficient Jacobian (its column-scaled singular values below the rank rule of every
engine, :func:`forcestate.fit.linear.numerical_rank`) leaves some combinations of the
parameters unidentified: every parameter with a component in that null space gets an
infinite standard error (its covariances NaN) instead of the pseudo-inverse's finite one,
which described only the minimum-norm split of the unidentified combination.

The same module propagates an uncertainty in a fixed mass: with
F_T = F - M x'', a mass error dM changes the fitted parameters by
-pinv(J) x'' dM.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.fit.linear import numerical_rank
from forcestate.fit.student import t_quantile

Z95 = 1.959963984540054
N_BATCHES = 30
NULL_COMPONENT = 1e-6  # a parameter with a larger null-space component is not identified


@dataclass(frozen=True)
class Uncertainty:
    """Standard errors, intervals and correlations of fitted parameters.

    Attributes
    ----------
    names : tuple of str
        Parameters, in the order of the covariance.
    values : ndarray, shape (n_params,)
        Estimates (SI).
    covariance : ndarray, shape (n_params, n_params)
        HAC covariance (SI units squared).
    bandwidth : int
        Newey-West lag truncation L, or the batch length [samples].
    method : str
        ``"hac"`` or ``"batch-means"``.
    critical : float
        Two-sided 97.5 % quantile the interval uses: the normal one for HAC, Student's
        t with n_batches - 1 degrees of freedom for batch means.
    """

    names: tuple[str, ...]
    values: np.ndarray
    covariance: np.ndarray
    bandwidth: int
    method: str = "hac"
    critical: float = Z95

    @property
    def stderr(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))

    @property
    def ci95(self) -> np.ndarray:
        """Intervals, shape (n_params, 2)."""
        se = self.stderr
        half = self.critical * se
        return np.column_stack([self.values - half, self.values + half])

    @property
    def correlation(self) -> np.ndarray:
        se = self.stderr
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = self.covariance / np.outer(se, se)
        return np.where(np.outer(se, se) > 0, corr, np.nan)

    def of(self, name: str) -> tuple:
        """(stderr, (low, high)) of one parameter."""
        i = self.names.index(name)
        return float(self.stderr[i]), (float(self.ci95[i, 0]), float(self.ci95[i, 1]))

    def to_dict(self) -> dict:
        corr = self.correlation
        return {
            "method": self.method,
            "bandwidth_samples": self.bandwidth,
            "critical_value": self.critical,
            "correlations": {
                a: {b: float(corr[i, j]) for j, b in enumerate(self.names) if j != i}
                for i, a in enumerate(self.names)
            },
        }

    def summary(self) -> str:
        corr = self.correlation
        pairs = [
            f"{a}~{b} {corr[i, j]:+.3f}"
            for i, a in enumerate(self.names)
            for j, b in enumerate(self.names)
            if j > i and abs(corr[i, j]) > 0.9
        ]
        if self.method == "hac":
            text = f"uncertainty: HAC (Newey-West, L = {self.bandwidth} samples)"
        else:
            text = (
                f"uncertainty: batch means ({self.bandwidth}-sample batches, "
                f"t quantile {self.critical:.3f})"
            )
        return text + (f"; strong correlations: {', '.join(pairs)}" if pairs else "")


def andrews_bandwidth(scores: np.ndarray) -> int:
    """Andrews (1991) AR(1) plug-in bandwidth for the Bartlett kernel [samples].

    Parameters
    ----------
    scores : ndarray, shape (n_samples, n_params)
        Score series on the full time axis.
    """
    n = scores.shape[0]
    numerator = denominator = 0.0
    for column in scores.T:
        a, b = column[1:], column[:-1]
        bb = float(b @ b)
        if bb <= 0:
            continue
        rho = float(np.clip(a @ b / bb, -0.999, 0.999))
        sigma2 = float(np.mean((a - rho * b) ** 2))
        numerator += 4 * rho**2 * sigma2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        denominator += sigma2**2 / (1 - rho) ** 4
    if denominator <= 0:
        return 0
    alpha = numerator / denominator
    return int(min(np.ceil(1.1447 * (alpha * n) ** (1.0 / 3.0)), n // 4))


def long_run_covariance(scores: np.ndarray, bandwidth: int) -> np.ndarray:
    """Bartlett-weighted sum of the lagged score covariances, shape (n_params, n_params)."""
    n, k = scores.shape
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectra = np.fft.rfft(scores, n=size, axis=0)
    lags = np.arange(bandwidth + 1)
    weights = 1.0 - lags / (bandwidth + 1.0)
    out = np.empty((k, k))
    for i in range(k):
        cross = np.fft.irfft(spectra[:, i : i + 1] * np.conj(spectra), n=size, axis=0)
        # cross[l, j] = sum_t s_i(t + l) s_j(t); negative lags at the end
        positive = cross[lags] * weights[:, None]
        negative = cross[(size - lags[1:]) % size] * weights[1:, None]
        out[i] = positive.sum(axis=0) + negative.sum(axis=0)
    return 0.5 * (out + out.T)


def _column_scaled(jacobian) -> tuple:
    """The Jacobian with unit-RMS columns, and the column RMS (zero columns kept at 1)."""
    jacobian = np.asarray(jacobian, dtype=float)
    scale = np.sqrt(np.einsum("ij,ij->j", jacobian, jacobian) / jacobian.shape[0])
    scale[scale == 0] = 1.0
    return jacobian / scale, scale


def _sandwich(scaled_gram: np.ndarray, scale: np.ndarray, meat: np.ndarray) -> np.ndarray:
    """Sandwich covariance bread meat bread of the scaled problem, back in SI units.

    ``scaled_gram`` is J^T J of the column-scaled Jacobian; the bread its pseudo-inverse.
    When J is rank deficient (:func:`forcestate.fit.linear.numerical_rank` of the square
    roots of the eigenvalues), the bread is the inverse on the identified directions and
    every parameter with a component above ``NULL_COMPONENT`` in the others gets an infinite
    variance and NaN covariances.
    """
    scaled_gram = np.asarray(scaled_gram, dtype=float)
    values, vectors = np.linalg.eigh(scaled_gram)  # ascending
    singular = np.sqrt(np.clip(values, 0.0, None))
    rank = numerical_rank(singular)
    if rank == values.size:
        bread = np.linalg.pinv(scaled_gram)
        return bread @ meat @ bread / np.outer(scale, scale)
    kept = vectors[:, values.size - rank :]
    bread = (kept / values[values.size - rank :]) @ kept.T
    covariance = bread @ meat @ bread / np.outer(scale, scale)
    null = vectors[:, : values.size - rank]
    unidentified = np.max(np.abs(null), axis=1) > NULL_COMPONENT
    covariance[unidentified, :] = np.nan
    covariance[:, unidentified] = np.nan
    covariance[unidentified, unidentified] = np.inf
    return covariance


def hac_uncertainty(
    jacobian: np.ndarray,
    residual: np.ndarray,
    values: np.ndarray,
    names,
    *,
    sample_index: np.ndarray,
    n_total: int,
    bandwidth: int | None = None,
) -> Uncertainty:
    """HAC covariance of a least-squares estimate.

    Parameters
    ----------
    jacobian : ndarray, shape (n_used, n_params)
        d(model force)/d(parameter) on the used samples.
    residual : ndarray, shape (n_used,)
        Target minus model [N].
    values : ndarray, shape (n_params,)
        The estimates.
    names : sequence of str
        Parameter names.
    sample_index : ndarray of int, shape (n_used,)
        Position of each used sample in the record.
    n_total : int
        Samples in the record.
    bandwidth : int, optional
        Lag truncation; Andrews' plug-in when None.

    Returns
    -------
    Uncertainty
    """
    scaled, scale = _column_scaled(jacobian)
    scores = np.zeros((n_total, scaled.shape[1]))
    scores[sample_index] = scaled * np.asarray(residual, dtype=float)[:, None]
    if bandwidth is None:
        bandwidth = andrews_bandwidth(scores)
    meat = long_run_covariance(scores, int(bandwidth))
    covariance = _sandwich(scaled.T @ scaled, scale, meat)
    return Uncertainty(tuple(names), np.asarray(values, float), covariance, int(bandwidth))


def batch_means_uncertainty(
    jacobian: np.ndarray,
    residual: np.ndarray,
    values: np.ndarray,
    names,
    *,
    sample_index: np.ndarray,
    n_total: int,
    n_batches: int = N_BATCHES,
) -> Uncertainty:
    """Batch-means sandwich covariance of a least-squares estimate.

    The record is cut into ``n_batches`` contiguous batches; the long-run covariance
    of the scores s_t = J_t r_t is B / (B - 1) sum_b (S_b - S_mean)(S_b - S_mean)^T
    with S_b the score sum of batch b.  Unlike a plug-in Newey-West bandwidth this
    needs no model of the residual's correlation, only batches much longer than its
    correlation time, and the interval takes Student's t with B - 1 degrees of
    freedom for the estimated long-run covariance.

    Parameters
    ----------
    jacobian : ndarray, shape (n_used, n_params)
        d(model force)/d(parameter) on the used samples.
    residual : ndarray, shape (n_used,)
        Target minus model [N].
    values : ndarray, shape (n_params,)
        The estimates.
    names : sequence of str
        Parameter names.
    sample_index : ndarray of int, shape (n_used,)
        Position of each used sample in the record.
    n_total : int
        Samples in the record.
    n_batches : int
        Batches B (at least 2; fewer when the record is short).

    Returns
    -------
    Uncertainty
    """
    scaled, scale = _column_scaled(jacobian)
    sample_index = np.asarray(sample_index)
    scores = scaled * np.asarray(residual, dtype=float)[:, None]
    bounds = batch_bounds(n_total, sample_index.size, n_batches)
    batch = np.searchsorted(bounds, sample_index, side="right") - 1
    index = np.clip(batch, 0, bounds.size - 2)
    sums = np.column_stack(  # per-column bincount: the same sequential sums as np.add.at
        [np.bincount(index, weights=column, minlength=bounds.size - 1) for column in scores.T]
    )
    return _batch_means(scaled.T @ scaled, scale, sums, values, names, n_total)


def batch_bounds(n_total: int, n_used: int, n_batches: int = N_BATCHES) -> np.ndarray:
    """First sample of every batch and the record's end, shape (B + 1,) of int.

    B = ``n_batches``, fewer for fits of under 8 B samples (at least 2); sample t is in
    batch b when bounds[b] <= t < bounds[b + 1] (the record cut into equal lengths).
    """
    count = int(max(2, min(n_batches, n_used // 8)))
    return np.ceil(np.linspace(0, n_total, count + 1)).astype(np.int64)


def batch_means_from_sums(
    gram: np.ndarray, batch_scores: np.ndarray, values, names, *, n_used: int, n_total: int
) -> Uncertainty:
    """:func:`batch_means_uncertainty` from sufficient statistics (the streamed fit).

    Parameters
    ----------
    gram : ndarray, shape (n_params, n_params)
        J^T J of the used samples.
    batch_scores : ndarray, shape (n_batches, n_params)
        Score sums S_b = sum J_t r_t of the batches of :func:`batch_bounds`.
    values : ndarray, shape (n_params,)
        The estimates.
    names : sequence of str
        Parameter names.
    n_used, n_total : int
        Samples fitted and in the record.
    """
    gram = np.asarray(gram, dtype=float)
    scale = np.sqrt(np.diag(gram) / max(n_used, 1))  # the column RMS of _column_scaled
    scale[scale == 0] = 1.0
    scaled_gram = gram / np.outer(scale, scale)
    sums = np.asarray(batch_scores, dtype=float) / scale
    return _batch_means(scaled_gram, scale, sums, values, names, n_total)


def _batch_means(scaled_gram, scale, sums, values, names, n_total) -> Uncertainty:
    """The batch-means sandwich from the scaled J^T J and the scaled batch score sums."""
    n_batches = sums.shape[0]
    centred = sums - sums.mean(axis=0)
    meat = n_batches / (n_batches - 1.0) * centred.T @ centred
    covariance = _sandwich(scaled_gram, scale, meat)
    critical = t_quantile(n_batches - 1, 0.975)
    return Uncertainty(
        tuple(names),
        np.asarray(values, float),
        covariance,
        round(n_total / n_batches),
        "batch-means",
        critical,
    )


def mass_sensitivity(jacobian: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """d(parameters)/dM for a fit of F_T = F - M x'' [SI per kg], shape (n_params,).

    Parameters
    ----------
    jacobian : ndarray, shape (n_used, n_params)
        d(model force)/d(parameter) on the used samples.
    acceleration : ndarray, shape (n_used,)
        Estimated acceleration x'' [m/s^2] on the used samples.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    scale = np.sqrt(np.einsum("ij,ij->j", jacobian, jacobian) / jacobian.shape[0])
    scale[scale == 0] = 1.0
    solution = np.linalg.lstsq(jacobian / scale, -np.asarray(acceleration, float), rcond=None)[0]
    return solution / scale
