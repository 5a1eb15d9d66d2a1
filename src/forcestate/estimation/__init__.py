"""State estimation: the full state (x, x', x'') from partial measurements.

``observer``  the paper's causal estimation filter (Eqs. 7-11, A7-A9): driven by the
              measured acceleration, corrected by the measured displacement (and velocity).
The dispatcher :func:`estimate_states` picks the estimator and the channels from the
recording; gain design (``*_gains``) is kept apart from application (``run_*``).
"""

from forcestate.estimation.observer import ObserverGains, observer_gains, run_observer
from forcestate.estimation.states import ESTIMATORS, States, estimate_states

__all__ = [
    "ESTIMATORS",
    "ObserverGains",
    "States",
    "estimate_states",
    "observer_gains",
    "run_observer",
]
