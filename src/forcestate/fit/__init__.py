"""Fitting the term library to the transmitted force.

``linear``  scaled linear least squares on samples or on map cells, goodness of fit.
"""

from forcestate.fit.linear import (
    FitStatistics,
    LinearFit,
    fit_linear,
    fit_statistics,
    map_design,
    sample_mask,
)

__all__ = [
    "FitStatistics",
    "LinearFit",
    "fit_linear",
    "fit_statistics",
    "map_design",
    "sample_mask",
]
