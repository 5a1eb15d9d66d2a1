"""A fit on the map gives the in-memory intervals on Dask too (2-worker LocalCluster)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

from forcestate.excitation import modulated_sine  # noqa: E402
from forcestate.pipeline import identify  # noqa: E402
from forcestate.simulate import measure, simulate  # noqa: E402
from forcestate.stream import ArraySource  # noqa: E402

TERMS = "k1,b1,k3,f_f"


def test_dask_map_fit_reports_the_in_memory_intervals():
    from forcestate.stream.distributed import identify_dask

    ex = modulated_sine(10.0, 100.0, 30, 1000.0)
    sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, 0.9, ex.force, 1000.0)
    noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
    rec = measure(sim, noise=noise, rng=np.random.default_rng(5))
    reference = identify(rec, mass=0.9, terms=TERMS, fit_on="map", estimator="observer")
    source = ArraySource(rec.sample_rate, rec.force, rec.acceleration, rec.displacement)
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    )
    with cluster, distributed.Client(cluster):
        result = identify_dask(source, mass=0.9, terms=TERMS, fit_on="map", chunk_size=400)
    assert result.options["engine"] == "dask"
    assert reference.uncertainty is not None and result.uncertainty is not None
    assert result.uncertainty.method == reference.uncertainty.method
    for name in TERMS.split(","):
        ref, got = reference.model.parameters[name], result.model.parameters[name]
        np.testing.assert_allclose(got.value, ref.value, rtol=1e-9, atol=0, err_msg=name)
        np.testing.assert_allclose(
            got.stderr, ref.stderr, rtol=1e-9, atol=0, err_msg=f"dask map stderr {name}"
        )
        np.testing.assert_allclose(
            got.ci95, ref.ci95, rtol=1e-9, atol=0, err_msg=f"dask map ci95 {name}"
        )
