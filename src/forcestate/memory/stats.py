"""Statistics of the memory analysis: forcing frequency, HAC covariance, chi-square tests.

Pure functions on numpy arrays used by :mod:`forcestate.memory` and
:mod:`forcestate.memory.linear`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from forcestate.errors import InputError
from forcestate.recording import check_sample_rate

ACF_THRESHOLD = 0.05


def forcing_frequency(force, sample_rate: float) -> float:
    """Forcing frequency [Hz]: the peak of the Hann-windowed force spectrum.

    Parameters
    ----------
    force : ndarray, shape (n_samples,)
        Applied force [N].
    sample_rate : float
        fs [Hz].
    """
    sample_rate = check_sample_rate(sample_rate)
    force = np.asarray(force, dtype=float)
    spectrum = np.abs(np.fft.rfft((force - force.mean()) * np.hanning(force.size)))
    if not np.any(spectrum[1:] > 0):
        raise InputError("the force is constant; it has no forcing frequency")
    peak = int(np.argmax(spectrum[1:])) + 1
    shift = 0.0
    if 1 <= peak < spectrum.size - 1 and np.all(spectrum[peak - 1 : peak + 2] > 0):
        a, b, c = np.log(spectrum[peak - 1 : peak + 2])
        denom = a - 2.0 * b + c
        if denom < 0:
            shift = 0.5 * (a - c) / denom
    return float((peak + shift) * sample_rate / force.size)


def hac_covariance(design: np.ndarray, residual: np.ndarray, lags: int | None = None):
    """Newey-West (Bartlett) covariance of least-squares coefficients.

    Parameters
    ----------
    design : ndarray, shape (n_rows, n_columns)
        Regressors.
    residual : ndarray, shape (n_rows,)
        Least-squares residual.
    lags : int, optional
        Bandwidth; by default twice the lag where the residual's autocorrelation first
        falls below 0.05 (at least 1, at most n_rows // 10).

    Returns
    -------
    covariance : ndarray, shape (n_columns, n_columns)
    lags : int
    """
    n = residual.size
    if lags is None:
        centred = residual - residual.mean()
        spectrum = np.fft.rfft(centred, 2 * n)
        acf = np.fft.irfft(np.abs(spectrum) ** 2)[:n]
        acf = acf / acf[0] if acf[0] > 0 else acf
        below = np.flatnonzero(acf < ACF_THRESHOLD)
        first = int(below[0]) if below.size else n
        lags = int(min(max(2 * first, 1), max(n // 10, 1)))
    scores = design * residual[:, None]
    meat = scores.T @ scores
    for lag in range(1, lags + 1):
        weight = 1.0 - lag / (lags + 1.0)
        gamma = scores[lag:].T @ scores[:-lag]
        meat += weight * (gamma + gamma.T)
    bread = np.linalg.pinv(design.T @ design)
    return bread @ meat @ bread, lags


def fit_plane(columns: np.ndarray, target: np.ndarray) -> tuple:
    scale = np.sqrt(np.mean(columns**2, axis=0))
    scale[scale == 0] = 1.0
    coef = np.linalg.lstsq(columns / scale, target, rcond=None)[0] / scale
    residual = target - columns @ coef
    cov, lags = hac_covariance(columns / scale, residual)
    cov = cov / np.outer(scale, scale)
    return coef, residual, cov, lags


@dataclass(frozen=True)
class DependenceTest:
    """A chi-square test of whether differences exceed their uncertainties.

    Attributes
    ----------
    name : str
        ``"frequency"``, ``"amplitude"`` or ``"linear_memory_fit"``.
    chi2 : float
        Test statistic.
    dof : int
        Degrees of freedom.
    p_value : float
        Probability of a chi^2 at least this large when there is no dependence.
    significant : bool
        ``p_value < significance``.
    """

    name: str
    chi2: float
    dof: int
    p_value: float
    significant: bool

    def to_dict(self) -> dict:
        return {
            "chi2": self.chi2,
            "dof": self.dof,
            "p_value": self.p_value,
            "significant": self.significant,
        }


def chi2_test(name: str, chi2: float, dof: int, significance: float) -> DependenceTest:
    dof = int(max(dof, 1))
    p_value = float(stats.chi2.sf(chi2, dof))
    return DependenceTest(name, float(chi2), dof, p_value, bool(p_value < significance))


def homogeneity_chi2(estimates, covariances) -> tuple:
    """chi^2 of equal means: sum_i (theta_i - theta_bar)' C_i^-1 (theta_i - theta_bar).

    Parameters
    ----------
    estimates : ndarray, shape (n_groups, n_parameters)
    covariances : ndarray, shape (n_groups, n_parameters, n_parameters)

    Returns
    -------
    chi2 : float
    dof : int
        (n_groups - 1) * n_parameters.
    mean : ndarray, shape (n_parameters,)
        Precision-weighted mean.
    """
    estimates = np.asarray(estimates, float)
    covariances = np.asarray(covariances, float)
    # work in coordinates scaled by the parameters' typical standard errors: a pinv of
    # the raw covariance (columns x, x^3, 1 differ by orders of magnitude) would drop
    # its smallest eigenvalues -- the best-determined directions, which carry the chi^2
    scale = np.sqrt(np.mean(np.abs(np.diagonal(covariances, axis1=1, axis2=2)), axis=0))
    scale[~(scale > 0)] = 1.0
    scaled = estimates / scale
    precisions = [
        np.linalg.pinv(0.5 * (c + c.T) / np.outer(scale, scale), rcond=1e-12, hermitian=True)
        for c in covariances
    ]
    total = np.sum(precisions, axis=0)
    mean = np.linalg.pinv(total, hermitian=True) @ np.sum(
        [p @ e for p, e in zip(precisions, scaled, strict=True)], axis=0
    )
    chi2 = sum(float((e - mean) @ p @ (e - mean)) for p, e in zip(precisions, scaled, strict=True))
    mean = mean * scale
    return chi2, (estimates.shape[0] - 1) * estimates.shape[1], mean


def amplitude_bands(displacement: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Label 0 (low) / 1 (high amplitude) per sample by the median displacement envelope."""
    centred = displacement - np.mean(displacement[used])
    envelope = np.abs(signal.hilbert(centred))
    threshold = np.median(envelope[used])
    return (envelope > threshold).astype(int)
