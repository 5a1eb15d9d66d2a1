"""The Silverbox benchmark: data split, displacement-only states, equation-error fit.

The Silverbox (Wigren & Schoukens 2013) is an electronic Duffing-like oscillator,
m y'' + d y' + k(y) y = u, with only input u (acts as force) and output y (acts as
displacement) measured at fs = 1e7 / 2**14 Hz, i.e. about 9 samples per resonance
period.  Values are volts; here they are treated as N and m numerically.

States from the displacement alone
----------------------------------
:func:`spectral_states` differentiates the displacement in the frequency domain,
x' = IFFT(j w X), x'' = IFFT(-w^2 X), after an ideal low-pass at ``cutoff``; the force is
low-passed identically so both sides of the equation see the same band.  The default
cut-off is 1.25 times the frequency below which 99.9 % of the force's power lies, a rule
applied to the estimation data only.  The circular transform wraps the record's ends;
``edge_samples`` at each end are marked unreliable (``settle_samples``) and left out.

Equation error with the mass
----------------------------
:func:`fit_equation_error` solves F = M x'' + sum_j c_j phi_j(x, x') for M and the c_j
by column-scaled linear least squares (:func:`forcestate.fit.linear.fit_linear`, with the
acceleration as one more column).  With ``weighting="compliance"`` the equation is
filtered (every column and the force) by the compliance G(jw) = 1 / (M (jw)^2 + b1 jw
+ k1) of the previous fit's linear part and refitted, ``iterations`` times.  The filtered
residual G (F - M x'' - F_T) approximates the displacement error of a simulation, so the
fit weights frequencies as the free-run error does (the Steiglitz-McBride idea); it is
still a linear least-squares fit on the estimation data.

Term selection and the report
-----------------------------
:func:`select_silverbox_terms` runs the stepwise BIC selection of
:mod:`forcestate.fit.selection` (issue 4's ``--terms auto --fit-mass``) on the same
equation, on every ``stride``-th settled sample.  :func:`silverbox_identification` wraps a
fit in an :class:`~forcestate.pipeline.Identification` so that :mod:`forcestate.plots` and
:func:`forcestate.report.write_report` can draw its force-state map and Fig. 10-style
reconstruction (``benchmarks/silverbox.py --report OUT.html``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States
from forcestate.fit.linear import FitStatistics, fit_linear
from forcestate.model import IdentifiedModel, Parameter
from forcestate.recording import check_sample_rate, check_signal
from forcestate.terms import StateData, design_matrix, parse_terms, unit_of

SAMPLE_RATE = 1e7 / 2**14
ARROW = (100, 40575)
ARROW_NO_EXTRAPOLATION = (100, 100 + 32000)
MULTISINE = (40650, 127400)
ESTIMATION_FRACTION = 0.75
INITIAL_SAMPLES = 50
WEIGHTINGS = ("none", "compliance")
PUBLISHED_RMS_MV = {
    "BLA": {"arrow": 13.5},
    "NARX": {"arrow": 4.15, "arrow_no_extrapolation": 2.23, "multisine_test": 7.73},
    "SUBNET": {"arrow": 1.4},
    "PNLSS": {"arrow": 0.3},
}


@dataclass(frozen=True)
class SilverboxData:
    """The Silverbox record and its standard split.

    Attributes
    ----------
    force : ndarray, shape (131072,)
        Input V1 [V], used as the applied force [N].
    displacement : ndarray, shape (131072,)
        Output V2 [V], used as the displacement [m].
    sample_rate : float
        fs = 1e7 / 2**14 [Hz].
    segments : dict of str to (int, int)
        ``estimation``, ``arrow``, ``arrow_no_extrapolation``, ``multisine_test``:
        0-based [start, stop) sample ranges.
    source : str
        The file read.
    """

    force: np.ndarray
    displacement: np.ndarray
    sample_rate: float
    segments: dict
    source: str

    def segment(self, name: str) -> tuple:
        """(force, displacement) of one segment, each shape (stop - start,)."""
        try:
            start, stop = self.segments[name]
        except KeyError:
            raise InputError(
                f"unknown Silverbox segment '{name}'; choose from {', '.join(self.segments)}"
            ) from None
        return self.force[start:stop], self.displacement[start:stop]


def silverbox_segments() -> dict:
    """The standard split (see the data README): estimation and the three test sets."""
    start, stop = MULTISINE
    split = start + int(ESTIMATION_FRACTION * (stop - start))
    return {
        "estimation": (start, split),
        "arrow": ARROW,
        "arrow_no_extrapolation": ARROW_NO_EXTRAPOLATION,
        "multisine_test": (split, stop),
    }


def load_silverbox(path) -> SilverboxData:
    """Read ``SNLS80mV.mat`` (variables V1 input, V2 output).

    Raises
    ------
    InputError
        When the file is missing or lacks V1/V2 of equal length.
    """
    from scipy.io import loadmat

    path = Path(path)
    if not path.is_file():
        raise InputError("Silverbox file not found", source=str(path))
    try:
        content = loadmat(path)
    except (ValueError, OSError) as exc:
        raise InputError(f"not a readable MATLAB file ({exc})", source=str(path)) from None
    if "V1" not in content or "V2" not in content:
        raise InputError("needs variables V1 (input) and V2 (output)", source=str(path))
    force = check_signal(np.ravel(content["V1"]), name="V1", source=str(path))
    displacement = check_signal(
        np.ravel(content["V2"]), name="V2", source=str(path), length=force.size
    )
    if force.size < MULTISINE[1]:
        raise InputError(f"has {force.size} samples, the split needs {MULTISINE[1]}")
    return SilverboxData(force, displacement, SAMPLE_RATE, silverbox_segments(), str(path))


def default_cutoff(force, sample_rate: float, fraction: float = 0.999) -> float:
    """1.25 times the frequency [Hz] below which ``fraction`` of the force's power lies."""
    force = np.asarray(force, dtype=float)
    spectrum = np.abs(np.fft.rfft(force - force.mean())) ** 2
    if not spectrum.sum() > 0:
        raise InputError("the force is constant; it carries no excitation")
    freqs = np.fft.rfftfreq(force.size, 1.0 / sample_rate)
    cumulative = np.cumsum(spectrum) / spectrum.sum()
    return float(min(1.25 * freqs[np.searchsorted(cumulative, fraction)], sample_rate / 2))


def _lowpass_derivative(values: np.ndarray, sample_rate: float, cutoff: float, order: int):
    freqs = np.fft.rfftfreq(values.size, 1.0 / sample_rate)
    response = (freqs <= cutoff) * (2j * np.pi * freqs) ** order
    if values.size % 2 == 0 and order % 2 == 1:
        response[-1] = 0.0  # the Nyquist bin of an odd derivative is not real
    return np.fft.irfft(np.fft.rfft(values) * response, values.size)


def spectral_states(
    displacement, sample_rate: float, *, cutoff: float, edge_samples: int = 1000
) -> States:
    """Displacement, velocity and acceleration from a displacement record alone.

    Parameters
    ----------
    displacement : array_like, shape (n_samples,)
        Measured displacement x_m [m].
    sample_rate : float
        Sample rate fs [Hz].
    cutoff : float
        Low-pass cut-off [Hz] applied to all three states.
    edge_samples : int
        Samples at each end marked unreliable (wrap-around of the transform).

    Returns
    -------
    States
        ``estimator="spectral"``; ``settle_samples = edge_samples``.
    """
    sample_rate = check_sample_rate(sample_rate)
    x = check_signal(displacement, name="displacement")
    if not 0 < cutoff <= sample_rate / 2:
        raise InputError(f"cutoff must be in (0, {sample_rate / 2:g}] Hz, got {cutoff}")
    if x.size <= 4 * edge_samples:
        raise InputError(f"{x.size} samples are too few for {edge_samples} edge samples")
    states = [_lowpass_derivative(x, sample_rate, cutoff, order) for order in (0, 1, 2)]
    return States(
        *states,
        sample_rate=sample_rate,
        estimator="spectral",
        channels=("displacement",),
        settle_samples=int(edge_samples),
        warnings=(f"states low-passed at {cutoff:.4g} Hz",),
    )


def _filtered(spectra: np.ndarray, response: np.ndarray, n_samples: int) -> np.ndarray:
    return np.fft.irfft(spectra * response[:, None], n_samples, axis=0)


def fit_equation_error(
    force,
    states: States,
    terms,
    *,
    cutoff: float | None = None,
    weighting: str = "none",
    iterations: int = 3,
    shape: dict | None = None,
) -> tuple:
    """Fit F = M x'' + sum_j c_j phi_j(x, x') with the mass as a linear coefficient.

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force F [N].
    states : States
        Estimated states of the same record (e.g. :func:`spectral_states`).
    terms : str or sequence of str
        Term names (``"preload,k1,b1,k2,k3"``); ``k1`` and ``b1`` are needed for
        ``weighting="compliance"``.
    cutoff : float, optional
        Low-pass cut-off [Hz] applied to the force (as to the states).
    weighting : str
        ``"none"`` (plain equation error) or ``"compliance"`` (see module notes).
    iterations : int
        Refits with the compliance filter of the previous fit.
    shape : dict, optional
        Values of the shape parameters the terms need (``{"x_db": 0.1}``), held fixed.

    Returns
    -------
    (IdentifiedModel, FitStatistics)
        The model (mass identified) and the statistics of the last (filtered) fit.
    """
    names = parse_terms(terms)
    if weighting not in WEIGHTINGS:
        raise InputError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got '{weighting}'")
    if weighting == "compliance" and not {"k1", "b1"} <= set(names):
        raise InputError("compliance weighting needs the terms k1 and b1")
    force = check_signal(force, name="force", length=states.n_samples)
    rate = states.sample_rate
    if cutoff is not None:
        force = _lowpass_derivative(force, rate, cutoff, 0)
    state = StateData(states.displacement, states.velocity, rate)
    shape = {name: float(value) for name, value in (shape or {}).items()}
    design = np.column_stack([states.acceleration, design_matrix(names, state, shape)])
    columns = ("mass", *names)
    keep = slice(states.settle_samples, states.n_samples - states.settle_samples)
    omega = 2.0 * np.pi * np.fft.rfftfreq(states.n_samples, 1.0 / rate)
    response = np.ones(omega.size, dtype=complex)
    passes = 1 + (int(iterations) if weighting == "compliance" else 0)
    n = states.n_samples
    spectra = np.fft.rfft(np.column_stack([design, force]), axis=0) if passes > 1 else None
    for index in range(passes):
        if index == 0:
            a, b = design, force
        else:
            filtered = _filtered(spectra, response, n)
            a, b = filtered[:, :-1], filtered[:, -1]
        fit = fit_linear(a[keep], b[keep], columns, n_excluded=2 * states.settle_samples)
        values = fit.as_dict()
        if not values["mass"] > 0:
            raise InputError(f"the fitted mass is not positive ({values['mass']:.4g} kg)")
        if weighting == "compliance":
            response = 1.0 / (-values["mass"] * omega**2 + 1j * values["b1"] * omega + values["k1"])
            response /= abs(response[0]) or 1.0
    parameters = {name: Parameter(name, values[name], unit_of(name)) for name in names}
    for name, value in shape.items():
        parameters[name] = Parameter(name, value, unit_of(name), fixed=True)
    model = IdentifiedModel(Parameter("mass", values["mass"], "kg"), parameters, names)
    return model, fit.statistics


def select_silverbox_terms(
    force,
    states: States,
    *,
    cutoff: float | None = None,
    stride: int = 4,
    library=None,
):
    """Choose the terms by stepwise BIC with the mass fitted (issue 4's ``--terms auto``).

    Runs :func:`forcestate.fit.selection.select_terms` on the equation
    F = M x'' + sum_j c_j phi_j(x, x') of the estimation data, with the acceleration as the
    always-present mass column and the force low-passed as the states are.  The rows are
    every ``stride``-th settled sample (the BIC counts n / tau effective samples, so the
    thinning costs little information and saves most of the time).

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force F [N] of the estimation data.
    states : States
        Its states (e.g. :func:`spectral_states`).
    cutoff : float, optional
        Low-pass cut-off [Hz] applied to the force.
    stride : int
        Keep every ``stride``-th settled sample (>= 1).
    library : sequence of str, optional
        Candidates; default :data:`forcestate.fit.selection.DEFAULT_LIBRARY`.

    Returns
    -------
    Selection
    """
    from forcestate.fit.selection import DEFAULT_LIBRARY, select_terms
    from forcestate.fit.separable import default_shape_range
    from forcestate.terms import shape_names

    if int(stride) < 1:
        raise InputError(f"stride must be at least 1, got {stride}")
    library = parse_terms(DEFAULT_LIBRARY if library is None else library)
    force = check_signal(force, name="force", length=states.n_samples)
    if cutoff is not None:
        force = _lowpass_derivative(force, states.sample_rate, cutoff, 0)
    rows = np.arange(states.settle_samples, states.n_samples - states.settle_samples)
    rows = rows[:: int(stride)]
    state = StateData(states.displacement, states.velocity, states.sample_rate)
    ranges = {
        name: default_shape_range(
            name, states.displacement[rows], states.velocity[rows], states.sample_rate
        )
        for name in shape_names(library)
    }
    return select_terms(
        lambda names, shape: design_matrix(names, state, shape)[rows],
        force[rows],
        ranges,
        library=library,
        extra_column=states.acceleration[rows],
    )


def silverbox_identification(force, states: States, model: IdentifiedModel, statistics, *, cutoff):
    """An :class:`~forcestate.pipeline.Identification` of a Silverbox fit, for the plots.

    The pipeline's identification with the same terms, fitted mass and states is the
    frame (recording, sample mask, map grid); its model and fit statistics are replaced
    by ``model`` and ``statistics`` (e.g. the compliance-weighted fit), and the
    transmitted force F - M x'' and its map are recomputed with that model's mass.

    Parameters
    ----------
    force : array_like, shape (n_samples,)
        Applied force F [N] of the estimation data (low-passed here at ``cutoff``).
    states : States
        Its states (:func:`spectral_states`).
    model : IdentifiedModel
        The model to show (mass identified).
    statistics : FitStatistics
        Its fit statistics.
    cutoff : float
        Low-pass cut-off [Hz] of the states.

    Returns
    -------
    Identification
    """
    from dataclasses import replace

    from forcestate.forcemap import force_state_map
    from forcestate.pipeline import identify
    from forcestate.recording import Recording

    force = _lowpass_derivative(
        check_signal(force, name="force", length=states.n_samples), states.sample_rate, cutoff, 0
    )
    recording = Recording.from_arrays(
        sample_rate=states.sample_rate,
        force=force,
        displacement=states.displacement,
        source="Silverbox estimation data (force low-passed as the states)",
    )
    frame = identify(
        recording, terms=",".join(model.terms), fit_mass=True, states=states, uncertainty=False
    )
    transmitted = force - model.mass.value * states.acceleration
    used = frame.used
    fmap = force_state_map(
        states.displacement[used],
        states.velocity[used],
        transmitted[used],
        edges=(frame.force_map.displacement_edges, frame.force_map.velocity_edges),
        min_count=frame.force_map.min_count,
    )
    return replace(
        frame, model=model, fit=statistics, transmitted_force=transmitted, force_map=fmap
    )


def rms(values) -> float:
    """Root mean square of an array."""
    return float(np.sqrt(np.mean(np.square(values))))


@dataclass(frozen=True)
class TestErrors:
    """Free-run simulation errors of a model on the Silverbox test sets.

    Attributes
    ----------
    rms : dict of str to float
        RMS error [m] (i.e. [V]) per segment.
    initial : str
        How the initial state was set (``"measured"``: from the first 50 output samples).
    """

    rms: dict
    initial: str

    def to_dict(self) -> dict:
        return {
            "rms_mV": {name: 1e3 * value for name, value in self.rms.items()},
            "initial": self.initial,
        }


def simulation_errors(
    model: IdentifiedModel, data: SilverboxData, segments=None, *, initial: str = "measured"
) -> TestErrors:
    """RMS free-run displacement error of ``model`` on the named segments.

    The initial state is fitted to the first :data:`INITIAL_SAMPLES` output samples
    (``initial="measured"``, allowed by the benchmark) or zero (``"rest"``); the error
    counts every sample of the segment.
    """
    from forcestate.freerun import simulate_model

    names = segments or ("arrow", "arrow_no_extrapolation", "multisine_test", "estimation")
    out = {}
    for name in names:
        force, measured = data.segment(name)
        sim = simulate_model(
            model,
            force,
            data.sample_rate,
            initial=initial,
            measured_displacement=measured,
            initial_samples=INITIAL_SAMPLES,
        )
        out[name] = rms(sim.displacement - measured)
    return TestErrors(out, initial)


__all__ = [
    "PUBLISHED_RMS_MV",
    "SAMPLE_RATE",
    "FitStatistics",
    "SilverboxData",
    "TestErrors",
    "default_cutoff",
    "fit_equation_error",
    "load_silverbox",
    "select_silverbox_terms",
    "silverbox_identification",
    "silverbox_segments",
    "simulation_errors",
    "spectral_states",
]
