"""Shared fixtures and the location of the public benchmark data."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# The property tests draw the same examples on every run (``make test`` and CI are
# reproducible); ``HYPOTHESIS_PROFILE=explore make test`` draws new ones (``make fuzz``).
settings.register_profile("reproducible", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """The benchmark data folder; skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"benchmark data folder {SHARED_DATA} is absent")
    return SHARED_DATA


@pytest.fixture(scope="session")
def stream_recording():
    """The streamed engines' shared record: the cubic + Coulomb joint (k1 1e5 N/m, b1 20
    N s/m, k3 3e10 N/m^3, f_f 5 N, M 0.9 kg) under a 10 Hz modulated sine, 3001 samples at
    1 kHz, with 1 % noise on force, acceleration and displacement (seed 3)."""
    from forcestate.excitation import modulated_sine
    from forcestate.simulate import measure, simulate

    truth = {"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}
    ex = modulated_sine(10.0, 100.0, 30, 1000.0)
    sim = simulate(truth, 0.9, ex.force, ex.sample_rate)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    return measure(sim, noise=noise, rng=np.random.default_rng(3))
