"""The force-state mapping pipeline in one call, like pvlib's ``ModelChain``.

recording -> estimate_states -> transmitted_force -> force_state_map -> fit -> Identification
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.estimation import States, estimate_states
from forcestate.fit.linear import (
    DEFAULT_SIGN_VELOCITY_FRACTION,
    FitStatistics,
    fit_linear,
    map_design,
    sample_mask,
)
from forcestate.forcemap import ForceStateMap, force_state_map, transmitted_force
from forcestate.model import IdentifiedModel, Parameter
from forcestate.recording import Recording
from forcestate.terms import (
    SHAPE_PARAMETERS,
    StateData,
    design_matrix,
    parse_terms,
    shape_names,
    unit_of,
)

__version__ = "0.1.0"


@dataclass(frozen=True)
class Identification:
    """Everything an identification produced.

    Attributes
    ----------
    model : IdentifiedModel
        Mass and parameters with units.
    fit : FitStatistics
        Goodness of fit.
    states : States
        The estimated states used.
    transmitted_force : ndarray, shape (n_samples,)
        F_T = F - M x'' [N] from the estimated acceleration.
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
    """

    model: IdentifiedModel
    fit: FitStatistics
    states: States
    transmitted_force: np.ndarray
    force_map: ForceStateMap
    used: np.ndarray
    recording: Recording
    options: dict = field(default_factory=dict)
    warnings: tuple = ()

    @property
    def parameters(self) -> dict:
        return self.model.parameters

    def model_transmitted_force(self) -> np.ndarray:
        """F_T of the identified model on the estimated states [N]."""
        return self.model.transmitted_force(
            self.states.displacement, self.states.velocity, self.states.sample_rate
        )

    def to_dict(self) -> dict:
        return {
            "forcestate_version": __version__,
            **self.model.to_dict(),
            "fit": self.fit.to_dict(),
            "estimation": self.states.to_dict(),
            "map": self.force_map.to_dict(),
            "recording": self.recording.to_dict(),
            "options": dict(self.options),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """A readable parameter table with units and the fit statistics."""
        lines = [f"{'parameter':<10} {'value':>14} {'stderr':>11}  unit"]
        rows = [self.model.mass, *self.model.parameters.values()]
        for p in rows:
            err = (
                f"{p.stderr:11.4g}" if p.stderr is not None else f"{'fixed' if p.fixed else '':>11}"
            )
            lines.append(f"{p.name:<10} {p.value:14.6g} {err}  {p.unit}")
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
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def identify(
    recording: Recording,
    *,
    mass: float,
    terms="k1,b1",
    shape: dict | None = None,
    estimator: str = "observer",
    estimator_options: dict | None = None,
    fit_on: str = "samples",
    map_bins=(25, 25),
    map_min_count: int = 3,
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION,
    states: States | None = None,
) -> Identification:
    """Identify the named force components of a joint from a recording.

    Parameters
    ----------
    recording : Recording
        Force plus motion channels.
    mass : float
        Effective mass M [kg].
    terms : str or sequence of str
        Term names (``"k1,b1,k3"``).
    shape : dict, optional
        Fixed values of shape parameters the terms need (``{"x_db": 1e-3}``).
    estimator : str
        State estimator (see :func:`forcestate.estimation.estimate_states`).
    estimator_options : dict, optional
        Passed to the estimator.
    fit_on : str
        ``"samples"`` (every usable sample) or ``"map"`` (one row per non-hole cell).
    map_bins : int or (int, int)
        Grid of the force-state map.
    map_min_count : int
        Cells with fewer samples are holes.
    sign_velocity_fraction : float
        Samples with |x'| below this fraction of max |x'| are left out when a friction
        term is in the model.
    states : States, optional
        Already estimated states (skips estimation).

    Returns
    -------
    Identification
    """
    names = parse_terms(terms)
    mass = float(mass)
    if not np.isfinite(mass) or mass < 0:
        raise InputError(f"mass must be finite and non-negative, got {mass}")
    if fit_on not in ("samples", "map"):
        raise InputError(f"fit_on must be 'samples' or 'map', got '{fit_on}'")
    shape = dict(shape or {})
    missing = [s for s in shape_names(names) if s not in shape]
    if missing:
        raise InputError(
            f"terms need shape parameter(s) {', '.join(missing)}; give them with --shape NAME=VALUE"
        )
    if states is None:
        states = estimate_states(recording, estimator, **(estimator_options or {}))
    ft = transmitted_force(recording.force, states.acceleration, mass)
    used = sample_mask(
        states.velocity,
        names,
        settle_samples=states.settle_samples,
        tail_samples=states.settle_samples if states.estimator == "smoother" else 0,
        sign_velocity_fraction=sign_velocity_fraction,
        velocity_std=states.velocity_std,
    )
    fmap = force_state_map(
        states.displacement[used],
        states.velocity[used],
        ft[used],
        bins=map_bins,
        min_count=map_min_count,
    )
    state = StateData(states.displacement, states.velocity, states.sample_rate)
    columns = design_matrix(names, state, shape)
    if fit_on == "samples":
        fit = fit_linear(columns[used], ft[used], names, n_excluded=int((~used).sum()))
    else:
        design, target, n_holes = map_design(
            fmap, states.displacement[used], states.velocity[used], columns[used], ft[used]
        )
        fit = fit_linear(design, target, names, n_excluded=n_holes, on="map")
    parameters = {
        name: Parameter(name, float(value), unit_of(name))
        for name, value in zip(names, fit.coefficients, strict=True)
    }
    for name, value in shape.items():
        if name not in SHAPE_PARAMETERS:
            raise InputError(f"unknown shape parameter '{name}'")
        parameters[name] = Parameter(name, float(value), unit_of(name), fixed=True)
    model = IdentifiedModel(Parameter("mass", mass, "kg", fixed=True), parameters, names)
    warnings = [*recording.warnings, *states.warnings]
    if fit.rank < len(names):
        warnings.append(
            f"the design is rank deficient ({fit.rank} of {len(names)}): some "
            "terms are not identifiable from these data"
        )
    options = {
        "terms": list(names),
        "estimator": states.estimator,
        "fit_on": fit_on,
        "map_bins": list(np.broadcast_to(map_bins, (2,)).tolist()),
        "map_min_count": map_min_count,
        "sign_velocity_fraction": sign_velocity_fraction,
        "shape": shape,
    }
    return Identification(
        model, fit.statistics, states, ft, fmap, used, recording, options, tuple(warnings)
    )
