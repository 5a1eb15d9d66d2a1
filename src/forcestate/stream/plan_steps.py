"""The option checks of a streamed plan (:func:`forcestate.stream.plan_identification`).

Each step checks one group of options, in the order the plan checks them (so a call with
several bad options is refused for the same one), and returns them in the form
:class:`forcestate.stream.chunked.StreamPlan` holds.  Imports go one way: ``chunked``
calls these steps, which know nothing of the plan.
"""

from __future__ import annotations

import numpy as np

from forcestate.errors import InputError
from forcestate.model import checked_shapes
from forcestate.stream.source import _codes
from forcestate.terms import get_term, parse_terms, shape_names

__all__ = ["checked_chunks", "checked_mass", "checked_model_options", "map_and_sign_fields"]


def checked_mass(mass, fit_mass: bool) -> float:
    """The given mass M [kg] as a float (0 when it is fitted), or InputError."""
    if fit_mass:
        if mass is not None:
            raise InputError("give either a fixed mass or fit_mass, not both")
        return 0.0
    if mass is None:
        raise InputError("a mass is needed (mass=M [kg], or fit_mass=True to identify it)")
    try:
        mass = float(mass)
    except (TypeError, ValueError):
        raise InputError(f"mass must be a number [kg], got {mass!r}") from None
    if not np.isfinite(mass) or mass < 0:
        raise InputError(f"mass must be finite and non-negative, got {mass}")
    return mass


def checked_model_options(
    terms, shape: dict | None, mass, *, fit_mass: bool, fit_on: str, mass_uncertainty
) -> tuple:
    """The terms, their shape parameters, the mass and the fit's options, checked.

    Parameters
    ----------
    terms : str or sequence of str
        Term names, each supported by the streaming path's compiled bases.
    shape : dict or None
        Fixed shape parameters; every one the terms need must be given.
    mass : float or None
        M [kg] (None with ``fit_mass``).
    fit_mass, fit_on, mass_uncertainty
        As :func:`forcestate.stream.plan_identification`.

    Returns
    -------
    names : tuple of str
    shape : dict of str to float
    mass : float
        M [kg] (0 when fitted).
    mass_uncertainty : float
        Relative uncertainty of the mass [-].
    """
    names = parse_terms(terms)
    _codes(names)
    mass = checked_mass(mass, fit_mass)
    if fit_on not in ("samples", "map"):
        raise InputError(f"fit_on must be 'samples' or 'map', got '{fit_on}'")
    mass_uncertainty = float(mass_uncertainty)
    if not (np.isfinite(mass_uncertainty) and mass_uncertainty >= 0):
        raise InputError(f"mass_uncertainty must be finite and >= 0, got {mass_uncertainty}")
    shape = checked_shapes(shape, names)
    missing = [s for s in shape_names(names) if s not in shape]
    if missing:
        raise InputError(
            f"terms need shape parameter(s) {', '.join(missing)}; give them with --shape NAME=VALUE"
        )
    return names, shape, mass, mass_uncertainty


def checked_chunks(source, chunk_size) -> tuple:
    """The chunk size [samples] as an int and the chunks' sample ranges (start, stop) over
    the record ``source``; InputError for a chunk or a record under 16 samples."""
    chunk_size = int(chunk_size)
    if chunk_size < 16:
        raise InputError(f"chunk size must be at least 16 samples, got {chunk_size}")
    n = source.n_samples
    if n < 16:
        raise InputError(f"only {n} samples; at least 16 are needed", source=source.name)
    return chunk_size, tuple((s, min(s + chunk_size, n)) for s in range(0, n, chunk_size))


def map_and_sign_fields(names, map_bins, map_min_count, sign_velocity_fraction) -> dict:
    """The plan's map grid and friction-threshold fields, checked.

    Returns
    -------
    dict
        ``sign_fraction`` (the fraction of max |x'| [-], None when no term of ``names``
        uses sign(x')), ``sign_velocity_fraction`` (as given), ``map_bins`` (cells per
        axis) and ``map_min_count`` (samples of a cell that is not a hole).
    """
    if int(map_min_count) < 1:
        raise InputError(f"min_count must be at least 1, got {map_min_count}")
    sign = any(get_term(name).uses_sign for name in names)
    if sign and not 0.0 <= sign_velocity_fraction < 1.0:
        raise InputError("sign_velocity_fraction must be in [0, 1)")
    bins = tuple(int(b) for b in np.broadcast_to(map_bins, (2,)))
    return {
        "sign_fraction": float(sign_velocity_fraction) if sign else None,
        "sign_velocity_fraction": float(sign_velocity_fraction),
        "map_bins": bins,
        "map_min_count": int(map_min_count),
    }
