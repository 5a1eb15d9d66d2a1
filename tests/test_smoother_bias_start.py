"""The jerk search's warm start of the bias-pole placement (smoother_gains(_bias_start=...))."""

from __future__ import annotations

import numpy as np

from forcestate.estimation.smoother_design import smoother_gains

FS = 2000.0
NOISE = {"displacement": 1e-5, "acceleration": 1e-2}
BIAS_FREQUENCY = 0.5


def _slowest_rate(gains) -> float:
    """Decay rate [rad/sample] of the slowest pole of the forward filter."""
    poles = np.linalg.eigvals(gains.transition - gains.kalman_gain @ gains.observation)
    return float(-np.log(np.max(np.abs(poles))))


def test_warm_started_placement_meets_the_same_criterion_as_the_cold_one():
    q_near, q = 1e2, 1e2 * 10**0.1
    near = smoother_gains(FS, NOISE, q_near, bias_frequency=BIAS_FREQUENCY)
    cold = smoother_gains(FS, NOISE, q, bias_frequency=BIAS_FREQUENCY)
    warm = smoother_gains(
        FS, NOISE, q, bias_frequency=BIAS_FREQUENCY, _bias_start=near._modal["q_bias"]
    )
    wb = 2.0 * np.pi * BIAS_FREQUENCY / FS
    for gains, label in ((cold, "cold"), (warm, "warm")):
        np.testing.assert_allclose(
            _slowest_rate(gains), wb, rtol=2e-2, err_msg=f"{label} start: slowest pole"
        )
    for name in ("displacement", "velocity", "acceleration"):
        np.testing.assert_allclose(
            warm.std[name], cold.std[name], rtol=1e-3, err_msg=f"smoothed std of {name}"
        )
