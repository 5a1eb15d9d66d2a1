"""Statistics of the memory analysis: forcing frequency, HAC covariance, chi-square tests.

Pure functions on numpy arrays used by :mod:`forcestate.memory` and
:mod:`forcestate.memory.linear`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from forcestate.errors import InputError
from forcestate.fit.uncertainty import long_run_covariance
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


def hac_lags(residual: np.ndarray) -> int:
    """Newey-West bandwidth: twice the lag where the residual's autocorrelation first
    falls below 0.05 (at least 1, at most n_rows // 10)."""
    n = residual.size
    centred = residual - residual.mean()
    spectrum = np.fft.rfft(centred, 2 * n)
    acf = np.fft.irfft(np.abs(spectrum) ** 2)[:n]
    acf = acf / acf[0] if acf[0] > 0 else acf
    below = np.flatnonzero(acf < ACF_THRESHOLD)
    first = int(below[0]) if below.size else n
    return int(min(max(2 * first, 1), max(n // 10, 1)))


def _hac_meat(design: np.ndarray, residual: np.ndarray, lags: int) -> np.ndarray:
    # the Bartlett-weighted long-run covariance of the scores, shared with fit.uncertainty
    return long_run_covariance(design * residual[:, None], int(lags))


def hac_covariance(design: np.ndarray, residual: np.ndarray, lags: int | None = None):
    """Newey-West (Bartlett) covariance of least-squares coefficients.

    Parameters
    ----------
    design : ndarray, shape (n_rows, n_columns)
        Regressors.
    residual : ndarray, shape (n_rows,)
        Least-squares residual.
    lags : int, optional
        Bandwidth; by default :func:`hac_lags` of the residual.

    Returns
    -------
    covariance : ndarray, shape (n_columns, n_columns)
    lags : int
    """
    if lags is None:
        lags = hac_lags(residual)
    bread = np.linalg.pinv(design.T @ design)
    return bread @ _hac_meat(design, residual, lags) @ bread, lags


def hac_covariance_blocks(design: np.ndarray, residual: np.ndarray, sizes) -> tuple:
    """Newey-West covariance of a regression stacked from independent records.

    The score autocovariance is summed within each block of rows (one record each,
    with its own bandwidth), never across the joins between records.

    Parameters
    ----------
    design : ndarray, shape (n_rows, n_columns)
        Stacked regressors.
    residual : ndarray, shape (n_rows,)
        Least-squares residual.
    sizes : sequence of int
        Rows per block, in stacking order (summing to n_rows).

    Returns
    -------
    covariance : ndarray, shape (n_columns, n_columns)
    lags : list of int
        Bandwidth per block.
    """
    bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    if bounds[-1] != residual.size:
        raise InputError("block sizes do not add up to the number of rows")
    meat = np.zeros((design.shape[1], design.shape[1]))
    lags = []
    for lo, hi in itertools.pairwise(bounds):
        lag = hac_lags(residual[lo:hi])
        lags.append(lag)
        meat += _hac_meat(design[lo:hi], residual[lo:hi], lag)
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
    """A chi-square test of whether differences exceed their uncertainties and a margin.

    A difference counts only when it is both statistically significant (``p_value``
    below the level) and practically significant: its size ``effect``, relative to the
    joint's dynamic stiffness (or force) scale, exceeds the equivalence ``margin``.  On
    clean records the standard errors are nearly zero, and differences of estimation
    and rounding error alone would otherwise be "significant".

    Attributes
    ----------
    name : str
        ``"frequency"``, ``"amplitude"``, ``"linear_memory_fit"``, ``"loss_amplitude"``
        or ``"rate_independence"``.
    chi2 : float
        Test statistic.
    dof : int
        Degrees of freedom.
    p_value : float
        Probability of a chi^2 at least this large when there is no dependence.
    significant : bool
        ``statistically_significant`` and ``effect`` above ``margin`` (an effect of None
        is not compared).
    effect : float or None
        The largest difference the test measures, relative to the scale it is judged on
        (see :func:`relative_plane_difference`) [-].
    margin : float
        The equivalence margin: relative differences up to it count as none [-].
    statistically_significant : bool or None
        ``p_value < significance`` (None: the same as ``significant``).
    """

    name: str
    chi2: float
    dof: int
    p_value: float
    significant: bool
    effect: float | None = None
    margin: float = 0.0
    statistically_significant: bool | None = None

    @property
    def below_margin(self) -> bool:
        """Statistically significant, but no larger than the equivalence margin."""
        return bool(self.statistically_significant and not self.significant)

    def verdict(self) -> str:
        """'significant', 'not significant', or why a significant chi^2 does not count."""
        if self.significant:
            return "significant"
        if self.below_margin:
            return (
                f"statistically significant, but the largest difference "
                f"{100 * self.effect:.2g} % is within the {100 * self.margin:.3g} % margin: "
                "not significant"
            )
        return "not significant"

    def to_dict(self) -> dict:
        return {
            "chi2": self.chi2,
            "dof": self.dof,
            "p_value": self.p_value,
            "significant": self.significant,
            "statistically_significant": self.significant
            if self.statistically_significant is None
            else self.statistically_significant,
            "relative_difference": self.effect,
            "margin": self.margin,
        }


def chi2_test(
    name: str,
    chi2: float,
    dof: int,
    significance: float,
    effect: float | None = None,
    margin: float = 0.0,
) -> DependenceTest:
    """The chi^2 test at level ``significance``, significant only with ``effect > margin``.

    Parameters
    ----------
    name : str
    chi2 : float
    dof : int
        Degrees of freedom (at least 1 is used).
    significance : float
        Level alpha.
    effect : float, optional
        Relative size of the largest difference [-]; None: judged on chi^2 alone.
    margin : float
        Equivalence margin [-] (relative differences up to it count as none).
    """
    dof = int(max(dof, 1))
    p_value = float(stats.chi2.sf(chi2, dof))
    statistical = bool(p_value < significance)
    effect = None if effect is None else float(effect)
    practical = effect is None or not effect <= margin  # a NaN effect does not hide a chi^2
    return DependenceTest(
        name,
        float(chi2),
        dof,
        p_value,
        statistical and practical,
        effect,
        float(margin),
        statistical,
    )


def dynamic_stiffness(k_eff, b_eff, frequency_hz) -> np.ndarray:
    """|K*| = |k_eff + i omega b_eff| [N/m]: the force per displacement amplitude of a plane.

    Parameters
    ----------
    k_eff : array_like
        Effective stiffness [N/m].
    b_eff : array_like
        Effective damping [N s/m].
    frequency_hz : array_like
        Test frequency [Hz].
    """
    omega = 2.0 * np.pi * np.asarray(frequency_hz, float)
    return np.hypot(np.asarray(k_eff, float), omega * np.asarray(b_eff, float))


def relative_plane_difference(planes, references, frequencies_hz) -> float:
    """Largest |dk + i omega db| / |K*| over tests: plane differences as a fraction of the force.

    A plane (k_eff, b_eff) at frequency omega and amplitude A carries the force
    (k_eff + i omega b_eff) A; a change (dk, db) changes it by (dk + i omega db) A.

    Parameters
    ----------
    planes : array_like, shape (n_tests, 2)
        Each test's (k_eff [N/m], b_eff [N s/m]).
    references : array_like, shape (n_tests, 2) or (2,)
        What each is compared with (a common mean, a model's planes).
    frequencies_hz : array_like, shape (n_tests,)
        Test frequencies [Hz].

    Returns
    -------
    float
        The largest relative difference [-].
    """
    planes = np.asarray(planes, float)
    diff = planes - np.broadcast_to(np.asarray(references, float), planes.shape)
    frequencies_hz = np.asarray(frequencies_hz, float)
    change = dynamic_stiffness(diff[:, 0], diff[:, 1], frequencies_hz)
    scale = dynamic_stiffness(planes[:, 0], planes[:, 1], frequencies_hz)
    return float(np.max(change / scale))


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


def homogeneity_chi2_joint(estimates, covariance) -> tuple:
    """chi^2 of equal means when the groups' estimates are correlated.

    (theta - A mu)' C^-1 (theta - A mu) with the generalised-least-squares mean mu,
    theta the groups' estimates stacked and C their joint covariance (e.g. planes that
    share one fitted mass, whose uncertainty moves every plane at once).

    Parameters
    ----------
    estimates : ndarray, shape (n_groups, n_parameters)
    covariance : ndarray, shape (n_groups * n_parameters, n_groups * n_parameters)
        Joint covariance of the estimates stacked group by group.

    Returns
    -------
    chi2 : float
    dof : int
        (n_groups - 1) * n_parameters.
    mean : ndarray, shape (n_parameters,)
    """
    estimates = np.asarray(estimates, float)
    n_groups, n_par = estimates.shape
    covariance = np.asarray(covariance, float)
    if covariance.shape != (n_groups * n_par, n_groups * n_par):
        raise InputError("the joint covariance does not match the estimates")
    scale = np.sqrt(np.mean(np.abs(np.diag(covariance)).reshape(n_groups, n_par), axis=0))
    scale[~(scale > 0)] = 1.0
    theta = (estimates / scale).ravel()
    full_scale = np.tile(scale, n_groups)
    cov = covariance / np.outer(full_scale, full_scale)
    precision = np.linalg.pinv(0.5 * (cov + cov.T), rcond=1e-12, hermitian=True)
    design = np.tile(np.eye(n_par), (n_groups, 1))
    mean = np.linalg.solve(design.T @ precision @ design, design.T @ precision @ theta)
    r = theta - design @ mean
    return float(r @ precision @ r), (n_groups - 1) * n_par, mean * scale


def amplitude_bands(displacement: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Label 0 (low) / 1 (high amplitude) per sample by the median displacement envelope."""
    centred = displacement - np.mean(displacement[used])
    envelope = np.abs(signal.hilbert(centred))
    threshold = np.median(envelope[used])
    return (envelope > threshold).astype(int)


def amplitude_chi2(prepared, mass: float, terms: tuple, *, with_effect: bool = False) -> tuple:
    """(chi^2, dof) of the memoryless ``terms`` between the low- and high-amplitude halves
    of one prepared test (``memory.analysis._Prepared``); (0, 0) when a half is too short.

    With ``with_effect``, also the size of the difference: the RMS over the used samples of
    the force the two halves' maps differ by, relative to the RMS of F_T about its mean
    (0.0 when a half is too short).
    """
    from forcestate.forcemap import transmitted_force
    from forcestate.terms import StateData, design_matrix

    u = prepared.used
    state = StateData(prepared.displacement, prepared.velocity, prepared.recording.sample_rate)
    columns = design_matrix(terms, state)
    target = transmitted_force(prepared.recording.force, prepared.acceleration, mass)
    bands = amplitude_bands(prepared.displacement, u)
    estimates, covariances = [], []
    for band in (0, 1):
        rows = u & (bands == band)
        if rows.sum() <= 4 * len(terms):
            return (0.0, 0, 0.0) if with_effect else (0.0, 0)
        coef, _, cov, _ = fit_plane(columns[rows], target[rows])
        estimates.append(coef)
        covariances.append(cov)
    chi2, dof, _ = homogeneity_chi2(estimates, covariances)
    if not with_effect:
        return chi2, dof
    change = columns[u] @ (estimates[1] - estimates[0])
    scale = np.sqrt(np.mean((target[u] - np.mean(target[u])) ** 2))
    return chi2, dof, float(np.sqrt(np.mean(change**2)) / scale)
