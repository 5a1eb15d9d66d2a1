"""Warnings of a fit that rests on too little of the record (:func:`coverage_warnings`):
too few rows for the fitted quantities, a friction velocity floor that keeps a sliver of the
motion, a map fit on a grid so fine that most samples fall in holes."""

from __future__ import annotations

import numpy as np

from forcestate.fit.diagnostics import coverage_warnings
from forcestate.forcemap import force_state_map
from forcestate.pipeline import identify

TERMS = "k1,b1,k3,f_f"


def _coverage(result) -> list[str]:
    keys = ("the fit rests on", "the friction velocity floor", "the fit on the map uses")
    return [w for w in result.warnings if w.startswith(keys)]


def test_default_fits_have_no_coverage_warning(stream_recording):
    for fit_on in ("samples", "map"):
        result = identify(stream_recording, mass=0.9, terms=TERMS, fit_on=fit_on)
        assert _coverage(result) == [], fit_on


def test_a_map_of_mostly_holes_is_reported(stream_recording):
    """200 x 200 bins over 2161 samples: 32 cells of >= 3 samples carry the fit (no warning
    said so; at 1000 x 1000 bins on a 6000-sample record, 10 cells fitted 4 parameters)."""
    result = identify(stream_recording, mass=0.9, terms=TERMS, fit_on="map", map_bins=200)
    notes = _coverage(result)
    assert result.fit.n_used < 40, result.fit.n_used
    assert any(n.startswith(f"the fit rests on {result.fit.n_used} map cells") for n in notes)
    assert any(n.startswith("the fit on the map uses") and "holes" in n for n in notes), notes


def test_a_friction_floor_keeping_a_sliver_of_the_motion_is_reported(stream_recording):
    """sign_velocity_fraction 0.99 keeps the samples at the fastest peaks only."""
    result = identify(stream_recording, mass=0.9, terms=TERMS, sign_velocity_fraction=0.99)
    notes = _coverage(result)
    assert any(n.startswith("the friction velocity floor (0.99 of max |x'|)") for n in notes)
    assert any(n.startswith(f"the fit rests on {result.fit.n_used} samples") for n in notes)


def test_coverage_warnings_thresholds():
    assert coverage_warnings(40, 4, on="samples", n_used=40, n_valid=100, sign_fraction=None) == []
    few = coverage_warnings(39, 4, on="samples", n_used=39, n_valid=100, sign_fraction=None)
    assert len(few) == 1 and "39 samples for 4 fitted quantities" in few[0]
    floor = coverage_warnings(500, 4, on="samples", n_used=99, n_valid=1000, sign_fraction=0.5)
    assert len(floor) == 1 and "keeps 99 of 1000 samples (9.9 %)" in floor[0]
    assert (
        coverage_warnings(500, 4, on="samples", n_used=100, n_valid=1000, sign_fraction=0.5) == []
    )
    rng = np.random.default_rng(0)
    x, v = rng.standard_normal(400), rng.standard_normal(400)
    fine = force_state_map(x, v, x, bins=60, min_count=3)
    mapped = int(fine.count[fine.count >= 3].sum())
    notes = coverage_warnings(
        int((fine.count >= 3).sum()),
        2,
        on="map",
        n_used=400,
        n_valid=400,
        sign_fraction=None,
        fmap=fine,
    )
    assert any(f"holding {mapped} of the 400 mapped samples" in n for n in notes), notes
    coarse = force_state_map(x, v, x, bins=5, min_count=3)
    assert (
        coverage_warnings(25, 2, on="map", n_used=400, n_valid=400, sign_fraction=None, fmap=coarse)
        == []
    )
