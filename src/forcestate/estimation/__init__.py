"""State estimation: the full state (x, x', x'') from partial measurements.

``observer``  the paper's causal estimation filter (Eqs. 7-11, A7-A9): driven by the
              measured acceleration, corrected by the measured displacement (and velocity).
``smoother``  a steady-state Kalman filter and RTS smoother on a kinematic model, from any
              non-empty set of displacement, velocity and acceleration channels.
The dispatcher :func:`estimate_states` picks the estimator and the channels from the
recording; gain design (``*_gains``) is kept apart from application (``run_*``).
"""

from forcestate.estimation.observer import ObserverGains, observer_gains, run_observer
from forcestate.estimation.smoother import (
    SmootherGains,
    design_smoother,
    run_smoother,
    smooth_chunks,
    smoother_gains,
)
from forcestate.estimation.states import ESTIMATORS, States, estimate_states

__all__ = [
    "ESTIMATORS",
    "ObserverGains",
    "SmootherGains",
    "States",
    "design_smoother",
    "estimate_states",
    "observer_gains",
    "run_observer",
    "run_smoother",
    "smooth_chunks",
    "smoother_gains",
]
