"""Identified models: parameters with units, evaluation, serialisation."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.terms import SHAPE_PARAMETERS, TERMS, StateData, evaluate, shape_names, unit_of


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
    ci95: tuple[float, float] | None = None
    fixed: bool = False

    def to_dict(self) -> dict:
        """The JSON entry; a non-finite stderr or interval (a parameter the data do not
        identify, :mod:`forcestate.fit.uncertainty`) is left out, as one not estimated."""
        out = {"value": self.value, "unit": self.unit}
        if self.stderr is not None and np.isfinite(self.stderr):
            out["stderr"] = self.stderr
        if self.ci95 is not None and np.all(np.isfinite(self.ci95)):
            out["ci95"] = [float(self.ci95[0]), float(self.ci95[1])]
        if self.fixed:
            out["fixed"] = True
        return out

    @classmethod
    def from_dict(cls, name: str, data: dict, *, source: str | None = None) -> Parameter:
        """A parameter from its JSON entry, checked field by field (see :func:`check_model`)."""
        field_name = f"parameters.{name}" if name != "mass" else "mass"
        if not isinstance(data, dict):
            raise InputError(f"'{field_name}' must be an object with a 'value'", source=source)
        value = _finite(data.get("value"), f"{field_name}.value", source)
        unit = data.get("unit", unit_of(name))
        if not isinstance(unit, str):
            raise InputError(f"'{field_name}.unit' must be a string", source=source)
        stderr = data.get("stderr")
        if stderr is not None:
            stderr = _finite(stderr, f"{field_name}.stderr", source)
            if stderr < 0:
                raise InputError(f"'{field_name}.stderr' is negative", source=source)
        ci = data.get("ci95")
        if ci is not None:
            if not isinstance(ci, (list, tuple)) or len(ci) != 2:
                raise InputError(f"'{field_name}.ci95' must be [low, high]", source=source)
            ci = tuple(_finite(v, f"{field_name}.ci95", source) for v in ci)
        fixed = data.get("fixed", False)
        if not isinstance(fixed, bool):
            raise InputError(f"'{field_name}.fixed' must be true or false", source=source)
        return cls(name, value, unit, stderr, ci, fixed)


def _finite(value, field_name: str, source) -> float:
    """A JSON number that is finite (bools, strings, null, NaN and inf refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"'{field_name}' must be a number, got {value!r:.40}", source=source)
    value = float(value)
    if not np.isfinite(value):
        raise InputError(f"'{field_name}' must be finite, got {value}", source=source)
    return value


def check_shape_value(name: str, value: float, source=None) -> float:
    """A shape parameter in its physical range (``ShapeParameter.domain`` in the registry)."""
    spec = SHAPE_PARAMETERS.get(name)
    domain = spec.domain if spec is not None else "non-negative"
    bound = {"positive": "> 0", "non-negative": ">= 0", "real": "finite"}[domain]
    outside = (domain == "positive" and value <= 0) or (domain == "non-negative" and value < 0)
    if not np.isfinite(value) or outside:
        unit = spec.unit if spec is not None else ""
        raise InputError(
            f"shape parameter '{name}' must be {bound} {unit}, got {value}", source=source
        )
    return value


def checked_shapes(shape: dict | None, names, *, source=None) -> dict:
    """Given shape parameters as floats, each known, in its physical range and used by one
    of the terms ``names`` (the candidate library for a term selection); else InputError."""
    out = {}
    needed = shape_names(names)
    for name, value in (shape or {}).items():
        if name not in SHAPE_PARAMETERS:
            raise InputError(
                f"unknown shape parameter '{name}'; valid: {', '.join(SHAPE_PARAMETERS)}",
                source=source,
            )
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise InputError(
                f"shape parameter '{name}' must be a number, got {value!r}", source=source
            ) from None
        out[name] = check_shape_value(name, number, source=source)
        if name not in needed:
            users = [t for t, spec in TERMS.items() if name in spec.shape]
            raise InputError(
                f"shape parameter '{name}' is given but no fitted term uses it "
                f"(it shapes {', '.join(users)})",
                source=source,
            )
    return out


def _check_ranges(saved: dict, source) -> None:
    """The optional ``options`` and ``map`` entries that ``reconstruct`` reads."""
    options = saved.get("options")
    if options is not None:
        if not isinstance(options, dict):
            raise InputError("'options' must be an object", source=source)
        estimator = options.get("estimator")
        if estimator is not None and estimator not in ESTIMATOR_NAMES:
            raise InputError(
                f"'options.estimator' must be one of {', '.join(ESTIMATOR_NAMES)}", source=source
            )
    ranges = saved.get("map")
    if ranges is None:
        return
    if not isinstance(ranges, dict):
        raise InputError("'map' must be an object", source=source)
    for key in ("displacement_range", "velocity_range"):
        span = ranges.get(key)
        if span is None:
            continue
        span = span.get("value") if isinstance(span, dict) else span
        if not isinstance(span, (list, tuple)) or len(span) != 2:
            raise InputError(f"'map.{key}' must be [low, high]", source=source)
        low, high = (_finite(v, f"map.{key}", source) for v in span)
        if low > high:
            raise InputError(f"'map.{key}' has low > high", source=source)


ESTIMATOR_NAMES = ("smoother", "observer", "none", "spectral")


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
    parameters: dict[str, Parameter] = field(default_factory=dict)
    terms: tuple[str, ...] = ()

    def values(self) -> dict:
        """Coefficients and shape parameters as plain floats by name."""
        return {name: p.value for name, p in self.parameters.items()}

    def table_lines(self) -> list[str]:
        """The parameter table of a summary: name, value, stderr (or ``fixed``), 95 %
        interval and unit, the mass first."""
        lines = [f"{'parameter':<10} {'value':>14} {'stderr':>11} {'95 % interval':>27}  unit"]
        for p in (self.mass, *self.parameters.values()):
            fixed = "fixed" if p.fixed else ""
            err = f"{p.stderr:11.4g}" if p.stderr is not None else f"{fixed:>11}"
            ci = f"[{p.ci95[0]:.6g}, {p.ci95[1]:.6g}]" if p.ci95 is not None else ""
            lines.append(f"{p.name:<10} {p.value:14.6g} {err} {ci:>27}  {p.unit}")
        return lines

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
        """Rebuild a model from the JSON written by ``identify``, validating its schema.

        Raises
        ------
        InputError
            One line naming ``source`` and the field: not an object, a missing or
            non-finite value, an unknown term, a missing shape parameter, a mass <= 0.
        """
        if not isinstance(data, dict) or "mass" not in data or "parameters" not in data:
            raise InputError(
                "not a forcestate model (needs 'mass' and 'parameters')", source=source
            )
        mass = Parameter.from_dict("mass", data["mass"], source=source)
        if mass.value <= 0:
            raise InputError(f"'mass.value' must be > 0 kg, got {mass.value}", source=source)
        raw = data["parameters"]
        if not isinstance(raw, dict):
            raise InputError("'parameters' must be an object of name: {value, unit}", source=source)
        known = (*TERMS, *SHAPE_PARAMETERS)
        for name in raw:
            if name not in known:
                raise InputError(
                    f"'parameters' has unknown name '{name}'; valid: {', '.join(known)}",
                    source=source,
                )
        parameters = {
            name: Parameter.from_dict(name, value, source=source) for name, value in raw.items()
        }
        terms = data.get("terms", [n for n in raw if n not in SHAPE_PARAMETERS])
        if not isinstance(terms, list) or not all(isinstance(t, str) for t in terms):
            raise InputError("'terms' must be a list of term names", source=source)
        for name in terms:
            if name not in TERMS or name not in parameters:
                raise InputError(f"'terms' lists '{name}', which has no coefficient", source=source)
        for name in shape_names([n for n in parameters if n in TERMS]):
            if name not in parameters:
                raise InputError(
                    f"'parameters.{name}' (a shape parameter) is missing", source=source
                )
            check_shape_value(name, parameters[name].value, source=source)
        _check_ranges(data, source)
        return cls(mass, parameters, tuple(terms))


def load_model(path) -> tuple:
    """Read and validate a model JSON (bounded, regular files only).

    Parameters
    ----------
    path : str or Path
        A JSON file written by ``identify --json``.

    Returns
    -------
    (IdentifiedModel, dict)
        The model and the whole parsed document (``options``, ``map`` checked).
    """
    from forcestate.io.files import read_json_file

    saved = read_json_file(path, what="model")
    return IdentifiedModel.from_dict(saved, source=str(path)), saved


PASSIVE_TERMS = ("k1", "b1", "b_db", "k_db", "f_f", "f_f_pos", "f_f_neg")


def passivity_warnings(model: IdentifiedModel) -> list:
    """A warning for each stiffness, damping or friction of a passive joint below zero.

    A negative linear stiffness or damping (or friction level) is what a force
    channel of the wrong sign (a negative sensitivity, ``sign = -1`` forgotten) gives.
    """
    out = []
    for name in PASSIVE_TERMS:
        parameter = model.parameters.get(name)
        if parameter is not None and parameter.value < 0:
            out.append(
                f"{name} = {parameter.value:.4g} {parameter.unit} is negative: implausible for a "
                "passive joint (a force or motion channel of the wrong sign or sensitivity?)"
            )
    return out


def without_passivity_warnings(warnings, model: IdentifiedModel) -> tuple:
    """``warnings`` less the :func:`passivity_warnings` of ``model``.

    For a result derived from another with a new model (the displacement objective's
    refit, a joint fit's per-record view): the warnings about the old model's signs no
    longer apply, and the new model's are added where the new result is built.
    """
    stale = set(passivity_warnings(model))
    return tuple(message for message in warnings if message not in stale)
