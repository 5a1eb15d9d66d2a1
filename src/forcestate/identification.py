"""The result of an identification: :class:`Identification` (one record, in memory)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from forcestate.estimation import States
from forcestate.fit.linear import FitStatistics
from forcestate.fit.separable import SeparableFit
from forcestate.fit.uncertainty import Uncertainty
from forcestate.forcemap import ForceStateMap
from forcestate.model import IdentifiedModel, Parameter
from forcestate.planning import ErrorAnalysis
from forcestate.recording import Recording
from forcestate.version import __version__

if TYPE_CHECKING:  # selection imports scipy.optimize: loaded when terms="auto" runs
    from forcestate.fit.selection import Selection

__all__ = ["Identification"]


@dataclass(frozen=True)
class Identification:
    """Everything an identification produced.

    Attributes
    ----------
    model : IdentifiedModel
        Mass and parameters with units (stderr and ci95 when estimated).
    fit : FitStatistics
        Goodness of fit.
    states : States
        The estimated states used.
    transmitted_force : ndarray, shape (n_samples,)
        F_T = F - M x'' [N] from the estimated acceleration (and the fitted M).
    force_map : ForceStateMap
        The binned transmitted force.
    used : ndarray of bool, shape (n_samples,)
        Samples that entered the fit.
    recording : Recording
        The input record.
    options : dict
        The options the identification ran with.
    warnings : tuple of str
        Warnings from the data, the estimator and the fit.
    uncertainty : Uncertainty or None
        HAC covariance of the fitted quantities.
    analysis : ErrorAnalysis or None
        Mass-error propagation, inertial force ratio, natural frequency.
    selection : Selection or None
        The term selection, with ``terms="auto"``.
    shape_fit : SeparableFit or None
        The shape-parameter search, when one ran.
    """

    model: IdentifiedModel
    fit: FitStatistics
    states: States
    transmitted_force: np.ndarray
    force_map: ForceStateMap
    used: np.ndarray
    recording: Recording
    options: dict[str, object] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    uncertainty: Uncertainty | None = None
    analysis: ErrorAnalysis | None = None
    selection: Selection | None = None
    shape_fit: SeparableFit | None = None

    @property
    def parameters(self) -> dict[str, Parameter]:
        return self.model.parameters

    def model_transmitted_force(self) -> np.ndarray:
        """F_T of the identified model on the estimated states [N]."""
        return self.model.transmitted_force(
            self.states.displacement, self.states.velocity, self.states.sample_rate
        )

    def to_dict(self) -> dict:
        out = {
            "forcestate_version": __version__,
            **self.model.to_dict(),
            "fit": self.fit.to_dict(),
            "estimation": self.states.to_dict(),
            "map": self.force_map.to_dict(),
            "recording": self.recording.to_dict(),
            "options": dict(self.options),
            "warnings": list(self.warnings),
        }
        if self.uncertainty is not None:
            out["uncertainty"] = self.uncertainty.to_dict()
        if self.analysis is not None:
            out["error_analysis"] = self.analysis.to_dict()
        if self.selection is not None:
            out["selection"] = self.selection.to_dict()
        if self.shape_fit is not None:
            out["shape_search"] = self.shape_fit.to_dict()
        return out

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
        lines.append(self.force_map.summary())
        if self.uncertainty is not None:
            lines.append(self.uncertainty.summary())
        if self.analysis is not None:
            lines.append(self.analysis.summary(self.model.values()))
        if self.selection is not None:
            lines.append(self.selection.summary())
        if "holdout" in self.options:
            from forcestate.fit.objective import holdout_summary

            lines.append(holdout_summary(self.options["holdout"]))
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)
