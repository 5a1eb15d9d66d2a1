"""True memory: multi-test frequency and amplitude analysis (Eqs. 4-6 of the paper).

A memoryless joint gives the same force-state map at every test frequency; a
joint with linear memory (F_T = k1 x + b1 x' + kappa q, q' + p q = x') gives, at
each frequency omega, a plane with the effective stiffness and damping

    k_eff = k1 + kappa omega^2 / (omega^2 + p^2),   b_eff = b1 + kappa p / (omega^2 + p^2),

and the augmented map (x, x', q) is frequency independent again.  Rate-independent
hysteresis (Bouc-Wen, Iwan, plasticity) changes the map with amplitude, not with
frequency.

Per test record
---------------
* ``frequency_hz``: the peak of the Hann-windowed force spectrum, refined by
  parabolic interpolation of the log magnitude.
* ``amplitude``: half the peak-to-peak displacement over the used samples [m].
* ``k_eff``, ``b_eff``: the plane F_T = k_eff x + b_eff x' + c0 (with the mass as a
  fourth column of the estimated acceleration when it is fitted).  Their standard
  errors use a heteroscedasticity-and-autocorrelation-consistent (Newey-West,
  Bartlett) covariance: the estimated states are filtered, so the residual is
  correlated over many samples and the ordinary least-squares errors would be
  too small.  The bandwidth is twice the lag at which the residual's
  autocorrelation first falls below 0.05.

Tests
-----
* Frequency (across tests): chi^2 = sum_i (theta_i - theta_bar)' C_i^-1 (theta_i - theta_bar)
  over theta = (k_eff, b_eff), with the precision-weighted mean theta_bar and
  2 (n_tests - 1) degrees of freedom (with a fitted mass, the generalised form over
  the tests' joint covariance).
* Amplitude (within each test): the record's used samples are split at the median
  of the displacement envelope (Hilbert transform) and the coefficients of a
  memoryless map (``amplitude_terms``, by default preload, k1, b1, k2, k3, b3, so a
  polynomial spring or damper is not mistaken for memory) are compared between the
  low- and high-amplitude halves; chi^2 summed over tests.
* Linear memory model: fitted jointly over all tests (k1, b1, kappa and a
  per-test offset linear, p by separable least squares on log p), each test
  weighted by the inverse residual variance of its own plane; the memory state is
  computed from each record's estimated velocity.  Its adequacy: the planes the
  model predicts on each record against the measured planes, chi^2 with
  2 n_tests - 4 degrees of freedom, and the per-test residual ratio
  (joint-model RMS residual / the test's own plane RMS residual, ~1 when the
  augmented map is frequency independent).

Fitted mass (no ``mass`` given)
-------------------------------
One M over all tests with each test's own plane (``fit_joint_mass``), on the
smoother's states (unless an estimator is named) with the force and every column
low-passed alike at 10 x the test band.  With the observer's states the mass came
out 5-8 % low (0.905 +- 0.017 kg against 1 kg): at a single test frequency x and
x'' are nearly collinear, so the observer's in-band state errors (about 1 % of x''
and 0.2 % of x at 0.4 % sensor noise, errors in variables) pull M down; the
smoother's errors are a few times smaller (mean 0.993 kg, spread 0.006 kg over ten
seeds).  The planes are those of F - M x'' on the analysis states; the mass's
uncertainty moves every k_eff by about -omega^2 dM at once, so it is added to each
test's covariance and correlates the tests in the frequency test.

Decision (``significance`` alpha, default 0.01): no significant frequency or
amplitude dependence -> ``"none"``; frequency dependence explained by the linear
memory model -> ``"linear"``; otherwise amplitude dependence -> ``"hysteretic"``;
unexplained frequency dependence without amplitude dependence -> ``"linear"``
with a warning.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import block_diag

from forcestate.errors import InputError
from forcestate.estimation import ESTIMATORS, estimate_states
from forcestate.forcemap import transmitted_force
from forcestate.memory.linear import (
    JointMass,
    LinearMemoryModel,
    fit_joint_mass,
    fit_linear_memory,
    mass_sensitivity,
    model_planes,
)
from forcestate.memory.loss import LossStiffnessCheck, loss_check_over_tests
from forcestate.memory.report import memory_figure, memory_report_html
from forcestate.memory.stats import (
    ACF_THRESHOLD,
    DependenceTest,
    amplitude_bands,
    amplitude_chi2,
    chi2_test,
    fit_plane,
    forcing_frequency,
    hac_covariance,
    homogeneity_chi2,
    homogeneity_chi2_joint,
)
from forcestate.progress import progress
from forcestate.recording import Recording
from forcestate.terms import parse_terms

__all__ = [
    "ACF_THRESHOLD",
    "DependenceTest",
    "LinearMemoryModel",
    "MemoryAnalysis",
    "TestAnalysis",
    "amplitude_bands",
    "analyse_memory",
    "analyse_test",
    "forcing_frequency",
    "hac_covariance",
    "homogeneity_chi2",
    "memory_figure",
    "memory_report_html",
]

DEFAULT_SIGNIFICANCE = 0.01
DEFAULT_AMPLITUDE_TERMS = ("preload", "k1", "b1", "k2", "k3", "b3")
KINDS = ("none", "linear", "hysteretic")


@dataclass(frozen=True)
class TestAnalysis:
    """The effective plane of one test record.

    Attributes
    ----------
    file : str
        Source of the record.
    frequency_hz : float
        Forcing frequency [Hz].
    amplitude : float
        Displacement amplitude, half the peak-to-peak over the used samples [m].
    k_eff, b_eff : float
        Effective stiffness [N/m] and damping [N s/m] of the plane.
    k_eff_stderr, b_eff_stderr : float
        Their HAC standard errors.
    covariance : ndarray, shape (2, 2)
        HAC covariance of (k_eff, b_eff).
    mass : float
        Mass used [kg] (given or fitted on this record).
    mass_stderr : float or None
        Standard error of a fitted mass [kg].
    offset : float
        Constant term of the plane [N].
    rms_residual : float
        RMS residual of the plane [N].
    hac_lags : int
        Bandwidth of the HAC covariance [samples].
    n_used : int
        Samples in the fit.
    estimator : str
        State estimator used.
    """

    file: str
    frequency_hz: float
    amplitude: float
    k_eff: float
    b_eff: float
    k_eff_stderr: float
    b_eff_stderr: float
    covariance: np.ndarray
    mass: float
    mass_stderr: float | None
    offset: float
    rms_residual: float
    hac_lags: int
    n_used: int
    estimator: str

    def to_dict(self) -> dict:
        return {
            "file": self.file,
            "frequency_hz": self.frequency_hz,
            "amplitude": self.amplitude,
            "amplitude_unit": "m",
            "k_eff": self.k_eff,
            "b_eff": self.b_eff,
            "k_eff_stderr": self.k_eff_stderr,
            "b_eff_stderr": self.b_eff_stderr,
            "k_eff_unit": "N/m",
            "b_eff_unit": "N s/m",
            "mass": self.mass,
            "mass_stderr": self.mass_stderr,
            "offset": self.offset,
            "rms_residual": self.rms_residual,
            "hac_lags": self.hac_lags,
            "n_used": self.n_used,
            "estimator": self.estimator,
        }


@dataclass(frozen=True)
class _Prepared:
    """A record's estimated states and used samples (internal)."""

    recording: Recording
    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    used: np.ndarray
    estimator: str


def _default_estimator(recording: Recording, fit_mass: bool = False) -> str:
    if fit_mass and "smoother" in ESTIMATORS:
        # the observer's in-band state errors (about 1 % in x'' and 0.2 % in x at
        # 0.4 % sensor noise) act as errors in variables on the nearly collinear
        # columns x and x'' and bias a fitted mass low by 5-8 %; the smoother's are
        # a few times smaller
        return "smoother"
    if recording.acceleration is not None and recording.displacement is not None:
        return "observer"
    if "smoother" in ESTIMATORS:
        return "smoother"
    present = ", ".join(role.value for role in recording.motion_roles)
    raise InputError(
        f"needs acceleration and displacement channels (found {present}); "
        "no estimator for partial measurements is available",
        source=recording.source,
    )


def _prepare(
    recording: Recording, estimator: str | None, test_frequency: float, fit_mass: bool = False
) -> _Prepared:
    name = estimator or _default_estimator(recording, fit_mass)
    options = {"test_frequency": test_frequency} if name == "observer" else {}
    states = estimate_states(recording, name, **options)
    used = states.valid_mask()
    if states.estimator == "smoother" and states.settle_samples:
        used[-states.settle_samples :] = False
    if used.sum() < 32:
        raise InputError(
            "fewer than 32 samples after the estimator transient", source=recording.source
        )
    return _Prepared(
        recording, states.displacement, states.velocity, states.acceleration, used, name
    )


def _prepare_all(jobs, parallel: bool, quiet: bool = True) -> list:
    """_prepare(*job) of every job: one Dask task each, or in turn with a progress bar."""
    if parallel:
        from forcestate.stream.distributed import map_tasks

        return map_tasks(_prepare, jobs)
    return [
        _prepare(*job) for job in progress(jobs, desc="estimating states", unit="test", quiet=quiet)
    ]


def analyse_test(
    recording: Recording,
    *,
    mass: float | None = None,
    estimator: str | None = None,
    prepared: _Prepared | None = None,
) -> TestAnalysis:
    """Forcing frequency, amplitude and effective plane of one test record.

    Parameters
    ----------
    recording : Recording
        Force plus motion channels.
    mass : float, optional
        Mass M [kg]; None fits it as a coefficient of the estimated acceleration.
    estimator : str, optional
        State estimator; by default the observer when acceleration and displacement
        are measured, else the smoother.

    Returns
    -------
    TestAnalysis
    """
    frequency = forcing_frequency(recording.force, recording.sample_rate)
    if prepared is None:
        prepared = _prepare(recording, estimator, frequency)
    u = prepared.used
    x, v, a = prepared.displacement[u], prepared.velocity[u], prepared.acceleration[u]
    force = recording.force[u]
    ones = np.ones_like(x)
    if mass is None:
        coef, residual, cov, lags = fit_plane(np.column_stack([x, v, ones, a]), force)
        mass_value, mass_err = float(coef[3]), float(np.sqrt(cov[3, 3]))
    else:
        mass_value = float(mass)
        if not np.isfinite(mass_value) or mass_value < 0:
            raise InputError(f"mass must be finite and non-negative, got {mass}")
        target = transmitted_force(force, a, mass_value)
        coef, residual, cov, lags = fit_plane(np.column_stack([x, v, ones]), target)
        mass_err = None
    return TestAnalysis(
        file=recording.source,
        frequency_hz=frequency,
        amplitude=float(0.5 * (x.max() - x.min())),
        k_eff=float(coef[0]),
        b_eff=float(coef[1]),
        k_eff_stderr=float(np.sqrt(cov[0, 0])),
        b_eff_stderr=float(np.sqrt(cov[1, 1])),
        covariance=cov[:2, :2].copy(),
        mass=mass_value,
        mass_stderr=mass_err,
        offset=float(coef[2]),
        rms_residual=float(np.sqrt(np.mean(residual**2))),
        hac_lags=int(lags),
        n_used=int(u.sum()),
        estimator=prepared.estimator,
    )


# ----------------------------------------------------------------------------- the analysis
@dataclass(frozen=True)
class MemoryAnalysis:
    """Frequency and amplitude analysis of several test records.

    Attributes
    ----------
    memory_detected : bool
        Whether the map depends on frequency or amplitude beyond the uncertainties.
    kind : str
        ``"none"``, ``"linear"`` or ``"hysteretic"``.
    tests : tuple of TestAnalysis
        Per-record effective planes, in input order.
    frequency_test : DependenceTest or None
        Equality of (k_eff, b_eff) across tests (None for a single test).
    amplitude_test : DependenceTest
        Equality of the memoryless map between low- and high-amplitude halves.
    linear_memory : LinearMemoryModel or None
        The joint fit (when frequency dependence was found).
    linear_memory_test : DependenceTest or None
        The model's predicted planes against the measured ones.
    significance : float
        Level alpha of the tests.
    loss_stiffness : LossStiffnessCheck or None
        Loss stiffness omega b_eff per (test, amplitude band) and the rate-independence
        tests that tell hysteresis from linear memory.
    joint_mass : JointMass or None
        The mass fitted jointly over all tests (when it was not given).
    warnings : tuple of str
        Anything the user should know.
    """

    memory_detected: bool
    kind: str
    tests: tuple
    frequency_test: DependenceTest | None
    amplitude_test: DependenceTest
    linear_memory: LinearMemoryModel | None
    linear_memory_test: DependenceTest | None
    significance: float
    loss_stiffness: LossStiffnessCheck | None = None
    joint_mass: JointMass | None = None
    warnings: tuple = ()

    def to_dict(self) -> dict:
        out = {
            "memory_detected": self.memory_detected,
            "kind": self.kind,
            "tests": [t.to_dict() for t in self.tests],
            "statistics": {
                "significance": self.significance,
                "frequency": None if self.frequency_test is None else self.frequency_test.to_dict(),
                "amplitude": self.amplitude_test.to_dict(),
                "linear_memory_fit": None
                if self.linear_memory_test is None
                else self.linear_memory_test.to_dict(),
            },
            "loss_stiffness": None
            if self.loss_stiffness is None
            else self.loss_stiffness.to_dict(),
            "joint_mass": None if self.joint_mass is None else self.joint_mass.to_dict(),
            "warnings": list(self.warnings),
        }
        if self.memory_detected and self.kind == "linear" and self.linear_memory is not None:
            out["memory_model"] = self.linear_memory.to_dict()
        return out

    def summary(self) -> str:
        lines = [
            f"{'file':<28} {'f [Hz]':>9} {'ampl [m]':>10} {'k_eff [N/m]':>13} {'+-':>9} "
            f"{'b_eff [N s/m]':>13} {'+-':>9}"
        ]
        for t in self.tests:
            name = t.file if len(t.file) <= 28 else "..." + t.file[-25:]
            lines.append(
                f"{name:<28} {t.frequency_hz:9.4g} {t.amplitude:10.3e} {t.k_eff:13.6g} "
                f"{t.k_eff_stderr:9.2g} {t.b_eff:13.6g} {t.b_eff_stderr:9.2g}"
            )
        lines.append("")
        for test in (self.frequency_test, self.amplitude_test, self.linear_memory_test):
            if test is not None:
                lines.append(
                    f"{test.name} dependence: chi2 {test.chi2:.4g} on {test.dof} dof, "
                    f"p = {test.p_value:.3g} "
                    f"({'significant' if test.significant else 'not significant'})"
                    if test.name != "linear_memory_fit"
                    else f"linear memory model vs planes: chi2 {test.chi2:.4g} on {test.dof} dof, "
                    f"p = {test.p_value:.3g}"
                )
        if self.loss_stiffness is not None:
            lines.append(self.loss_stiffness.summary())
        if self.joint_mass is not None:
            j = self.joint_mass
            lines.append(
                f"mass fitted jointly over all tests: {j.mass:.6g} +- {j.stderr:.2g} kg "
                "(inertia/applied force per test: "
                + ", ".join(f"{r:.3g}" for r in j.inertia_ratio)
                + ")"
            )
        lines.append(f"memory: {self.kind}")
        m = self.linear_memory
        if m is not None:
            lines.append(
                f"joint linear memory fit: k1 {m.k1:.6g} +- {m.stderr['k1']:.2g} N/m, "
                f"b1 {m.b1:.6g} +- {m.stderr['b1']:.2g} N s/m, kappa {m.kappa:.6g} +- "
                f"{m.stderr['kappa']:.2g} N/m, p {m.p:.6g} +- {m.stderr['p']:.2g} 1/s"
            )
            lines.append(
                "residual per test (joint augmented model / own plane): "
                + ", ".join(f"{r:.3f}" for r in m.residual_ratio)
            )
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def analyse_memory(
    recordings,
    *,
    mass: float | None = None,
    estimator: str | None = None,
    significance: float = DEFAULT_SIGNIFICANCE,
    amplitude_terms=DEFAULT_AMPLITUDE_TERMS,
    quiet: bool = True,
    parallel: bool = False,
) -> MemoryAnalysis:
    """Frequency and amplitude dependence of the force-state map over several tests.

    Parameters
    ----------
    recordings : sequence of Recording
        One record per test (force plus motion channels).
    mass : float, optional
        Mass M [kg]; None fits one mass jointly over all tests (see the module notes)
        and uses it, with its uncertainty, for the memory analysis.
    estimator : str, optional
        State estimator for every record (default: observer with acceleration and
        displacement, else the smoother).
    significance : float
        Level alpha of every test (0 < alpha < 1).
    amplitude_terms : str or sequence of str
        Memoryless terms compared between amplitude halves.
    quiet : bool
        No progress bar (one is shown on a terminal otherwise).
    parallel : bool
        Estimate every record's states in its own ``dask.delayed`` task (on the active
        Dask client, else Dask's threads; see :func:`forcestate.stream.distributed.map_tasks`).

    Returns
    -------
    MemoryAnalysis
    """
    recordings = list(recordings)
    if not recordings:
        raise InputError("give at least one test record")
    if not 0.0 < significance < 1.0:
        raise InputError(f"significance must be in (0, 1), got {significance}")
    terms = parse_terms(amplitude_terms)
    jobs = [(rec, estimator, forcing_frequency(rec.force, rec.sample_rate)) for rec in recordings]
    prepared = _prepare_all(jobs, parallel, quiet)
    warnings = []
    joint = None
    if mass is None:
        mass_prepared = list(prepared)
        if estimator is None:  # the mass fit's own estimator where it differs
            redo = [
                i
                for i, (rec, prep) in enumerate(zip(recordings, prepared, strict=True))
                if prep.estimator != _default_estimator(rec, fit_mass=True)
            ]
            again = _prepare_all([(jobs[i][0], None, jobs[i][2], True) for i in redo], parallel)
            for i, prep in zip(redo, again, strict=True):
                mass_prepared[i] = prep
        joint = fit_joint_mass(mass_prepared)
        joint_mass = joint.mass
        if max(joint.inertia_ratio) < 0.02:
            warnings.append(
                f"inertia is at most {max(joint.inertia_ratio):.2%} of the applied force in "
                f"every test: the fitted mass {joint.mass:.4g} +- {joint.stderr:.2g} kg is "
                "poorly determined; give --mass if it is known"
            )
        if not joint_mass > 0:
            raise InputError(
                f"the jointly fitted mass is {joint_mass:.4g} kg; give the mass with --mass"
            )
    else:
        joint_mass = float(mass)
    tests = [
        analyse_test(rec, mass=joint_mass, prepared=prep)
        for rec, prep in zip(recordings, prepared, strict=True)
    ]
    plane_covariance = None
    if joint is not None:
        # the mass uncertainty moves every plane at once (k_eff by about -omega^2 dM):
        # it enters each test's errors and correlates the tests
        sensitivity = np.concatenate([mass_sensitivity(prep) for prep in prepared])
        plane_covariance = block_diag(*[t.covariance for t in tests]) + joint.stderr**2 * (
            np.outer(sensitivity, sensitivity)
        )
        tests = [
            replace(
                t,
                k_eff_stderr=float(np.sqrt(plane_covariance[2 * i, 2 * i])),
                b_eff_stderr=float(np.sqrt(plane_covariance[2 * i + 1, 2 * i + 1])),
                covariance=plane_covariance[2 * i : 2 * i + 2, 2 * i : 2 * i + 2].copy(),
                mass_stderr=joint.stderr,
            )
            for i, t in enumerate(tests)
        ]
    used_masses = [joint_mass] * len(tests)

    freq_test = None
    if len(tests) > 1:
        planes = [[t.k_eff, t.b_eff] for t in tests]
        if plane_covariance is None:
            chi2, dof, _ = homogeneity_chi2(planes, [t.covariance for t in tests])
        else:
            chi2, dof, _ = homogeneity_chi2_joint(planes, plane_covariance)
        freq_test = chi2_test("frequency", chi2, dof, significance)
        spread = max(t.frequency_hz for t in tests) / min(t.frequency_hz for t in tests)
        if spread < 1.5:
            warnings.append(
                f"the test frequencies span only a factor {spread:.2g}; memory needs "
                "tests at clearly different frequencies"
            )
    chi2_amp, dof_amp = 0.0, 0
    for prep, m in zip(prepared, used_masses, strict=True):
        c, d = amplitude_chi2(prep, m, terms)
        chi2_amp += c
        dof_amp += d
    amp_test = chi2_test("amplitude", chi2_amp, dof_amp, significance)

    model, model_test = None, None
    if freq_test is not None and freq_test.significant and len(tests) >= 3:
        # planes of the measured F_T with the joint mass, for a consistent comparison
        plane_rms, measured, covariances = [], [], []
        for prep, m in zip(prepared, used_masses, strict=True):
            u = prep.used
            x, v = prep.displacement[u], prep.velocity[u]
            target = transmitted_force(prep.recording.force, prep.acceleration, m)[u]
            coef, residual, cov, _ = fit_plane(np.column_stack([x, v, np.ones_like(x)]), target)
            plane_rms.append(float(np.sqrt(np.mean(residual**2))))
            measured.append(coef[:2])
            covariances.append(cov[:2, :2])
        model, coef = fit_linear_memory(
            prepared, used_masses, plane_rms, [t.frequency_hz for t in tests]
        )
        predicted = model_planes(prepared, used_masses, model, coef)
        chi2 = sum(
            float((mp - pp) @ np.linalg.pinv(c) @ (mp - pp))
            for mp, pp, c in zip(measured, predicted, covariances, strict=True)
        )
        model_test = chi2_test("linear_memory_fit", chi2, 2 * len(tests) - 4, significance)
    elif freq_test is not None and freq_test.significant:
        warnings.append("frequency dependence found; a linear memory fit needs at least 3 tests")

    loss = loss_check_over_tests(
        prepared, used_masses, [t.frequency_hz for t in tests], significance
    )
    freq_dep = freq_test is not None and freq_test.significant
    linear_ok = freq_dep and model_test is not None and not model_test.significant
    if not freq_dep and not amp_test.significant:
        kind = "none"
    elif loss.rate_independent_hysteresis:
        kind = "hysteretic"
    elif linear_ok:
        kind = "linear"
    elif amp_test.significant:
        kind = "hysteretic"
        warnings.append(
            "amplitude dependence without a rate-independent loss stiffness (the loss "
            "stiffness check is inconclusive or rejects omega c + H(amplitude))"
        )
    else:
        kind = "linear"
        warnings.append("frequency dependence is not fully explained by one linear memory state")
    return MemoryAnalysis(
        memory_detected=kind != "none",
        kind=kind,
        tests=tuple(tests),
        frequency_test=freq_test,
        amplitude_test=amp_test,
        linear_memory=model,
        linear_memory_test=model_test,
        significance=float(significance),
        loss_stiffness=loss,
        joint_mass=joint,
        warnings=tuple(warnings),
    )
