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
One M over all tests, each with its own plane and Coulomb level F_i sign(x')
(``fit_joint_mass``; without it a noise-free Coulomb joint's 0.9 kg came out 0.43 kg), on
identify's samples for a friction fit (none near zero velocity) of the smoother's states
(unless an estimator is named), force and columns low-passed alike at 10 x the test band
with the left-out samples zeroed first (``fit.problem.masked_band``).  With the observer's
states the mass came out 5-8 % low (0.905 +- 0.017 kg against 1 kg): at a single test
frequency x and x'' are nearly collinear, so the observer's in-band state errors (about 1 %
of x'' and 0.2 % of x at 0.4 % sensor noise, errors in variables) pull M down; the
smoother's errors are a few times smaller (mean 0.993 kg, spread 0.006 kg over ten seeds).
The planes are those of F - M x'' on the analysis states; the mass's uncertainty moves every
k_eff by about -omega^2 dM at once: added to each test's covariance, it correlates them.

Practical significance (``margin``, default 0.01): every test above counts only when its
chi^2 is significant and the difference it measures is larger than the equivalence
margin, relative to the joint's force: for the planes (frequency test, the linear memory
model's planes) the largest |dk_eff + i omega db_eff| / |k_eff + i omega b_eff| over the
tests; for the amplitude test the RMS force the two halves' maps differ by over the RMS
F_T; for the loss stiffness the largest |h - mean h| (or model residual) over |K*|.  On a
clean record the HAC errors are nearly zero, and the estimator's systematic error alone
(noise-free spring-damper at 0.2, 2, 20 Hz: chi^2 1.1e5 on 4 dof with relative
differences 1.4e-7) would otherwise be called memory.  Memory that changes the dynamic
stiffness by less than the margin is reported as ``"none"``; 0 restores the chi-square
tests alone.  Each test's JSON records its ``relative_difference``, ``margin`` and
``statistically_significant``.

Decision (``significance`` alpha, default 0.01): no significant frequency or
amplitude dependence -> ``"none"``; an amplitude-dependent, rate-independent loss
stiffness (:mod:`forcestate.memory.loss`) -> ``"hysteretic"``; frequency dependence
explained by the linear memory model -> ``"linear"``; amplitude dependence that neither
explains -> ``"undetermined"``, with a warning saying why (the loss stiffness does not
change with amplitude, its rate independence needs two test frequencies, or it is
rejected): a nonlinearity the amplitude terms lack changes the map with amplitude as
well; frequency dependence without amplitude dependence -> ``"linear"`` (with a warning
when the one-state model does not explain it).  One record cannot show frequency
dependence: ``"none"`` then comes with that warning.

The states come from the smoother by default (``identify``'s default): the paper's
observer biases the damping (noise-free 3.98 of 5 N s/m at 0.2 Hz, -33.7 +- 1.9 at 0.4 %
noise), it stays available as ``estimator="observer"``.

The result's ``options`` record what the analysis used (the mass or its fit, the
estimator asked for, the level, the margin, the amplitude terms, the loss bands); each test records
its estimator, the estimator's options and its ``estimation`` block as ``identify``'s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import block_diag

from forcestate.errors import InputError
from forcestate.estimation import ESTIMATORS, estimate_states
from forcestate.estimation.result import estimation_document
from forcestate.forcemap import transmitted_force
from forcestate.memory.linear import (
    JointMass,
    LinearMemoryModel,
    fit_joint_mass,
    fit_linear_memory,
    mass_fit_samples,
    mass_sensitivity,
    model_planes,
)
from forcestate.memory.loss import (
    DEFAULT_BANDS,
    MIN_BAND_SAMPLES,
    LossStiffnessCheck,
    loss_check_over_tests,
)
from forcestate.memory.results import MemoryAnalysis, TestAnalysis
from forcestate.memory.stats import (
    ACF_THRESHOLD,
    DependenceTest,
    amplitude_chi2,
    chi2_test,
    dynamic_stiffness,
    fit_plane,
    forcing_frequency,
    homogeneity_chi2,
    homogeneity_chi2_joint,
    relative_plane_difference,
)
from forcestate.progress import progress
from forcestate.recording import Recording
from forcestate.terms import parse_terms

__all__ = [
    "DEFAULT_AMPLITUDE_TERMS",
    "DEFAULT_MARGIN",
    "DEFAULT_SIGNIFICANCE",
    "KINDS",
    "MemoryAnalysis",
    "TestAnalysis",
    "analyse_memory",
    "analyse_test",
]

DEFAULT_SIGNIFICANCE = 0.01
DEFAULT_MARGIN = 0.01
DEFAULT_AMPLITUDE_TERMS = ("preload", "k1", "b1", "k2", "k3", "b3")
KINDS = ("none", "linear", "hysteretic", "undetermined")


@dataclass(frozen=True)
class _Prepared:
    """A record's estimated states, valid samples and the mass fit's (internal)."""

    recording: Recording
    displacement: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    used: np.ndarray
    mass_used: np.ndarray
    estimator: str
    estimator_options: dict[str, float]
    estimation: dict[str, object]


def _default_estimator(recording: Recording, fit_mass: bool = False) -> str:
    """The smoother (``identify``'s default; see the module notes), else the observer; the
    same for the mass fit (``fit_mass``): the observer's errors bias a fitted mass 5-8 % low."""
    del fit_mass
    if "smoother" in ESTIMATORS:
        return "smoother"
    if recording.acceleration is not None and recording.displacement is not None:
        return "observer"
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
    if used.sum() < 32:
        raise InputError(
            "fewer than 32 samples after the estimator transient", source=recording.source
        )
    return _Prepared(
        recording,
        states.displacement,
        states.velocity,
        states.acceleration,
        used,
        mass_fit_samples(states),
        name,
        options,
        estimation_document(states),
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
        State estimator; by default the smoother (as ``identify``'s).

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
        estimator_options=dict(prepared.estimator_options),
        estimation=prepared.estimation,
    )


def analyse_memory(
    recordings,
    *,
    mass: float | None = None,
    estimator: str | None = None,
    significance: float = DEFAULT_SIGNIFICANCE,
    amplitude_terms=DEFAULT_AMPLITUDE_TERMS,
    margin: float = DEFAULT_MARGIN,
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
        State estimator for every record (default: the smoother, as ``identify``'s;
        ``"observer"`` is the paper's filter, which biases the damping).
    significance : float
        Level alpha of every test (0 < alpha < 1).
    amplitude_terms : str or sequence of str
        Memoryless terms compared between amplitude halves.
    margin : float
        Equivalence margin [-] (0 <= margin < 1): a difference is a dependence only when
        it is statistically significant and larger than this fraction of the joint's
        dynamic stiffness |k_eff + i omega b_eff| (of the RMS transmitted force for the
        amplitude test); see the module notes.  0 judges on the chi-square tests alone.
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
    if not 0.0 <= margin < 1.0:
        raise InputError(f"margin must be in [0, 1), got {margin}")
    terms = parse_terms(amplitude_terms)
    jobs = [(rec, estimator, forcing_frequency(rec.force, rec.sample_rate)) for rec in recordings]
    prepared = _prepare_all(jobs, parallel, quiet)
    warnings = []
    joint = None
    options = _options(mass, estimator, significance, margin, terms)
    if mass is None:
        joint, mass_warnings, mass_estimators = _joint_mass(jobs, prepared, estimator, parallel)
        warnings += mass_warnings
        joint_mass = joint.mass
        options["mass_estimators"] = mass_estimators
    else:
        joint_mass = float(mass)
    tests = [
        analyse_test(rec, mass=joint_mass, prepared=prep)
        for rec, prep in zip(recordings, prepared, strict=True)
    ]
    plane_covariance = None
    if joint is not None:
        tests, plane_covariance = _with_mass_uncertainty(tests, prepared, joint)
    used_masses = [joint_mass] * len(tests)
    freq_test = None
    if len(tests) > 1:
        freq_test, spread_warnings = _frequency_test(tests, plane_covariance, significance, margin)
        warnings += spread_warnings
    amp_test = _amplitude_test(prepared, used_masses, terms, significance, margin)
    model, model_test = None, None
    if freq_test is not None and freq_test.significant and len(tests) >= 3:
        model, model_test = _linear_memory(prepared, used_masses, tests, significance, margin)
    elif freq_test is not None and freq_test.significant:
        warnings.append("frequency dependence found; a linear memory fit needs at least 3 tests")
    loss = _loss_check(prepared, used_masses, tests, significance, margin)
    kind, decision_warnings = _decision(freq_test, amp_test, model_test, loss, terms)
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
        warnings=tuple(warnings + decision_warnings),
        options=options,
    )


# ----------------------------------------------------------------------------- its steps
def _options(mass, estimator, significance: float, margin: float, terms) -> dict:
    """What the analysis uses, for the result's ``options``."""
    return {
        "mass": None if mass is None else float(mass),
        "fit_mass": mass is None,
        "estimator": estimator,  # None: the default of each record (its tests' "estimator")
        "significance": float(significance),
        "margin": float(margin),  # relative equivalence margin of every test
        "amplitude_terms": list(terms),
        "loss_bands": DEFAULT_BANDS,
        "loss_min_band_samples": MIN_BAND_SAMPLES,
        "covariance": "hac",  # Newey-West, Bartlett; bandwidth from the residual's ACF
        "hac_acf_threshold": ACF_THRESHOLD,
    }


def _loss_check(
    prepared: list[_Prepared],
    masses: list[float],
    tests: list[TestAnalysis],
    significance: float,
    margin: float,
) -> LossStiffnessCheck:
    """The loss stiffness check, its differences judged against each test's |K*|."""
    frequencies = [t.frequency_hz for t in tests]
    scale = dynamic_stiffness([t.k_eff for t in tests], [t.b_eff for t in tests], frequencies)
    return loss_check_over_tests(
        prepared, masses, frequencies, significance, stiffness_scale=scale, margin=margin
    )


def _joint_mass(
    jobs: list[tuple], prepared: list[_Prepared], estimator: str | None, parallel: bool
) -> tuple[JointMass, list[str], list[str]]:
    """One mass fitted over all tests (each on its mass-fit estimator's states), warnings,
    and the estimator of each test's mass-fit states."""
    mass_prepared = list(prepared)
    if estimator is None:  # the mass fit's own estimator where it differs
        redo = [
            i
            for i, (job, prep) in enumerate(zip(jobs, prepared, strict=True))
            if prep.estimator != _default_estimator(job[0], fit_mass=True)
        ]
        again = _prepare_all([(jobs[i][0], None, jobs[i][2], True) for i in redo], parallel)
        for i, prep in zip(redo, again, strict=True):
            mass_prepared[i] = prep
    joint = fit_joint_mass(mass_prepared)
    warnings = []
    if max(joint.inertia_ratio) < 0.02:
        warnings.append(
            f"inertia is at most {max(joint.inertia_ratio):.2%} of the applied force in "
            f"every test: the fitted mass {joint.mass:.4g} +- {joint.stderr:.2g} kg is "
            "poorly determined; give --mass if it is known"
        )
    if not joint.mass > 0:
        raise InputError(
            f"the jointly fitted mass is {joint.mass:.4g} kg; give the mass with --mass"
        )
    return joint, warnings, [prep.estimator for prep in mass_prepared]


def _with_mass_uncertainty(
    tests: list[TestAnalysis], prepared: list[_Prepared], joint: JointMass
) -> tuple[list[TestAnalysis], np.ndarray]:
    """The tests' plane errors with the fitted mass's uncertainty, and their joint covariance.

    The mass uncertainty moves every plane at once (k_eff by about -omega^2 dM): it enters
    each test's errors and correlates the tests.
    """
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
    return tests, plane_covariance


def _frequency_test(
    tests: list[TestAnalysis],
    plane_covariance: np.ndarray | None,
    significance: float,
    margin: float,
) -> tuple[DependenceTest, list[str]]:
    """Equality of (k_eff, b_eff) across the tests, and a warning on a narrow frequency span."""
    planes = [[t.k_eff, t.b_eff] for t in tests]
    if plane_covariance is None:
        chi2, dof, mean = homogeneity_chi2(planes, [t.covariance for t in tests])
    else:
        chi2, dof, mean = homogeneity_chi2_joint(planes, plane_covariance)
    effect = relative_plane_difference(planes, mean, [t.frequency_hz for t in tests])
    test = chi2_test("frequency", chi2, dof, significance, effect, margin)
    spread = max(t.frequency_hz for t in tests) / min(t.frequency_hz for t in tests)
    warnings = []
    if spread < 1.5:
        warnings.append(
            f"the test frequencies span only a factor {spread:.2g}; memory needs "
            "tests at clearly different frequencies"
        )
    return test, warnings


def _amplitude_test(
    prepared: list[_Prepared],
    masses: list[float],
    terms: tuple[str, ...],
    significance: float,
    margin: float,
) -> DependenceTest:
    """The memoryless map of the low- against the high-amplitude half, chi^2 over tests
    (its size: the largest RMS force difference of the two maps over the RMS F_T)."""
    chi2_amp, dof_amp, effect = 0.0, 0, 0.0
    for prep, m in zip(prepared, masses, strict=True):
        c, d, e = amplitude_chi2(prep, m, terms, with_effect=True)
        chi2_amp += c
        dof_amp += d
        effect = max(effect, e)
    return chi2_test("amplitude", chi2_amp, dof_amp, significance, effect, margin)


def _linear_memory(
    prepared: list[_Prepared],
    masses: list[float],
    tests: list[TestAnalysis],
    significance: float,
    margin: float,
) -> tuple[LinearMemoryModel, DependenceTest]:
    """The joint linear memory fit and its test against the measured planes."""
    # planes of the measured F_T with the joint mass, for a consistent comparison
    plane_rms, measured, covariances = [], [], []
    for prep, m in zip(prepared, masses, strict=True):
        u = prep.used
        x, v = prep.displacement[u], prep.velocity[u]
        target = transmitted_force(prep.recording.force, prep.acceleration, m)[u]
        coef, residual, cov, _ = fit_plane(np.column_stack([x, v, np.ones_like(x)]), target)
        plane_rms.append(float(np.sqrt(np.mean(residual**2))))
        measured.append(coef[:2])
        covariances.append(cov[:2, :2])
    model, coef = fit_linear_memory(prepared, masses, plane_rms, [t.frequency_hz for t in tests])
    predicted = model_planes(prepared, masses, model, coef)
    chi2 = sum(
        float((mp - pp) @ np.linalg.pinv(c) @ (mp - pp))
        for mp, pp, c in zip(measured, predicted, covariances, strict=True)
    )
    effect = relative_plane_difference(measured, predicted, [t.frequency_hz for t in tests])
    return model, chi2_test(
        "linear_memory_fit", chi2, 2 * len(tests) - 4, significance, effect, margin
    )


def _loss_verdict(loss: LossStiffnessCheck) -> str:
    """Why the loss stiffness check does not show rate-independent hysteresis, a phrase."""
    if loss.amplitude_test is None:
        return "the loss stiffness could not be compared between amplitude bands"
    if not loss.amplitude_test.significant:
        return (
            "the loss stiffness omega b_eff does not change with amplitude "
            f"(p = {loss.amplitude_test.p_value:.3g}"
            + (
                f", within the {loss.amplitude_test.margin:.3g} margin"
                if loss.amplitude_test.below_margin
                else ""
            )
            + ")"
        )
    if loss.rate_test is None:
        return (
            "whether the loss stiffness is rate independent (hysteresis) needs tests at "
            "two or more frequencies"
        )
    return (
        "the loss stiffness rejects the rate-independent form omega c + H(amplitude) "
        f"(p = {loss.rate_test.p_value:.3g})"
    )


def _decision(
    freq_test: DependenceTest | None,
    amp_test: DependenceTest,
    model_test: DependenceTest | None,
    loss: LossStiffnessCheck,
    amplitude_terms=DEFAULT_AMPLITUDE_TERMS,
) -> tuple[str, list[str]]:
    """The kind of dependence (:data:`KINDS`) and the caveats of the call, never at odds
    with it: ``hysteretic`` only when the loss stiffness check shows it."""
    freq_dep = freq_test is not None and freq_test.significant
    linear_ok = freq_dep and model_test is not None and not model_test.significant
    if not freq_dep and not amp_test.significant:
        if freq_test is None:  # one record: the frequency test cannot run
            return "none", [
                "a single record tests amplitude dependence only: 'none' does not rule "
                "out linear memory, which changes the effective stiffness and damping "
                "with frequency (give tests at several frequencies)"
            ]
        return "none", []
    if loss.rate_independent_hysteresis:
        return "hysteretic", []
    if linear_ok:
        return "linear", []
    if amp_test.significant:
        unexplained = (
            "; no linear memory state explains the frequency dependence either" if freq_dep else ""
        )
        return "undetermined", [
            f"the map depends on amplitude, but {_loss_verdict(loss)}{unexplained}: the "
            "kind is undetermined, not shown to be hysteresis (a nonlinearity the "
            f"amplitude terms {', '.join(amplitude_terms)} lack changes the map with "
            "amplitude as well)"
        ]
    if model_test is None:  # fewer than 3 tests: the warning of the missing fit is given
        return "linear", []
    return "linear", [
        "frequency dependence is not fully explained by one linear memory state "
        f"(the model's planes against the measured ones: p = {model_test.p_value:.3g})"
    ]
