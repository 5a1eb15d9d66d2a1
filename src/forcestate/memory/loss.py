"""Loss stiffness against amplitude and frequency: the direct check of rate independence.

The energy a joint dissipates per cycle of amplitude A is E = pi A^2 h with the loss
stiffness h = omega b_eff [N/m] (b_eff the damping of the plane F_T = k x + b x' + c0
over that cycle).  For rate-independent hysteresis (Bouc-Wen, Iwan, plasticity) the
loop is a function of the displacement path only, so h depends on the amplitude but
not on the frequency; a viscous damper adds omega c.  Linear memory dissipates
h = omega b1 + kappa p omega / (omega^2 + p^2), independent of amplitude but not of the
form omega c + H(A).

Each record is split into bands of its displacement envelope with edges common to all
records, and h is estimated in every (record, band) cell with its HAC variance.  Two
chi-square tests follow:

* ``loss_amplitude``: h is the same in every band of a record (summed over records);
  significant when the dissipation depends on amplitude.
* ``rate_independence``: h_ij = omega_i c + H_j (one viscous c, one H per band) by
  weighted least squares; significant when the loss is not rate independent.  Needs
  at least two test frequencies.

Either counts only beyond the equivalence margin as well (given the tests' dynamic
stiffness |K*_i| = |k_eff + i omega b_eff|): the largest |h_ij - mean_i h| (or
model residual) over |K*_i| must exceed it, so estimation error alone is no dependence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from forcestate.forcemap import transmitted_force
from forcestate.memory.stats import DependenceTest, chi2_test, fit_plane

DEFAULT_BANDS = 4
MIN_BAND_SAMPLES = 200


def displacement_envelope(displacement: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Hilbert envelope [m] of the displacement about its mean over the used samples."""
    centred = displacement - np.mean(displacement[used])
    return np.abs(signal.hilbert(centred))


def common_band_edges(envelopes, used_masks, n_bands: int = DEFAULT_BANDS) -> np.ndarray:
    """Band edges [m] shared by all records, geometric from 30 % of the smallest to the largest
    95th percentile of the envelopes (a record leaves the bands it does not reach empty).

    Parameters
    ----------
    envelopes : sequence of ndarray, shape (n_samples_i,)
        Displacement envelopes [m].
    used_masks : sequence of ndarray of bool, shape (n_samples_i,)
    n_bands : int

    Returns
    -------
    edges : ndarray, shape (n_bands + 1,)
    """
    tops = [float(np.percentile(e[u], 95)) for e, u in zip(envelopes, used_masks, strict=True)]
    return np.geomspace(0.3 * min(tops), max(tops), int(n_bands) + 1)


def band_loss_stiffness(
    displacement, velocity, transmitted, used, envelope, edges, frequency_hz: float
) -> tuple:
    """Loss stiffness h = omega b [N/m] and its variance in each amplitude band.

    Parameters
    ----------
    displacement, velocity, transmitted, envelope : ndarray, shape (n_samples,)
        x [m], x' [m/s], F_T [N], displacement envelope [m].
    used : ndarray of bool, shape (n_samples,)
    edges : ndarray, shape (n_bands + 1,)
        Envelope band edges [m].
    frequency_hz : float
        Test frequency [Hz].

    Returns
    -------
    loss, variance : ndarray, shape (n_bands,)
        NaN where a band has fewer than ``MIN_BAND_SAMPLES`` samples.
    """
    omega = 2.0 * np.pi * float(frequency_hz)
    n_bands = len(edges) - 1
    loss, variance = np.full(n_bands, np.nan), np.full(n_bands, np.nan)
    for j in range(n_bands):
        rows = used & (envelope >= edges[j]) & (envelope < edges[j + 1])
        if rows.sum() < MIN_BAND_SAMPLES:
            continue
        x, v = displacement[rows], velocity[rows]
        coef, _, cov, _ = fit_plane(np.column_stack([x, v, np.ones_like(x)]), transmitted[rows])
        loss[j] = omega * coef[1]
        variance[j] = omega**2 * cov[1, 1]
    return loss, variance


@dataclass(frozen=True)
class LossStiffnessCheck:
    """Loss stiffness per (test, amplitude band) and the rate-independence tests.

    Attributes
    ----------
    band_edges : ndarray, shape (n_bands + 1,)
        Envelope band edges [m].
    loss_stiffness : ndarray, shape (n_tests, n_bands)
        h = omega b_eff [N/m] (NaN where a band is too short); E = pi A^2 h per cycle.
    loss_stiffness_stderr : ndarray, shape (n_tests, n_bands)
        Its HAC standard error [N/m].
    amplitude_test : DependenceTest or None
        h equal across the bands of each record.
    rate_test : DependenceTest or None
        h_ij = omega_i c + H_j (None with fewer than two test frequencies).
    viscous_damping : float or None
        The fitted c [N s/m] of the rate-independent model.
    """

    band_edges: np.ndarray
    loss_stiffness: np.ndarray
    loss_stiffness_stderr: np.ndarray
    amplitude_test: DependenceTest | None
    rate_test: DependenceTest | None
    viscous_damping: float | None

    @property
    def rate_independent_hysteresis(self) -> bool:
        """Amplitude-dependent loss that the rate-independent model explains."""
        return bool(
            self.amplitude_test is not None
            and self.amplitude_test.significant
            and self.rate_test is not None
            and not self.rate_test.significant
        )

    def to_dict(self) -> dict:
        def cells(array):
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in array]

        return {
            "band_edges": [float(e) for e in self.band_edges],
            "band_edges_unit": "m",
            "loss_stiffness": cells(self.loss_stiffness),
            "loss_stiffness_stderr": cells(self.loss_stiffness_stderr),
            "loss_stiffness_unit": "N/m",
            "loss_amplitude": None
            if self.amplitude_test is None
            else self.amplitude_test.to_dict(),
            "rate_independence": None if self.rate_test is None else self.rate_test.to_dict(),
            "viscous_damping": self.viscous_damping,
            "rate_independent_hysteresis": self.rate_independent_hysteresis,
        }

    def summary(self) -> str:
        lines = [
            "loss stiffness omega b_eff [N/m] per amplitude band "
            + ", ".join(
                f"[{a:.3g}, {b:.3g}) m"
                for a, b in zip(self.band_edges[:-1], self.band_edges[1:], strict=True)
            )
        ]
        for i, (row, err) in enumerate(
            zip(self.loss_stiffness, self.loss_stiffness_stderr, strict=True)
        ):
            lines.append(
                f"  test {i + 1}: "
                + ", ".join(
                    f"{h:.4g} +- {e:.2g}"
                    if np.isfinite(h) and np.isfinite(e)
                    else f"not estimated (< {MIN_BAND_SAMPLES} samples)"
                    for h, e in zip(row, err, strict=True)
                )
            )
        for test in (self.amplitude_test, self.rate_test):
            if test is not None:
                lines.append(
                    f"{test.name}: chi2 {test.chi2:.4g} on {test.dof} dof, p = {test.p_value:.3g}"
                    + ("" if test.effect is None else f", largest difference {test.effect:.3g}")
                    + (f" ({test.verdict()})" if test.below_margin else "")
                )
        return "\n".join(lines)


def loss_stiffness_check(
    loss,
    variance,
    frequencies_hz,
    significance: float,
    band_edges,
    *,
    stiffness_scale=None,
    margin: float = 0.0,
) -> LossStiffnessCheck:
    """The two chi-square tests on a (test x band) table of loss stiffness.

    Parameters
    ----------
    loss, variance : ndarray, shape (n_tests, n_bands)
        h [N/m] and its variance [N^2/m^2]; NaN cells are left out.
    frequencies_hz : ndarray, shape (n_tests,)
        Test frequencies [Hz].
    significance : float
        Level alpha.
    band_edges : ndarray, shape (n_bands + 1,)
    stiffness_scale : ndarray, shape (n_tests,), optional
        Each test's dynamic stiffness |K*| [N/m]; with it a test is significant only when
        its largest difference relative to |K*| exceeds ``margin``.
    margin : float
        Equivalence margin [-].

    Returns
    -------
    LossStiffnessCheck
    """
    loss = np.asarray(loss, float)
    variance = np.asarray(variance, float)
    omegas = 2.0 * np.pi * np.asarray(frequencies_hz, float)
    ok = np.isfinite(loss) & np.isfinite(variance) & (variance > 0)
    scale = None if stiffness_scale is None else np.asarray(stiffness_scale, float)
    # within each record: h equal across bands
    chi2_amp, dof_amp, effect_amp = 0.0, 0, 0.0
    for i in range(loss.shape[0]):
        h, w = loss[i, ok[i]], 1.0 / variance[i, ok[i]]
        if h.size >= 2:
            mean = np.sum(w * h) / np.sum(w)
            chi2_amp += float(np.sum(w * (h - mean) ** 2))
            dof_amp += h.size - 1
            if scale is not None:
                effect_amp = max(effect_amp, float(np.max(np.abs(h - mean)) / scale[i]))
    amp_test = (
        chi2_test(
            "loss_amplitude",
            chi2_amp,
            dof_amp,
            significance,
            None if scale is None else effect_amp,
            margin,
        )
        if dof_amp
        else None
    )
    # across records: h_ij = omega_i c + H_j
    rate_test, viscous = None, None
    rows, cols = np.nonzero(ok)
    bands = np.unique(cols)
    n_params = 1 + bands.size
    distinct = np.unique(np.round(np.log(omegas[np.unique(rows)]), 3)).size
    if distinct >= 2 and rows.size > n_params:
        design = np.zeros((rows.size, n_params))
        design[:, 0] = omegas[rows]
        design[np.arange(rows.size), 1 + np.searchsorted(bands, cols)] = 1.0
        sqrt_w = 1.0 / np.sqrt(variance[rows, cols])
        matrix = design * sqrt_w[:, None]
        rhs = loss[rows, cols] * sqrt_w
        coef = np.linalg.lstsq(matrix, rhs, rcond=None)[0]
        residual = rhs - matrix @ coef
        effect = None
        if scale is not None:
            effect = float(np.max(np.abs(residual / sqrt_w) / scale[rows]))
        rate_test = chi2_test(
            "rate_independence",
            float(residual @ residual),
            rows.size - n_params,
            significance,
            effect,
            margin,
        )
        viscous = float(coef[0])
    return LossStiffnessCheck(
        np.asarray(band_edges, float),
        loss,
        np.sqrt(variance),
        amp_test,
        rate_test,
        viscous,
    )


def loss_check_over_tests(
    prepared, masses, frequencies, significance, *, stiffness_scale=None, margin: float = 0.0
) -> LossStiffnessCheck:
    """Loss stiffness per (test, common amplitude band) of F - M x'' and its tests (with the
    tests' dynamic stiffness |K*| [N/m] and the equivalence margin, see
    :func:`loss_stiffness_check`)."""
    envelopes = [displacement_envelope(p.displacement, p.used) for p in prepared]
    edges = common_band_edges(envelopes, [p.used for p in prepared])
    losses, variances = [], []
    for prep, m, env, f in zip(prepared, masses, envelopes, frequencies, strict=True):
        target = transmitted_force(prep.recording.force, prep.acceleration, m)
        h, var = band_loss_stiffness(
            prep.displacement, prep.velocity, target, prep.used, env, edges, f
        )
        losses.append(h)
        variances.append(var)
    return loss_stiffness_check(
        losses,
        variances,
        frequencies,
        significance,
        edges,
        stiffness_scale=stiffness_scale,
        margin=margin,
    )
