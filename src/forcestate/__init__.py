"""forcestate: identification of nonlinear structural joints by force-state mapping.

The pipeline (Crawley & O'Donnell, AIAA J. 1987), one module per step::

    excitation   -> simulate (ground truth, sensor model)
    recording    -> estimation (observer, smoother) -> forcemap (F_T, map)
    terms        -> fit (least squares)             -> model / pipeline (Identification)

Nothing runs at import, and the import is light: each public name is imported from its
module on first use (PEP 562), so ``import forcestate`` and ``forcestate --version`` do
not load scipy or numba.
"""

from __future__ import annotations

import importlib
import sys
import types

from forcestate.errors import ForcestateWarning, InputError
from forcestate.version import __version__

_HOME = {
    "TERMS": "forcestate.terms",
    "Channel": "forcestate.recording",
    "Excitation": "forcestate.excitation",
    "ForceStateMap": "forcestate.forcemap",
    "Identification": "forcestate.pipeline",
    "IdentifiedModel": "forcestate.model",
    "Parameter": "forcestate.model",
    "Recording": "forcestate.recording",
    "Role": "forcestate.recording",
    "Simulation": "forcestate.simulate",
    "StateData": "forcestate.terms",
    "States": "forcestate.estimation",
    "design_matrix": "forcestate.terms",
    "estimate_states": "forcestate.estimation",
    "evaluate": "forcestate.terms",
    "force_state_map": "forcestate.forcemap",
    "identify": "forcestate.pipeline",
    "measure": "forcestate.simulate",
    "modulated_sine": "forcestate.excitation",
    "parse_terms": "forcestate.terms",
    "simulate": "forcestate.simulate",
    "sine_sweep": "forcestate.excitation",
    "transmitted_force": "forcestate.forcemap",
}

__all__ = [
    "TERMS",
    "Channel",
    "Excitation",
    "ForceStateMap",
    "ForcestateWarning",
    "Identification",
    "IdentifiedModel",
    "InputError",
    "Parameter",
    "Recording",
    "Role",
    "Simulation",
    "StateData",
    "States",
    "__version__",
    "design_matrix",
    "estimate_states",
    "evaluate",
    "force_state_map",
    "identify",
    "measure",
    "modulated_sine",
    "parse_terms",
    "simulate",
    "sine_sweep",
    "transmitted_force",
]


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    home = _HOME.get(name)
    if home is None:  # a subpackage (forcestate.stream, forcestate.plots, ...)
        try:
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as error:
            if error.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list:
    return sorted({*globals(), *_HOME})


class _Package(types.ModuleType):
    """The package module: importing the module ``forcestate.simulate`` binds the public
    function ``forcestate.simulate``, not the module, as the package attribute."""

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and _HOME.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
