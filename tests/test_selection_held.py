"""Shape values given to the term selection are held, never searched (``--terms auto
--shape NAME=VALUE``; before, the search asked for a range it was not given)."""

from __future__ import annotations

import numpy as np

from forcestate.fit.scorer import _Scorer
from forcestate.terms import StateData, design_matrix

X_DB = 2e-4  # [m]


def _rows(n=4000, seed=5):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    x = 1e-3 * np.sin(2 * np.pi * 7 * t) + 1e-5 * rng.standard_normal(n)
    v = np.gradient(x, t)
    state = StateData(x, v, 1000.0)
    target = design_matrix(("k1", "k_db"), state, {"x_db": X_DB}) @ [1e5, 3e5]
    return state, target + 0.1 * rng.standard_normal(n)


def test_a_held_shape_value_is_not_searched_and_gives_the_fit_at_that_value():
    state, target = _rows()
    library = ("k1", "b1", "k_db")

    def build(names, shape):
        return design_matrix(names, state, {**shape, "x_db": X_DB})

    scorer = _Scorer(build, target, None, {}, library)  # no range: x_db held
    scorer.held = {"x_db": X_DB}
    rss, shape, _ = scorer.fit(("k1", "k_db"), {}, search=["x_db"])
    assert shape == {"x_db": X_DB}
    design = design_matrix(("k1", "k_db"), state, {"x_db": X_DB})
    _, expected, _, _ = np.linalg.lstsq(design, target, rcond=None)
    np.testing.assert_allclose(
        rss, expected[0], rtol=1e-9, atol=0, err_msg="RSS [N^2] at the held x_db"
    )


def test_a_held_shape_value_is_not_counted_as_a_fitted_quantity_in_the_bic():
    """k of the BIC counts the searched shape parameters only: a value the user gave is
    not fitted (before, ``--shape x_db=...`` still paid log(n_eff) for x_db)."""
    from forcestate.fit.selection import _count

    assert _count(("k1", "k_db"), False) == 3, "k1, k_db and the searched x_db"
    assert _count(("k1", "k_db"), False, held=("x_db",)) == 2, "x_db given: not fitted"
    assert _count(("k1", "k_db"), True, held=("x_db",)) == 3, "plus the fitted mass"
    assert _count(("k1", "b1"), False, held=("x_db",)) == 2, "a held value of no term"
