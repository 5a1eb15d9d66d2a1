"""Error analysis of an identification and planning of a new test.

The paper's precision analysis, made a tool.  The transmitted force is
F_T = F - M x'', so

* an error dM in a fixed mass shifts every fitted parameter by
  d(theta)/dM * dM (:func:`forcestate.fit.uncertainty.mass_sensitivity`);
* the ratio of the inertial force M x'' to the applied force F says how much of
  the measured force the mass has to explain: when it is large, a small mass
  error is a large error in F_T;
* the test frequency must lie well below the first natural frequency
  f_n = sqrt(k1 / M) / (2 pi), otherwise F is mostly inertial force.

:func:`plan_test` recommends a modulated-sine test for a joint of known mass and
approximate stiffness: the carrier at f_n / 6 (the paper's choice, which keeps the
inertial force near 1/35 of the spring force), 100 samples per cycle, 60 cycles,
and the peak force that drives the displacement to the wanted amplitude.  It
simulates the linear joint under that test and reports the fraction of the
reachable state-space ellipse the record covers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError

FREQUENCY_WARNING_RATIO = 1.0 / 3.0  # test frequency above f_n / 3 is warned about
FITTED_MASS_RATIO = 0.05  # a fitted mass on a smaller inertial share of F is warned about
PLAN_FREQUENCY_RATIO = 1.0 / 6.0
PLAN_SAMPLES_PER_CYCLE = 100
PLAN_CYCLES = 60
PLAN_DAMPING_RATIO = 0.01


@dataclass(frozen=True)
class ErrorAnalysis:
    """How the mass and the test frequency limit an identification.

    Attributes
    ----------
    mass_uncertainty : float
        Relative uncertainty assumed for a fixed mass (e.g. 0.02), or None when the
        mass was fitted.
    mass_sensitivity : dict of str to float
        d(parameter)/dM [SI per kg] for a fixed mass (empty when fitted).
    inertial_force_ratio : float
        RMS(M x'') / RMS(F) over the fitted samples.
    natural_frequency : float or None
        sqrt(k1 / M) / (2 pi) [Hz] from the identified k1 and M.
    test_frequency : float
        Dominant frequency of the displacement [Hz].
    """

    mass_uncertainty: float | None
    mass_sensitivity: dict[str, float]
    inertial_force_ratio: float
    natural_frequency: float | None
    test_frequency: float
    mass: float

    def propagated(self) -> dict:
        """Parameter change for the assumed mass error, by name (SI)."""
        if self.mass_uncertainty is None:
            return {}
        dm = self.mass_uncertainty * self.mass
        return {name: value * dm for name, value in self.mass_sensitivity.items()}

    def warnings(self) -> list:
        out = []
        if self.natural_frequency is not None and (
            self.test_frequency > FREQUENCY_WARNING_RATIO * self.natural_frequency
        ):
            out.append(
                f"the test frequency {self.test_frequency:.4g} Hz is not well below the "
                f"natural frequency {self.natural_frequency:.4g} Hz from k1 and M "
                f"(ratio {self.test_frequency / self.natural_frequency:.2f} > "
                f"{FREQUENCY_WARNING_RATIO:.2f}); the mass dominates F"
            )
        if self.inertial_force_ratio > 0.5:
            out.append(
                f"the inertial force is {100 * self.inertial_force_ratio:.0f} % of the "
                "applied force (RMS); a mass error enters F_T almost one to one"
            )
        ratio = self.inertial_force_ratio
        if self.mass_uncertainty is None and 0.0 < ratio < FITTED_MASS_RATIO:
            out.append(
                f"the fitted mass rests on an inertial force of {100 * ratio:.2g} % of the "
                f"applied force (RMS): a relative error e of the force the estimated states "
                f"give moves it by about e / {ratio:.2g} = {1.0 / ratio:.3g} e, a bias its "
                "interval does not include (a test nearer f_n / 6 determines the mass better)"
            )
        return out

    def to_dict(self) -> dict:
        return {
            "mass_uncertainty": self.mass_uncertainty,
            "mass_sensitivity_per_kg": dict(self.mass_sensitivity),
            "propagated_mass_error": self.propagated(),
            "inertial_force_ratio": self.inertial_force_ratio,
            "natural_frequency": None
            if self.natural_frequency is None
            else {"value": self.natural_frequency, "unit": "Hz"},
            "test_frequency": {"value": self.test_frequency, "unit": "Hz"},
        }

    def summary(self, values: dict | None = None) -> str:
        lines = [
            f"inertial / applied force (RMS): {self.inertial_force_ratio:.3g}",
            f"test frequency {self.test_frequency:.4g} Hz"
            + (
                f", natural frequency {self.natural_frequency:.4g} Hz"
                if self.natural_frequency is not None
                else ""
            ),
        ]
        if self.mass_uncertainty is not None and self.mass_sensitivity:
            values = values or {}
            parts = []
            for name, change in self.propagated().items():
                base = values.get(name)
                rel = f" ({100 * change / base:+.3g} %)" if base else ""
                parts.append(f"{name} {change:+.4g}{rel}")
            lines.append(
                f"a {100 * self.mass_uncertainty:+.3g} % mass error moves: " + ", ".join(parts)
            )
        return "\n".join(lines)


def natural_frequency(stiffness: float, mass: float) -> float | None:
    """sqrt(k / M) / (2 pi) [Hz], None unless both are positive."""
    if stiffness is None or mass is None or not stiffness > 0 or not mass > 0:
        return None
    return float(np.sqrt(stiffness / mass) / (2.0 * np.pi))


@dataclass(frozen=True)
class TestPlan:
    """A recommended modulated-sine test.

    Attributes
    ----------
    mass : float
        M [kg].
    stiffness : float
        Approximate linear stiffness [N/m].
    natural_frequency : float
        sqrt(k / M) / (2 pi) [Hz].
    frequency : float
        Carrier frequency [Hz].
    amplitude : float
        Peak force [N].
    cycles : int
        Carrier cycles.
    sample_rate : float
        fs [Hz].
    max_displacement : float
        Target peak displacement [m].
    peak_displacement, peak_velocity : float
        Peaks of the simulated linear response [m], [m/s].
    coverage : float
        Fraction of the cells of a 25 x 25 grid inside the ellipse
        (x / x_max)^2 + (x' / x'_max)^2 <= 1 that the simulated record visits.
    inertial_force_ratio : float
        RMS(M x'') / RMS(F) of the simulated test.
    occupancy : ndarray of bool, shape (25, 25)
        Visited cells (displacement along axis 0).
    """

    mass: float
    stiffness: float
    natural_frequency: float
    frequency: float
    amplitude: float
    cycles: int
    sample_rate: float
    max_displacement: float
    peak_displacement: float
    peak_velocity: float
    coverage: float
    inertial_force_ratio: float
    occupancy: np.ndarray

    def to_dict(self) -> dict:
        return {
            "mass": {"value": self.mass, "unit": "kg"},
            "stiffness": {"value": self.stiffness, "unit": "N/m"},
            "natural_frequency": {"value": self.natural_frequency, "unit": "Hz"},
            "frequency": {"value": self.frequency, "unit": "Hz"},
            "amplitude": {"value": self.amplitude, "unit": "N"},
            "cycles": self.cycles,
            "sample_rate": {"value": self.sample_rate, "unit": "Hz"},
            "max_displacement": {"value": self.max_displacement, "unit": "m"},
            "peak_displacement": {"value": self.peak_displacement, "unit": "m"},
            "peak_velocity": {"value": self.peak_velocity, "unit": "m/s"},
            "coverage": self.coverage,
            "inertial_force_ratio": self.inertial_force_ratio,
        }

    def summary(self) -> str:
        lines = [
            f"joint: M = {self.mass:.4g} kg, k = {self.stiffness:.4g} N/m, "
            f"natural frequency {self.natural_frequency:.4g} Hz",
            "recommended modulated-sine test:",
            f"  frequency    {self.frequency:.4g} Hz (f_n / 6)",
            f"  amplitude    {self.amplitude:.4g} N (peak force)",
            f"  cycles       {self.cycles}",
            f"  sample rate  {self.sample_rate:.4g} Hz ({PLAN_SAMPLES_PER_CYCLE} per cycle)",
            f"expected peaks: displacement {self.peak_displacement:.4g} m, "
            f"velocity {self.peak_velocity:.4g} m/s",
            f"inertial / applied force (RMS): {self.inertial_force_ratio:.3g}",
            f"state-space coverage: {100 * self.coverage:.1f} % of the reachable ellipse",
        ]
        # coarse picture: velocity up, displacement across
        picture = self.occupancy[::2, ::2].T[::-1]
        lines += ["  " + "".join("#" if cell else "." for cell in row) for row in picture]
        return "\n".join(lines)


def plan_test(mass: float, stiffness: float, max_displacement: float = 1e-3) -> TestPlan:
    """Recommend a modulated-sine test and simulate the coverage it gives.

    Parameters
    ----------
    mass : float
        Effective mass M [kg].
    stiffness : float
        Approximate linear stiffness k [N/m].
    max_displacement : float
        Wanted peak displacement [m] (default 1 mm).

    Returns
    -------
    TestPlan
    """
    from forcestate.excitation import modulated_sine
    from forcestate.forcemap import cell_index
    from forcestate.simulate import simulate

    for value, name in ((mass, "mass"), (stiffness, "stiffness"), (max_displacement, "max")):
        if not (np.isfinite(value) and value > 0):
            label = "max displacement" if name == "max" else name
            raise InputError(f"{label} must be finite and positive, got {value}")
    fn = natural_frequency(stiffness, mass)
    frequency = PLAN_FREQUENCY_RATIO * fn
    ratio = frequency / fn
    amplitude = stiffness * max_displacement * (1.0 - ratio**2)
    rate = PLAN_SAMPLES_PER_CYCLE * frequency
    excitation = modulated_sine(frequency, amplitude, PLAN_CYCLES, rate)
    damping = 2.0 * PLAN_DAMPING_RATIO * np.sqrt(stiffness * mass)
    sim = simulate({"k1": stiffness, "b1": damping}, mass, excitation.force, rate)
    x, v = sim.displacement, sim.velocity
    x_peak, v_peak = float(np.max(np.abs(x))), float(np.max(np.abs(v)))
    bins = 25
    edges_x = np.linspace(-x_peak, x_peak, bins + 1) * (1.0 + 1e-9)
    edges_v = np.linspace(-v_peak, v_peak, bins + 1) * (1.0 + 1e-9)
    index = cell_index(x, v, edges_x, edges_v)
    occupancy = np.zeros(bins * bins, dtype=bool)
    occupancy[index[index >= 0]] = True
    occupancy = occupancy.reshape(bins, bins)
    cx = 0.5 * (edges_x[1:] + edges_x[:-1]) / x_peak
    cv = 0.5 * (edges_v[1:] + edges_v[:-1]) / v_peak
    inside = cx[:, None] ** 2 + cv[None, :] ** 2 <= 1.0
    coverage = float(np.sum(occupancy & inside) / np.sum(inside))
    inertial = float(np.sqrt(np.mean((mass * sim.acceleration) ** 2)))
    applied = float(np.sqrt(np.mean(sim.force**2)))
    return TestPlan(
        float(mass),
        float(stiffness),
        fn,
        frequency,
        float(amplitude),
        PLAN_CYCLES,
        rate,
        float(max_displacement),
        x_peak,
        v_peak,
        coverage,
        inertial / applied,
        occupancy,
    )
