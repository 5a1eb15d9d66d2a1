"""The paper's simulation study (Table 1), reproduced through the whole pipeline.

Eight cubic-spring joints M x'' + B x' + K x + K_rel K3_base x^3 = F(t) are
simulated under the modulated sinusoid at one sixth of the damped natural
frequency, sampled at 100 times the input frequency and quantised to 1 part in
40,000 of each channel's full scale (no other noise).  Each is identified from
force, acceleration and displacement through the estimation filter; the true
velocity is never used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.progress import progress
from forcestate.simulate import measure, simulate

# Table 1 of Crawley & O'Donnell (1987): K_rel -> (K_meas/K_act, B_meas/B_act, K3_meas/K3_act)
PAPER_TABLE1 = {
    1.00: (1.00067, 1.00906, 0.98529),
    1.25: (1.00017, 0.99438, 0.99174),
    0.87: (1.00052, 1.00292, 0.98135),
    0.00: (1.00026, 1.01867, None),
    5.32: (0.99867, 0.96284, 0.99617),
    1.08: (1.00040, 1.01832, 0.98651),
    1.02: (1.00060, 1.00467, 0.98348),
    0.62: (1.00039, 1.00525, 0.98192),
}
PAPER_AVERAGE = (1.00021, 1.00201, 0.98664)
PAPER_RMS_PERCENT = (0.060, 1.66, 0.512)


@dataclass(frozen=True)
class StudySetup:
    """The base joint of the study (all SI).

    Attributes
    ----------
    mass : float
        M [kg].
    stiffness : float
        K [N/m].
    damping_ratio : float
        B / (2 sqrt(K M)), below 1 % as in the paper.
    cubic_base : float
        Base cubic stiffness K3_base [N/m^3]; K3 = K_rel * K3_base.
    force_amplitude : float
        Peak of the modulated sine [N].
    cycles : int
        Carrier cycles per record.
    resolution : float
        Quantisation step as a fraction of full scale.
    """

    mass: float = 1.0
    stiffness: float = 1.0e5
    damping_ratio: float = 0.005
    cubic_base: float = 2.0e10
    force_amplitude: float = 100.0
    cycles: int = 60
    resolution: float = 1.0 / 40000.0

    @property
    def damping(self) -> float:
        return 2.0 * self.damping_ratio * np.sqrt(self.stiffness * self.mass)

    @property
    def input_frequency(self) -> float:
        """One sixth of the damped natural frequency of the linear system [Hz]."""
        wn = np.sqrt(self.stiffness / self.mass)
        return wn * np.sqrt(1.0 - self.damping_ratio**2) / (2.0 * np.pi) / 6.0

    def to_dict(self) -> dict:
        return {
            "mass": {"value": self.mass, "unit": "kg"},
            "k1": {"value": self.stiffness, "unit": "N/m"},
            "b1": {"value": self.damping, "unit": "N s/m"},
            "damping_ratio": self.damping_ratio,
            "k3_base": {"value": self.cubic_base, "unit": "N/m^3"},
            "input_frequency": {"value": self.input_frequency, "unit": "Hz"},
            "sample_rate": {"value": 100 * self.input_frequency, "unit": "Hz"},
            "force_amplitude": {"value": self.force_amplitude, "unit": "N"},
            "cycles": self.cycles,
            "resolution": self.resolution,
        }


@dataclass(frozen=True)
class StudyRow:
    """One case of Table 1: measured over true ratios (K3 ratio None when K_rel = 0)."""

    k_rel: float
    k_ratio: float
    b_ratio: float
    k3_ratio: float | None
    peak_displacement: float


@dataclass(frozen=True)
class Table1Result:
    """The reproduced Table 1 with its summary statistics."""

    setup: StudySetup
    rows: tuple[StudyRow, ...]
    estimator: str

    def _ratios(self, column: str) -> np.ndarray:
        return np.array([getattr(r, column) for r in self.rows if getattr(r, column) is not None])

    @property
    def average(self) -> tuple:
        return tuple(float(np.mean(self._ratios(c))) for c in ("k_ratio", "b_ratio", "k3_ratio"))

    @property
    def rms_error_percent(self) -> tuple:
        return tuple(
            float(100 * np.sqrt(np.mean((self._ratios(c) - 1.0) ** 2)))
            for c in ("k_ratio", "b_ratio", "k3_ratio")
        )

    def summary(self) -> str:
        head = (
            f"{'K_rel':>6} | {'K/K_act':>9} {'B/B_act':>9} {'K3/K3_act':>10} | paper: "
            f"{'K':>8} {'B':>8} {'K3':>8}"
        )
        lines = [
            f"Table 1 (Crawley & O'Donnell 1987) reproduced with the {self.estimator} estimator",
            head,
            "-" * len(head),
        ]
        for r in self.rows:
            pk, pb, p3 = PAPER_TABLE1[r.k_rel]
            k3 = f"{r.k3_ratio:10.6f}" if r.k3_ratio is not None else f"{'-':>10}"
            p3s = f"{p3:8.5f}" if p3 is not None else f"{'-':>8}"
            lines.append(
                f"{r.k_rel:6.2f} | {r.k_ratio:9.6f} {r.b_ratio:9.6f} {k3} | paper: "
                f"{pk:8.5f} {pb:8.5f} {p3s}"
            )
        avg, rms = self.average, self.rms_error_percent
        lines.append("-" * len(head))
        lines.append(
            f"{'avg':>6} | {avg[0]:9.6f} {avg[1]:9.6f} {avg[2]:10.6f} | paper: "
            f"{PAPER_AVERAGE[0]:8.5f} {PAPER_AVERAGE[1]:8.5f} {PAPER_AVERAGE[2]:8.5f}"
        )
        lines.append(
            f"{'RMS %':>6} | {rms[0]:9.4f} {rms[1]:9.4f} {rms[2]:10.4f} | paper: "
            f"{PAPER_RMS_PERCENT[0]:8.3f} {PAPER_RMS_PERCENT[1]:8.3f} "
            f"{PAPER_RMS_PERCENT[2]:8.3f}"
        )
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "setup": self.setup.to_dict(),
            "estimator": self.estimator,
            "rows": [
                {
                    "k_rel": r.k_rel,
                    "k_ratio": r.k_ratio,
                    "b_ratio": r.b_ratio,
                    "k3_ratio": r.k3_ratio,
                    "peak_displacement": {"value": r.peak_displacement, "unit": "m"},
                }
                for r in self.rows
            ],
            "average": dict(zip(("k", "b", "k3"), self.average, strict=True)),
            "rms_error_percent": dict(zip(("k", "b", "k3"), self.rms_error_percent, strict=True)),
            "paper": {
                "average": dict(zip(("k", "b", "k3"), PAPER_AVERAGE, strict=True)),
                "rms_error_percent": dict(zip(("k", "b", "k3"), PAPER_RMS_PERCENT, strict=True)),
            },
        }


def table1_study(
    setup: StudySetup | None = None, *, estimator: str | None = None, quiet: bool = True
) -> Table1Result:
    """Simulate and identify the eight cubic-spring cases of Table 1.

    Parameters
    ----------
    setup : StudySetup, optional
        The base joint; the default is stated in :class:`StudySetup`.
    estimator : str, optional
        State estimator; the pipeline's default when None.
    quiet : bool
        No progress bar (one is shown on a terminal otherwise).

    Returns
    -------
    Table1Result
    """
    setup = setup or StudySetup()
    f = setup.input_frequency
    excitation = modulated_sine(f, setup.force_amplitude, setup.cycles, 100.0 * f)
    rows = []
    used_estimator = estimator
    for k_rel in progress(
        PAPER_TABLE1, desc=f"Table 1 ({estimator or 'default'})", unit="case", quiet=quiet
    ):
        truth = {"k1": setup.stiffness, "b1": setup.damping}
        if k_rel > 0:
            truth["k3"] = k_rel * setup.cubic_base
        sim = simulate(truth, setup.mass, excitation.force, excitation.sample_rate)
        recording = measure(sim, resolution=setup.resolution)
        options = {} if estimator is None else {"estimator": estimator}
        result = identify(recording, mass=setup.mass, terms=tuple(truth), **options)
        used_estimator = result.states.estimator
        values = result.model.values()
        rows.append(
            StudyRow(
                k_rel,
                values["k1"] / truth["k1"],
                values["b1"] / truth["b1"],
                values["k3"] / truth["k3"] if k_rel > 0 else None,
                float(np.max(np.abs(sim.displacement))),
            )
        )
    return Table1Result(setup, tuple(rows), used_estimator)


@dataclass(frozen=True)
class HoldoutResult:
    """A noisy friction joint recovered through the pipeline."""

    truth: dict[str, float]
    identified: dict[str, float]
    noise: float
    bias: float
    seed: int

    @property
    def relative_errors(self) -> dict:
        return {k: self.identified[k] / v - 1.0 for k, v in self.truth.items()}

    def summary(self) -> str:
        lines = [
            f"Noisy joint ({100 * self.noise:.1f} % noise on each channel, "
            f"{100 * self.bias:.1f} % accelerometer bias, seed {self.seed})",
            f"{'term':<6} {'true':>12} {'identified':>12} {'error %':>9}",
        ]
        for name, value in self.truth.items():
            lines.append(
                f"{name:<6} {value:12.5g} {self.identified[name]:12.5g} "
                f"{100 * self.relative_errors[name]:9.3f}"
            )
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "truth": self.truth,
            "identified": self.identified,
            "relative_errors": self.relative_errors,
            "noise": self.noise,
            "bias": self.bias,
            "seed": self.seed,
        }


HOLDOUT_JOINT = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}


def holdout_study(
    seed: int = 1, *, noise: float = 0.01, bias: float = 0.01, estimator: str | None = None
) -> HoldoutResult:
    """Simulate the k1, b1, k3, f_f joint with noise and bias and identify it.

    M = 0.9 kg, modulated sine at 10 Hz (about a fifth of the 53 Hz natural
    frequency), 100 N peak, 60 cycles, sampled at 2 kHz.
    """
    mass = 0.9
    excitation = modulated_sine(10.0, 100.0, 60, 2000.0)
    sim = simulate(HOLDOUT_JOINT, mass, excitation.force, excitation.sample_rate)
    recording = measure(
        sim,
        noise={"force": noise, "acceleration": noise, "displacement": noise},
        bias={"acceleration": bias},
        rng=np.random.default_rng(seed),
    )
    options = {} if estimator is None else {"estimator": estimator}
    result = identify(recording, mass=mass, terms=tuple(HOLDOUT_JOINT), **options)
    return HoldoutResult(dict(HOLDOUT_JOINT), result.model.values(), noise, bias, seed)
