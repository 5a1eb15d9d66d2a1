"""Generalised cross-validation of a trial smoother design, in the frequency domain.

The jerk search (:func:`forcestate.estimation.smoother_noise.design_smoother`) scores each
trial intensity q by the GCV score of the smoother on a segment of the record,

    GCV(q) = mean over samples and channels of (r_k / sigma)^2 / (1 - trace(hat) / m)^2,

r_k the measured minus the fitted measurement (H times the smoothed state) and
trace(hat) = trace(H P_s H^T R^-1) the steady-state influence of a sample on its own fit.
The steady-state smoother is linear and time-invariant: on the segment's periodic
extension the whitened residual is (I - T(theta)) applied to the whitened measurements,
T the m x m transfer matrix from the measured rows to their fitted values (forward
filter, then RTS pass), and its sum of squares a quadratic form in the segment's
periodogram (Parseval):

    sum_k |r_k|^2 = sum over rfft bins of trace((I - T) S (I - T)^H).

The segment is transformed once (:func:`segment_spectrum`); the periodogram is summed over
bands (single bins up to ``SINGLE_BINS``, then bands of 1/``BAND_BINS`` relative width,
T evaluated at each band's power-weighted mean frequency): the error is that of the
spectral lines sharing a band where T varies, 4e-5 of the score of a 25-tone record with
single bins only up to 1024 and a few 1e-9 with them up to 4096.

The periodic extension differs from the segment smoothed on its own only near the two
ends: there the segment's smoothing has its warm start and its RTS end (filter-quality
estimates), the periodic one the wrap from the last sample to the first.  Those ends are
run in the time domain (:func:`edge_correction`: two runs over the wrap, the ends' own
warm start and RTS end as free responses in closed form): the periodic residual over
``Z`` samples either side of the wrap is replaced by the residual of the segment's own
smoothing over its first and last ``Z`` samples, ``Z`` the samples over which the
slowest mode of the filter and smoother decays to ``EDGE_DECAY``.  The score is then that
of the time-domain smoothing to a few 1e-6 (tests/test_smoother_gcv.py), at a cost
bounded by the smoother's memory, not the segment's length.  A trial design whose memory
is more than 1/``EDGE_RUNS`` of the segment is scored by smoothing the segment whole
instead (:func:`segment_residual`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.smoother_apply import _run_modal
from forcestate.estimation.smoother_design import (
    _ORDER,
    ScaledModel,
    _decay_samples,
    _real_modal,
    _transition,
    discrete_lyapunov,
    placed_kalman,
)

EDGE_DECAY = 1e-10  # the edge runs span the decay of the slowest mode to this
EDGE_RUNS = 6  # ... and are used on segments at least this many such spans long
SINGLE_BINS = 4096  # single rfft bins up to this index (lines: 40 Hz at 1 kHz and 2^17)
BAND_BINS = 1024  # ... then bands of 1/BAND_BINS relative width


@dataclass(frozen=True)
class SegmentSpectrum:
    """A whitened segment and its band-summed cross-periodogram.

    Attributes
    ----------
    theta : ndarray, shape (n_bands,)
        Power-weighted mean frequency of each band [rad/sample].
    cross : ndarray, shape (n_bands, m, m), complex
        Sum over the band's rfft bins of c_k Z_k Z_k^H / N (c_k = 2 for the bins standing
        for a negative-frequency twin), Z the rfft of the whitened channels.
    segment : ndarray, shape (m, n_samples)
        The whitened channels (each measured channel over its noise standard deviation).
    phasor : ndarray, shape (n_bands,), complex
        e^{j theta}, for every trial's response.
    """

    theta: np.ndarray
    cross: np.ndarray
    segment: np.ndarray
    phasor: np.ndarray


def band_edges(n_bins: int, single: int = SINGLE_BINS, per_band: int = BAND_BINS) -> np.ndarray:
    """Start indices of the bands over ``n_bins`` rfft bins.

    Single bins up to index ``single``, then bands of about 1/``per_band`` relative width.
    """
    edges = list(range(min(n_bins, single)))
    k = len(edges)
    while k < n_bins:
        edges.append(k)
        k += max(1, k // per_band)
    return np.array(edges, dtype=np.int64)


def segment_spectrum(whitened: np.ndarray) -> SegmentSpectrum:
    """The band-summed cross-periodogram of ``whitened``, shape (m, n_samples).

    ``whitened`` holds each measured channel over its noise standard deviation (with its
    mean removed where the smoother removes it).
    """
    whitened = np.ascontiguousarray(whitened, dtype=float)
    n = whitened.shape[1]
    spectrum = np.fft.rfft(whitened, axis=1).T  # (n_bins, m)
    n_bins = spectrum.shape[0]
    twin = np.full(n_bins, 2.0)  # bins standing for themselves and their negative twin
    twin[0] = 1.0
    if n % 2 == 0:
        twin[-1] = 1.0
    per_bin = (twin / n)[:, None, None] * spectrum[:, :, None] * spectrum.conj()[:, None, :]
    edges = band_edges(n_bins)
    power = np.real(np.einsum("kii->k", per_bin))
    theta = 2.0 * np.pi * np.arange(n_bins) / n
    band_power = np.add.reduceat(power, edges)
    mean_theta = np.add.reduceat(theta, edges) / np.diff(np.append(edges, n_bins))
    safe = np.where(band_power > 0.0, band_power, 1.0)
    centroid = np.where(band_power > 0.0, np.add.reduceat(power * theta, edges) / safe, mean_theta)
    cross = np.add.reduceat(per_bin, edges, axis=0)
    return SegmentSpectrum(centroid, cross, whitened, np.exp(1j * centroid))


@dataclass(frozen=True)
class TrialDesign:
    """What the GCV score needs of a trial design (scaled units: time in samples).

    Attributes
    ----------
    model : ScaledModel
        The model designed for.
    kalman : ndarray, shape (n_states, n_rows)
        Steady-state Kalman gain K.
    forward : ndarray, shape (n_states, n_states)
        Filter matrix (I - K H) F.
    smoother : ndarray, shape (n_states, n_states)
        RTS gain G.
    smoothed : ndarray, shape (n_states, n_states)
        Steady-state smoothed covariance P_s.
    q_bias : float
        Bias intensity of the pole placement (scaled), a warm start for nearby trials.
    """

    model: ScaledModel
    kalman: np.ndarray
    forward: np.ndarray
    smoother: np.ndarray
    smoothed: np.ndarray
    q_bias: float


def trial_design(model: ScaledModel, bias_start: float | None = None) -> TrialDesign:
    """Kalman gain, RTS gain and smoothed covariance of ``model`` (as in ``smoother_gains``).

    The Riccati equation by the eigenvector method (``placed_kalman(fast=True)``); none of
    the modal forms the application needs.
    """
    pred, ks, forward, _, q_bias = placed_kalman(model, bias_start, fast=True)
    n, hs = model.n_states, model.observation
    transition = _transition(n)
    filt = (np.eye(n) - ks @ hs) @ pred
    gain = filt @ transition.T @ np.linalg.inv(pred)
    smoothed = discrete_lyapunov(gain, filt - gain @ pred @ gain.T)
    smoothed = 0.5 * (smoothed + smoothed.T)
    return TrialDesign(model, ks, forward, gain, smoothed, float(q_bias))


def _powers(values: np.ndarray, count: int) -> np.ndarray:
    """values[:, None] ** arange(count) for complex ``values`` with |values| <= 1, shape
    (n, count): the products of two tables of sqrt(count) powers each, |v|^k e^{j k arg v}
    (rounding a few ulp beyond the k roundings of arg v and |v| that a recursion over k
    samples carries as well), one complex product per entry."""
    width = max(1, int(np.ceil(np.sqrt(count))))
    rows = -(-count // width)
    magnitude, phase = np.abs(values)[:, None], np.angle(values)[:, None]
    fine = np.arange(width, dtype=float)
    coarse = width * np.arange(rows, dtype=float)
    small = magnitude**fine * np.exp(1j * phase * fine)
    large = magnitude**coarse * np.exp(1j * phase * coarse)
    table = large[:, :, None] * small[:, None, :]
    return table.reshape(values.size, rows * width)[:, :count]


@dataclass(frozen=True)
class _Eigen:
    """Eigenvalues and eigenvectors of a trial's filter matrix A and RTS gain G (complex),
    computed once for its periodic residual and its edge correction."""

    values_f: np.ndarray
    vectors_f: np.ndarray
    values_s: np.ndarray
    vectors_s: np.ndarray


def _eigen(trial: TrialDesign) -> _Eigen:
    values_f, vectors_f = np.linalg.eig(trial.forward)
    values_s, vectors_s = np.linalg.eig(trial.smoother)
    return _Eigen(values_f, vectors_f, values_s, vectors_s)


def _response_terms(
    trial: TrialDesign, row_scale: np.ndarray, column_scale: np.ndarray, eigen=None
):
    """The partial fractions of T (see :func:`measurement_response`), the rows of T
    multiplied by ``row_scale`` and its columns by ``column_scale``:
    ``(values_s, values_f, residues, constant)``, T(z) = sum_i D_i / (1 - mu_i z) +
    sum_j E_j / (1 - lambda_j / z) - F with ``residues`` the rows D_i then E_j, shape
    (2 n_states, m * m), and ``constant`` F, shape (m * m,).

    1 / ((1 - mu z)(1 - lambda / z)) = (1 / (1 - mu z) + 1 / (1 - lambda / z) - 1) /
    (1 - mu lambda), so D_i = sum_j C_ij / (1 - mu_i lambda_j), E_j = sum_i C_ij /
    (1 - mu_i lambda_j), F = sum_ij C_ij / (1 - mu_i lambda_j): 2 n terms a frequency in
    place of n^2 (equal to the double sum to a few 1e-14 of T, tests/test_smoother_gcv.py).
    """
    model = trial.model
    m, n = len(model.channels), model.n_states
    rows = model.observation[:m]
    eigen = _eigen(trial) if eigen is None else eigen
    values_f, vectors_f = eigen.values_f, eigen.vectors_f
    values_s, vectors_s = eigen.values_s, eigen.vectors_s
    into_f = np.linalg.solve(vectors_f, trial.kalman[:, :m]) * column_scale[None, :]  # (n, m)
    between = np.linalg.solve(vectors_s, (np.eye(n) - trial.smoother @ _transition(n)) @ vectors_f)
    out_s = (rows @ vectors_s) * row_scale[:, None]  # (m, n)
    weighted = between / (1.0 - np.multiply.outer(values_s, values_f))
    left = weighted @ into_f  # (n, m): D_i = outer(out_s[:, i], left[i])
    right = out_s @ weighted  # (m, n): E_j = outer(right[:, j], into_f[j])
    residues = np.concatenate(
        [
            (out_s.T[:, :, None] * left[:, None, :]).reshape(n, m * m),
            (right.T[:, :, None] * into_f[:, None, :]).reshape(n, m * m),
        ]
    )
    return values_s, values_f, residues, (out_s @ left).reshape(m * m)


def _response(terms, phasor: np.ndarray, m: int) -> np.ndarray:
    """T at the unit phasors ``phasor`` = e^{j theta} from :func:`_response_terms`,
    shape (n_freq, m, m): one matrix product over all frequencies."""
    values_s, values_f, residues, constant = terms
    n_s = values_s.size
    products = np.empty((phasor.size, n_s + values_f.size), dtype=complex)
    np.multiply(phasor[:, None], values_s, out=products[:, :n_s])
    np.multiply(phasor.conj()[:, None], values_f, out=products[:, n_s:])
    response = np.reciprocal(np.subtract(1.0, products, out=products), out=products) @ residues
    response -= constant
    return response.reshape(-1, m, m)


def measurement_response(trial: TrialDesign, theta: np.ndarray) -> np.ndarray:
    """T(theta): measured rows to fitted measurements, shape (n_freq, m, m), scaled units.

    The forward filter (I - A e^{-j theta})^-1 K, then the RTS pass
    (I - G e^{j theta})^-1 (I - G F), then H, each through the eigenvectors of A and G:
    T = sum over eigenvalue pairs (i, j) of C_ij / ((1 - mu_i z)(1 - lambda_j / z)), with
    C_ij = (H U)[:, i] (U^-1 (I - G F) V)[i, j] (V^-1 K)[j, :], in partial fractions
    (:func:`_response_terms`), one matrix product over all frequencies.
    """
    m = len(trial.model.channels)
    ones = np.ones(m)
    phasor = np.exp(1j * np.asarray(theta, float))
    return _response(_response_terms(trial, ones, ones), phasor, m)


def _forward_run(modal, kalman: np.ndarray, y: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Filtered states s_j = A s_{j-1} + K y_j over ``y`` (m, L) from s_{-1} = ``state``."""
    basis, inverse, blocks = modal
    return basis @ _run_modal(blocks, inverse @ kalman @ y, inverse @ state)


def _backward_run(modal, blend: np.ndarray, filtered: np.ndarray, after: np.ndarray):
    """Smoothed states t_j = G t_{j+1} + (I - G F) s_j over ``filtered``, t_L = ``after``."""
    basis, inverse, blocks = modal
    inputs = inverse @ blend @ np.ascontiguousarray(filtered[:, ::-1])
    return (basis @ _run_modal(blocks, inputs, inverse @ after))[:, ::-1]


def _warm_start(trial: TrialDesign, modal, y: np.ndarray, length: int) -> np.ndarray:
    """s_{-1} of the segment's smoothing: the filter run backwards over its first samples.

    As :func:`forcestate.estimation.smoother_apply._warm_state` (time reversed, x' -> -x').
    """
    n = trial.model.n_states
    transition = _transition(n)
    reverse = y[:, length - 1 :: -1].copy()
    guess = np.zeros(n)
    for i, name in enumerate(trial.model.channels):
        sign = -1.0 if name == "velocity" else 1.0
        reverse[i] *= sign
        guess[_ORDER[name]] = sign * reverse[i, 0]
    m = len(trial.model.channels)
    start = np.linalg.solve(transition, guess)
    basis, inverse, blocks = modal
    inputs = inverse @ trial.kalman[:, :m] @ reverse
    end = basis @ _run_modal(blocks, inputs, inverse @ start)[:, -1]  # only the last state
    flip = np.ones(n)
    flip[1] = -1.0
    return np.linalg.solve(transition, flip * end)


def segment_residual(trial: TrialDesign, spectrum: SegmentSpectrum) -> float:
    """Whitened residual sum of the segment smoothed whole: warm start, filter, RTS pass.

    For a design whose memory is too long for :func:`edge_correction`.
    """
    model = trial.model
    m, n = len(model.channels), model.n_states
    forward, backward = _real_modal(trial.forward), _real_modal(trial.smoother)
    noise = np.sqrt(np.diag(model.noise_covariance)[:m])
    y = spectrum.segment * noise[:, None]  # scaled units
    warm = min(_decay_samples(forward[2], 1e-8), 1 << 20, y.shape[1])
    filtered = _forward_run(forward, trial.kalman[:, :m], y, _warm_start(trial, forward, y, warm))
    blend = np.eye(n) - trial.smoother @ _transition(n)
    smoothed = _backward_run(backward, blend, filtered, _transition(n) @ filtered[:, -1])
    return float(np.sum(((y - model.observation[:m] @ smoothed) / noise[:, None]) ** 2))


def _filter_end(
    trial: TrialDesign, eigen: _Eigen, y: np.ndarray, length: int, powers=None
) -> np.ndarray:
    """s_{-1} of the segment's smoothing (as :func:`_warm_start`), the reverse filter's last
    state in closed form: V (lam^L (V^-1 s_start) + sum_t lam^t V^-1 K y'_t), y' the first
    ``length`` samples of ``y`` (m, N) with the velocity's sign flipped (the run's inputs
    in reverse order, t = 0 the first sample); ``powers``: lam^t for t = 0 .. ``length``
    or more (:func:`_powers`), when the caller has them."""
    length = min(length, y.shape[1])
    model = trial.model
    n, m = model.n_states, len(model.channels)
    transition = _transition(n)
    signs = np.array([-1.0 if name == "velocity" else 1.0 for name in model.channels])
    guess = np.zeros(n)
    for i, name in enumerate(model.channels):
        guess[_ORDER[name]] = signs[i] * y[i, length - 1]
    start = np.linalg.solve(transition, guess)
    lam, vectors = eigen.values_f, eigen.vectors_f
    into = np.linalg.solve(vectors, trial.kalman[:, :m] * signs[None, :])  # (n, m)
    powers = _powers(lam, length) if powers is None else powers[:, :length]
    weighted = y[:, :length] @ powers.T  # (m, n): sum_t y_t lam^t
    modal = lam**length * np.linalg.solve(vectors, start) + np.einsum("la,al->l", into, weighted)
    end = np.real(vectors @ modal)
    flip = np.ones(n)
    flip[1] = -1.0
    return np.linalg.solve(transition, flip * end)


def edge_correction(
    trial: TrialDesign, spectrum: SegmentSpectrum, eigen: _Eigen | None = None
) -> float | None:
    """Whitened residual sum of the segment's own ends minus that of the periodic wrap.

    Over the ``Z`` samples either side of the wrap (``Z`` the decay of the slowest mode to
    ``EDGE_DECAY``), each run with ``Z`` more samples before and after for its transients.
    None when the segment is shorter than ``EDGE_RUNS`` such spans.

    Two runs over the measurements: the filter over the periodic extension around the
    wrap (6 Z samples) and the RTS pass over its last 4 Z.  The segment's own ends differ
    from them only by free responses (the warm start's filtered state at the segment's
    start, the RTS end t_N = F s_{N-1} at its end), sums of eigenvalue powers, in closed
    form: with A = V diag(lam) V^-1 and G = U diag(mu) U^-1, a filtered difference
    V lam^(k+1) c gives the smoothed difference U e_j,
    e_j = P lam^(j+1) - (P lam^(L+1)) mu^(L-j), P_il = (U^-1 (I - G F) V)_il c_l /
    (1 - mu_i lam_l), over the L = 2 Z samples of the head run; the warm start's reverse
    filter, a single end state, is a power-weighted sum (:func:`_filter_end`).  Equal to
    running each end (tests/test_smoother_gcv.py keeps those runs as the reference).
    """
    model = trial.model
    m, n = len(model.channels), model.n_states
    eigen = _eigen(trial) if eigen is None else eigen
    forward = _real_modal(trial.forward, (eigen.values_f, eigen.vectors_f))
    backward = _real_modal(trial.smoother, (eigen.values_s, eigen.vectors_s))
    span = max(_decay_samples(forward[2], EDGE_DECAY), _decay_samples(backward[2], EDGE_DECAY))
    total = spectrum.segment.shape[1]
    if EDGE_RUNS * span > total:
        return None
    noise = np.sqrt(np.diag(model.noise_covariance)[:m])
    z = span
    # only the segment's first and last 3 z samples are read, in scaled units
    first = spectrum.segment[:, : 3 * z] * noise[:, None]
    last = spectrum.segment[:, total - 3 * z :] * noise[:, None]
    # the runs in real modal coordinates: forward u_j = B_f u_{j-1} + V^-1 K y_j (filtered
    # states V u), backward v_j = B_s v_{j+1} + W^-1 (I - G F) V u_j (smoothed states W v)
    (basis_f, inverse_f, blocks_f), (basis_s, inverse_s, blocks_s) = forward, backward
    transition = _transition(n)
    blend = np.eye(n) - trial.smoother @ transition
    into = inverse_f @ trial.kalman[:, :m]
    rows = model.observation[:m]
    weights = 1.0 / noise[:, None]
    # the periodic extension around the wrap: index i is sample i - 3 z mod N; filtered
    # from rest 2 z samples before the first residual, smoothed from rest 2 z after the last
    wrapped = np.hstack([last, first])
    filtered = _run_modal(blocks_f, into @ wrapped, np.zeros(n))  # wrapped 0 .. 6 z
    inputs = (inverse_s @ blend @ basis_f) @ filtered[:, : 2 * z - 1 : -1]
    smoothed = _run_modal(blocks_s, inputs, np.zeros(n))[:, ::-1]  # wrapped 2 z .. 6 z
    residual = (wrapped[:, 2 * z : 4 * z] - (rows @ basis_s) @ smoothed[:, : 2 * z]) * weights
    periodic = float(np.sum(residual**2))
    vectors_s, mu = eigen.vectors_s, eigen.values_s
    out = rows @ vectors_s  # fitted measurements of U-coordinates (m, n)
    # the segment's first z samples (wrapped 3 z .. 4 z): the head run from the warm start
    # over wrapped 3 z .. 5 z, its RTS pass from the periodic smoothed state at 5 z
    lam, vectors_f = eigen.values_f, eigen.vectors_f
    warm = min(_decay_samples(forward[2], 1e-8), 1 << 20, total)  # (< z: 1e-8 < EDGE_DECAY)
    lam_powers = _powers(lam, max(z, warm) + 1)  # lam^0 .. lam^z: the warm start's, the head's
    mu_powers = _powers(mu, z + 1)[:, :0:-1]  # mu^z .. mu^1: the tail's (and the head's)
    filtered_gap = _filter_end(trial, eigen, first, warm, lam_powers)
    c = np.linalg.solve(vectors_f, filtered_gap - basis_f @ filtered[:, 3 * z - 1])
    length = 2 * z
    coupling = np.linalg.solve(vectors_s, blend @ vectors_f) * c[None, :]
    coupling /= 1.0 - np.multiply.outer(mu, lam)
    # e_j = P lam^(j+1) - (P lam^(2z+1)) mu^z mu^(z-j), j = 0 .. z-1
    late = (coupling @ lam ** (length + 1)) * mu**z
    head = (out @ coupling) @ lam_powers[:, 1:] - (out * late[None, :]) @ mu_powers
    start_sum = float(np.sum((residual[:, z:] - np.real(head) * weights) ** 2))
    # its last z samples (wrapped 2 z .. 3 z): the periodic filter, then the RTS end
    # t_N = F s_{N-1} in place of the periodic smoothed state at 3 z
    after = transition @ (basis_f @ filtered[:, 3 * z - 1])
    smoothed_gap = np.linalg.solve(vectors_s, after - basis_s @ smoothed[:, z])
    tail = (out * smoothed_gap[None, :]) @ mu_powers
    end_sum = float(np.sum((residual[:, :z] - np.real(tail) * weights) ** 2))
    return start_sum + end_sum - periodic


def frequency_gcv(trial: TrialDesign, spectrum: SegmentSpectrum) -> float:
    """GCV score of ``trial`` on the segment summarised by ``spectrum``.

    The periodic residual from the band-summed periodogram plus :func:`edge_correction`,
    or, for a design whose memory is over 1/``EDGE_RUNS`` of the segment, the segment
    smoothed whole (:func:`segment_residual`).  Infinite for a design whose smoothed
    covariance is not positive (the Lyapunov solve of an extreme trial band is singular
    to rounding), whose influence trace reaches m, or whose modal form is defective.
    """
    if not np.all(np.diag(trial.smoothed) > 0.0):
        return np.inf
    model = trial.model
    m = len(model.channels)
    rows = model.observation[:m]
    noise = np.sqrt(np.diag(model.noise_covariance)[:m])  # scaled noise std of each row
    hat = float(np.sum(np.diag(rows @ trial.smoothed @ rows.T) / noise**2))
    if not np.isfinite(hat) or hat >= m:
        return np.inf
    try:
        eigen = _eigen(trial)
        edges = edge_correction(trial, spectrum, eigen)
        if edges is None:
            residual = segment_residual(trial, spectrum)
        else:
            residual = _periodic_residual(trial, spectrum, noise, eigen) + edges
    except InputError:  # a modal form too ill-conditioned to run: not a usable design
        return np.inf
    if not np.isfinite(residual):
        return np.inf
    return residual / spectrum.segment.size / (1.0 - hat / m) ** 2


def _periodic_residual(
    trial: TrialDesign, spectrum: SegmentSpectrum, noise, eigen: _Eigen | None = None
) -> float:
    """Sum over bands of trace(E S E^H), E = I - T whitened: the periodic residual.

    E S by columns of E (m broadcast products, cheaper than numpy's batched matmul of
    2 x 2 matrices), then the trace as one ``vdot``.
    """
    m = noise.size
    terms = _response_terms(trial, 1.0 / noise, noise, eigen)
    whitened = _response(terms, spectrum.phasor, m)
    error = np.negative(whitened, out=whitened)
    for i in range(m):
        error[:, i, i] += 1.0
    cross = spectrum.cross
    product = error[:, :, :1] * cross[:, None, 0, :]
    for j in range(1, m):
        product += error[:, :, j : j + 1] * cross[:, None, j, :]
    return float(np.real(np.vdot(error.ravel(), product.ravel())))
