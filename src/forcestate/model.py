"""Identified models: parameters with units, evaluation, serialisation."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.terms import SHAPE_PARAMETERS, StateData, evaluate, split_parameters, unit_of


@dataclass(frozen=True)
class Parameter:
    """One identified quantity.

    Attributes
    ----------
    name : str
        Term, shape-parameter name, or ``mass``.
    value : float
        Value in SI units.
    unit : str
        SI unit.
    stderr : float or None
        Standard error, when estimated.
    ci95 : tuple of float or None
        95 % confidence interval (low, high), when estimated.
    fixed : bool
        True when the value was given, not identified (e.g. a known mass).
    """

    name: str
    value: float
    unit: str
    stderr: float | None = None
    ci95: tuple | None = None
    fixed: bool = False

    def to_dict(self) -> dict:
        out = {"value": self.value, "unit": self.unit}
        if self.stderr is not None:
            out["stderr"] = self.stderr
        if self.ci95 is not None:
            out["ci95"] = [float(self.ci95[0]), float(self.ci95[1])]
        if self.fixed:
            out["fixed"] = True
        return out

    @classmethod
    def from_dict(cls, name: str, data: dict) -> Parameter:
        try:
            value = float(data["value"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"parameter '{name}' has no numeric 'value'") from None
        ci = data.get("ci95")
        return cls(
            name,
            value,
            data.get("unit", unit_of(name)),
            data.get("stderr"),
            tuple(ci) if ci is not None else None,
            bool(data.get("fixed", False)),
        )


@dataclass(frozen=True)
class IdentifiedModel:
    """A joint model M x'' + F_T(x, x') = F with named terms.

    Attributes
    ----------
    mass : Parameter
        Effective mass M [kg].
    parameters : dict of str to Parameter
        Coefficients and shape parameters by name.
    terms : tuple of str
        Term names in the model, in fit order.
    """

    mass: Parameter
    parameters: dict = field(default_factory=dict)
    terms: tuple = ()

    def values(self) -> dict:
        """Coefficients and shape parameters as plain floats by name."""
        return {name: p.value for name, p in self.parameters.items()}

    def transmitted_force(self, displacement, velocity, sample_rate: float | None = None):
        """Model F_T [N] on given states, shape (n_samples,)."""
        state = StateData(np.asarray(displacement, float), np.asarray(velocity, float), sample_rate)
        return evaluate(self.values(), state)

    def applied_force(self, displacement, velocity, acceleration, sample_rate=None):
        """Model F = M x'' + F_T [N], shape (n_samples,)."""
        return self.mass.value * np.asarray(acceleration, float) + self.transmitted_force(
            displacement, velocity, sample_rate
        )

    def to_dict(self) -> dict:
        return {
            "mass": self.mass.to_dict(),
            "parameters": {name: p.to_dict() for name, p in self.parameters.items()},
            "terms": list(self.terms),
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str | None = None) -> IdentifiedModel:
        """Rebuild a model from the JSON written by ``identify``."""
        try:
            mass = Parameter.from_dict("mass", data["mass"])
            raw = data["parameters"]
            terms = tuple(data.get("terms", [n for n in raw if n not in SHAPE_PARAMETERS]))
        except (KeyError, TypeError):
            raise InputError(
                "not a forcestate model (needs 'mass' and 'parameters')", source=source
            ) from None
        parameters = {name: Parameter.from_dict(name, value) for name, value in raw.items()}
        split_parameters({name: p.value for name, p in parameters.items()})
        return cls(mass, parameters, terms)
