"""forcestate: identification of nonlinear structural joints by force-state mapping.

The pipeline (Crawley & O'Donnell, AIAA J. 1987), one module per step::

    excitation   -> simulate (ground truth, sensor model)
    recording    -> estimation (observer, smoother) -> forcemap (F_T, map)
    terms        -> fit (least squares)             -> model / pipeline (Identification)

Nothing runs at import.
"""

from forcestate.errors import ForcestateWarning, InputError
from forcestate.estimation import States, estimate_states
from forcestate.excitation import Excitation, modulated_sine, sine_sweep
from forcestate.forcemap import ForceStateMap, force_state_map, transmitted_force
from forcestate.model import IdentifiedModel, Parameter
from forcestate.pipeline import Identification, __version__, identify
from forcestate.recording import Channel, Recording, Role
from forcestate.simulate import Simulation, measure, simulate
from forcestate.terms import TERMS, StateData, design_matrix, evaluate, parse_terms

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
