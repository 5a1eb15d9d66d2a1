"""The result of an identification, whichever engine ran it: :class:`Identification`.

One frozen class and one JSON schema for the in-memory pipeline
(:func:`forcestate.pipeline.identify`) and the streamed engines
(:mod:`forcestate.stream`: chunks, threads, Dask).  A streamed run keeps no per-sample
arrays: its ``states`` is a :class:`StateSummary` (the estimator's description) and its
``recording`` a :class:`RecordSummary` (the record's description), which write the same
JSON blocks as :class:`~forcestate.estimation.States` and
:class:`~forcestate.recording.Recording`.  Every key of the document is present for every
engine; what an engine cannot fill is ``null`` (the options list: :data:`OPTION_DEFAULTS`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States
from forcestate.estimation.result import estimation_block, estimation_document
from forcestate.fit.linear import FitStatistics
from forcestate.fit.separable import SeparableFit
from forcestate.fit.uncertainty import Uncertainty
from forcestate.forcemap import ForceStateMap
from forcestate.model import IdentifiedModel, Parameter
from forcestate.planning import ErrorAnalysis
from forcestate.recording import Recording
from forcestate.version import __version__

if TYPE_CHECKING:  # selection imports scipy.optimize: loaded when terms="auto" runs
    from forcestate.estimation.observer import ObserverGains
    from forcestate.estimation.smoother_design import SmootherGains
    from forcestate.fit.selection import Selection
    from forcestate.stream.result import StreamStatistics

__all__ = ["ENGINES", "OPTION_DEFAULTS", "Identification", "RecordSummary", "StateSummary"]

ENGINES = ("memory", "chunked", "threads", "dask")

# every key of the JSON "options", with the value an engine that does not set it records
OPTION_DEFAULTS: dict[str, object] = {
    "terms": None,
    "estimator": None,
    "fit_on": None,
    "fit_mass": None,
    "map_bins": None,
    "map_min_count": None,
    "sign_velocity_fraction": None,
    "shape": None,
    "mass_uncertainty": None,
    "covariance": None,
    "restore_gain": None,
    "band_gain": None,
    "objective": None,
    "objective_iterations": None,
    "holdout": None,
    "spectral_cutoff": None,
    "test_frequency": None,
    "engine": "memory",
    "chunk_size": None,
    "n_chunks": None,
    "streaming": None,
}


@dataclass(frozen=True)
class StateSummary:
    """What a streamed identification keeps of its estimated states (no per-sample arrays).

    Attributes
    ----------
    estimator : str
        ``"observer"`` or ``"smoother"``.
    channels : tuple of str
        Measured channels the estimator read.
    sample_rate : float
        fs [Hz].
    settle_samples : int
        Leading samples left out (the estimator's start-up transient).
    mean_bias : float or None
        Mean estimated accelerometer bias over the fitted stretch [m/s^2]; None without
        a bias state.
    displacement_std, velocity_std, acceleration_std : float or None
        Steady-state standard deviations of the estimates [m], [m/s], [m/s^2], when known.
    noise_levels : tuple of (str, float)
        (channel, noise standard deviation [SI]) the estimator used.
    noise_methods : tuple of (str, str)
        (channel, how its noise level was found).
    jerk_intensity : float or None
        White-jerk intensity of the smoother's model [m^2/s^5].
    warnings : tuple of str
        Warnings of the estimator.
    design : ObserverGains or SmootherGains
        The designed estimation filter.
    gain_restored : bool
        Whether the smoother's in-band gain was divided out of the streamed chunks.
    """

    estimator: str
    channels: tuple[str, ...]
    sample_rate: float
    settle_samples: int
    mean_bias: float | None
    design: ObserverGains | SmootherGains | None = field(default=None, repr=False)
    displacement_std: float | None = None
    velocity_std: float | None = None
    acceleration_std: float | None = None
    noise_levels: tuple[tuple[str, float], ...] = ()
    noise_methods: tuple[tuple[str, str], ...] = ()
    jerk_intensity: float | None = None
    warnings: tuple[str, ...] = ()
    gain_restored: bool = False

    def to_dict(self) -> dict:
        """The JSON ``estimation`` block, as :meth:`States.to_dict` writes it."""
        return estimation_block(self, self.mean_bias)


@dataclass(frozen=True)
class RecordSummary:
    """What a streamed identification keeps of its record (no per-sample arrays).

    Attributes
    ----------
    source : str
        The record (a path or ``"<memory>"``).
    sample_rate : float
        fs [Hz].
    n_samples : int
        Samples in the record.
    channels : tuple of dict
        Each channel as :meth:`forcestate.recording.Channel.to_dict` writes it.
    warnings : tuple of str
        The reader's warnings about the data.
    """

    source: str
    sample_rate: float
    n_samples: int
    channels: tuple[dict[str, object], ...] = ()
    warnings: tuple[str, ...] = ()

    @classmethod
    def of(cls, recording: Recording) -> RecordSummary:
        """The description of a record read whole."""
        return cls(
            recording.source,
            float(recording.sample_rate),
            int(recording.n_samples),
            tuple(channel.to_dict() for channel in recording.channels.values()),
            tuple(recording.warnings),
        )

    @classmethod
    def of_layout(cls, source: str, sample_rate: float, n_samples: int, roles) -> RecordSummary:
        """The description of a record in the streaming layout: SI channels named by role."""
        from forcestate.recording import Role

        roles = [role for role in Role if role.value in roles]  # a record read whole's order
        channels = tuple(
            {
                "name": role.value,
                "role": role.value,
                "unit_in_file": role.si_unit,
                "unit": role.si_unit,
                "scale_to_si": 1.0,
                "offset": 0.0,
            }
            for role in roles
        )
        return cls(source, float(sample_rate), int(n_samples), channels)

    def to_dict(self) -> dict:
        """The JSON ``recording`` block, with the keys of :meth:`Recording.to_dict`."""
        return {
            "source": self.source,
            "sample_rate": {"value": self.sample_rate, "unit": "Hz"},
            "n_samples": self.n_samples,
            "channels": [dict(channel) for channel in self.channels],
            "warnings": list(self.warnings),
        }


def complete_options(options: dict[str, object]) -> dict[str, object]:
    """``options`` with every key of :data:`OPTION_DEFAULTS` (unset ones at their default)."""
    return {**OPTION_DEFAULTS, **options}


def memory_options(states, recording) -> dict[str, object]:
    """What an in-memory run used, in the options every engine records: the record read
    in one piece (``chunk_size`` its length, ``n_chunks`` 1) and the observer's design
    frequency ``test_frequency`` [Hz] (None for other estimators, as streamed)."""
    n_samples = getattr(recording, "n_samples", None)
    frequency = getattr(getattr(states, "design", None), "test_frequency", None)
    observer = getattr(states, "estimator", None) == "observer"
    return {
        "chunk_size": None if n_samples is None else int(n_samples),
        "n_chunks": None if n_samples is None else 1,
        "test_frequency": float(frequency) if observer and frequency is not None else None,
    }


@dataclass(frozen=True)
class Identification:
    """Everything an identification produced, in memory or streamed.

    Attributes
    ----------
    model : IdentifiedModel
        Mass and parameters with units (stderr and ci95 when estimated).
    fit : FitStatistics
        Goodness of fit.
    states : States or StateSummary
        The estimated states used (in memory), or the estimator's description (streamed:
        no per-sample arrays are kept).
    transmitted_force : ndarray, shape (n_samples,), or None
        F_T = F - M x'' [N] from the estimated acceleration (and the fitted M); None when
        streamed.
    force_map : ForceStateMap
        The binned transmitted force.
    used : ndarray of bool, shape (n_samples,), or None
        Samples that entered the fit; None when streamed.
    recording : Recording or RecordSummary
        The input record (in memory) or its description (streamed).
    options : dict
        The options the identification ran with: every key of :data:`OPTION_DEFAULTS`,
        ``engine`` one of :data:`ENGINES`.
    warnings : tuple of str
        Warnings from the data, the estimator and the fit, last those of a negative
        stiffness, damping or friction (:func:`forcestate.model.passivity_warnings`).
    uncertainty : Uncertainty or None
        Covariance of the fitted quantities.
    analysis : ErrorAnalysis or None
        Mass-error propagation, inertial force ratio, natural frequency.
    selection : Selection or None
        The term selection, with ``terms="auto"``.
    shape_fit : SeparableFit or None
        The shape-parameter search, when one ran.
    statistics : StreamStatistics or None
        A streamed fit's merged sufficient statistics and per-batch sums (what pooling
        records needs, :func:`forcestate.stream.distributed.identify_batch`); None in memory.
    """

    model: IdentifiedModel
    fit: FitStatistics
    states: States | StateSummary
    transmitted_force: np.ndarray | None
    force_map: ForceStateMap
    used: np.ndarray | None
    recording: Recording | RecordSummary
    options: dict[str, object] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    uncertainty: Uncertainty | None = None
    analysis: ErrorAnalysis | None = None
    selection: Selection | None = None
    shape_fit: SeparableFit | None = None
    statistics: StreamStatistics | None = None

    def __post_init__(self):
        options = self.options
        if options.get("engine", "memory") == "memory":  # what the in-memory run used
            unset = {k: v for k, v in memory_options(self.states, self.recording).items()
                     if options.get(k) is None}  # fmt: skip
            options = {**options, **unset}
        object.__setattr__(self, "options", complete_options(options))

    @property
    def parameters(self) -> dict[str, Parameter]:
        return self.model.parameters

    @property
    def engine(self) -> str:
        """The engine that ran: one of :data:`ENGINES`."""
        return str(self.options["engine"])

    def model_transmitted_force(self) -> np.ndarray:
        """F_T of the identified model on the estimated states [N] (in memory only)."""
        if not isinstance(self.states, States):
            raise InputError("a streamed identification keeps no states to evaluate the model on")
        return self.model.transmitted_force(
            self.states.displacement, self.states.velocity, self.states.sample_rate
        )

    def to_dict(self) -> dict:
        """The JSON document: the same keys whichever engine ran (``null`` when unknown)."""

        def optional(value):
            return None if value is None else value.to_dict()

        return {
            "forcestate_version": __version__,
            **self.model.to_dict(),
            "fit": self.fit.to_dict(),
            "estimation": estimation_document(self.states),
            "map": self.force_map.to_dict(),
            "recording": self.recording.to_dict(),
            "options": dict(self.options),
            "warnings": list(self.warnings),
            "uncertainty": optional(self.uncertainty),
            "error_analysis": optional(self.analysis),
            "selection": optional(self.selection),
            "shape_search": optional(self.shape_fit),
        }

    def summary(self) -> str:
        """A readable parameter table with units, intervals and the fit statistics."""
        lines = self.model.table_lines()
        f = self.fit
        lines.append("")
        lines.append(
            f"fit on {f.n_used} {f.on} ({f.n_excluded} excluded): "
            f"RMS residual {f.rms_residual:.4g} N, R^2 {f.r2:.6f}, "
            f"normalised residual {f.normalised_residual:.3g}, "
            f"condition {f.condition_number:.3g}"
        )
        lines.append(f"states: {self.states.estimator} from {', '.join(self.states.channels)}")
        if self.engine != "memory":
            lines.append(self._engine_line())
        lines.append(self.force_map.summary())
        if self.uncertainty is not None:
            lines.append(self.uncertainty.summary())
        if self.analysis is not None:
            lines.append(self.analysis.summary(self.model.values()))
        if self.selection is not None:
            lines.append(self.selection.summary())
        if self.options["holdout"] is not None:
            from forcestate.fit.objective import holdout_summary

            lines.append(holdout_summary(self.options["holdout"]))
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def _engine_line(self) -> str:
        """How a streamed record was read: its pieces and their length."""
        options, n = self.options, self.recording.n_samples
        count = options["n_chunks"]
        piece = "span" if self.engine == "threads" else "chunk"
        pieces = f"{count} {piece}{'s' * (count != 1)}"
        size = options["chunk_size"]
        return f"engine: {self.engine}, {n} samples in {pieces} of at most {size} samples"
