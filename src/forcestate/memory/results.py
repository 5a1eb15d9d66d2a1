"""The results of the memory analysis: one test's effective plane, the analysis of several."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.memory.linear import JointMass, LinearMemoryModel
from forcestate.memory.loss import LossStiffnessCheck
from forcestate.memory.stats import DependenceTest

__all__ = ["MemoryAnalysis", "TestAnalysis"]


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
    estimator_options : dict
        The options the estimator ran with (the observer's ``test_frequency`` [Hz]).
    estimation : dict or None
        The estimator's ``estimation`` block (noise levels, gains), as ``identify``'s JSON.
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
    estimator_options: dict[str, float] = field(default_factory=dict)
    estimation: dict[str, object] | None = None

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
            "estimator_options": dict(self.estimator_options),
            "estimation": self.estimation,
        }


@dataclass(frozen=True)
class MemoryAnalysis:
    """Frequency and amplitude analysis of several test records.

    Attributes
    ----------
    memory_detected : bool
        Whether the map depends on frequency or amplitude beyond the uncertainties
        (``kind`` says whether memory explains it).
    kind : str
        ``"none"``, ``"linear"``, ``"hysteretic"`` (a rate-independent loss stiffness
        growing with amplitude), or ``"undetermined"`` (a dependence that neither linear
        memory nor rate-independent hysteresis explains; the warnings say why).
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
    options : dict
        What the analysis used: the mass (or ``fit_mass`` and the mass fit's estimators),
        the estimator asked for (None: each record's default), the significance level,
        the amplitude terms, the loss-stiffness bands and the covariance.
    """

    memory_detected: bool
    kind: str
    tests: tuple[TestAnalysis, ...]
    frequency_test: DependenceTest | None
    amplitude_test: DependenceTest
    linear_memory: LinearMemoryModel | None
    linear_memory_test: DependenceTest | None
    significance: float
    loss_stiffness: LossStiffnessCheck | None = None
    joint_mass: JointMass | None = None
    warnings: tuple[str, ...] = ()
    options: dict[str, object] = field(default_factory=dict)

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
            "options": dict(self.options),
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
                size = "" if test.effect is None else f", largest difference {test.effect:.3g}"
                lines.append(
                    f"{test.name} dependence: chi2 {test.chi2:.4g} on {test.dof} dof, "
                    f"p = {test.p_value:.3g}{size} ({test.verdict()})"
                    if test.name != "linear_memory_fit"
                    else f"linear memory model vs planes: chi2 {test.chi2:.4g} on {test.dof} dof, "
                    f"p = {test.p_value:.3g}{size}"
                    + (f" ({test.verdict()})" if test.below_margin else "")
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
        margin = self.options.get("margin")
        within = "" if margin is None else f", differences within {margin:.3g} count as none"
        lines.append(
            f"memory: {self.kind} (chi-square tests at level {self.significance:g}{within})"
        )
        m = self.linear_memory
        if m is not None and self.kind != "linear":
            lines.append(
                f"joint linear memory fit: not a model of this joint (the verdict is "
                f"{self.kind}, not linear; its k1 {m.k1:.4g} N/m, kappa {m.kappa:.4g} N/m, "
                f"p {m.p:.4g} 1/s are not results)"
            )
        elif m is not None:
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
