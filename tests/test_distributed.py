"""Dask engine on a 2-worker LocalCluster equals the in-memory path (relative 1e-9)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

from forcestate.excitation import modulated_sine  # noqa: E402
from forcestate.pipeline import identify  # noqa: E402
from forcestate.recording import Recording  # noqa: E402
from forcestate.simulate import measure, simulate  # noqa: E402
from forcestate.stream import ArraySource, identify_arrays  # noqa: E402

TERMS = "k1,b1,k3,f_f"


@pytest.fixture(scope="module")
def client():
    from forcestate.stream.distributed import connect

    with connect(None) as connected:  # the CLI's local 2-worker cluster
        yield connected


@pytest.fixture(scope="module")
def recordings():
    out = []
    for seed, amplitude in ((1, 100.0), (2, 80.0)):
        ex = modulated_sine(10.0, amplitude, 30, 1000.0)
        sim = simulate({"k1": 1.0e5, "b1": 20.0, "k3": 3.0e10, "f_f": 5.0}, 0.9, ex.force, 1000.0)
        noise = {"force": 0.01, "acceleration": 0.01, "displacement": 0.01}
        out.append(measure(sim, noise=noise, rng=np.random.default_rng(seed)))
    return out


def _source(rec: Recording) -> ArraySource:
    return ArraySource(rec.sample_rate, rec.force, rec.acceleration, rec.displacement)


def _alone(rec: Recording):
    """The record identified on its own, in memory."""
    arrays = (rec.force, rec.acceleration, rec.displacement)
    return identify_arrays(*arrays, sample_rate=rec.sample_rate, mass=0.9, terms=TERMS)


def test_large_record_in_chunks_equals_in_memory(client, recordings):
    from forcestate.stream.distributed import identify_dask

    rec = recordings[0]
    reference = identify(rec, mass=0.9, terms=TERMS, estimator="observer")
    result = identify_dask(_source(rec), mass=0.9, terms=TERMS, chunk_size=400)
    assert result.options["n_chunks"] == 8
    got = result.model.values()
    for name, value in reference.model.values().items():
        np.testing.assert_allclose(got[name], value, rtol=1e-9, atol=0, err_msg=name)
        np.testing.assert_allclose(
            result.model.parameters[name].stderr,
            reference.model.parameters[name].stderr,
            rtol=1e-9,
            atol=0,
            err_msg=f"stderr {name}",
        )
    np.testing.assert_allclose(
        result.fit.rms_residual, reference.fit.rms_residual, rtol=1e-9, atol=0, err_msg="rms"
    )
    np.testing.assert_array_equal(result.force_map.count, reference.force_map.count)


def test_batch_pools_sufficient_statistics(client, recordings):
    from forcestate.stream.distributed import identify_batch

    batch = identify_batch([_source(r) for r in recordings], mass=0.9, terms=TERMS, chunk_size=700)
    for rec, result in zip(recordings, batch.records, strict=True):
        alone = _alone(rec)
        assert result.model.values() == pytest.approx(alone.model.values(), rel=1e-12)
    assert batch.pooled.n_used == sum(r.fit.n_used for r in batch.records)
    np.testing.assert_allclose(batch.coefficients["k1"], 1.0e5, rtol=0.02, atol=0, err_msg="k1")
    assert "pooled" in batch.summary()


def test_batch_summary_shows_every_records_warnings(client, recordings):
    """The batch summary (what ``forcestate batch`` prints) carries each record's own
    warnings, named by record (before, they were only in the JSON)."""
    from forcestate.stream.distributed import identify_batch

    sources = [_source(r) for r in recordings]
    batch = identify_batch(sources, mass=0.9, terms=TERMS, chunk_size=700, estimator="smoother")
    lines = batch.summary().splitlines()
    assert any(record.warnings for record in batch.records), "the smoother notes its noise levels"
    for number, record in enumerate(batch.records, start=1):
        for message in record.warnings:
            assert f"warning: record {number} ({record.recording.source}): {message}" in lines


def test_smoother_record_streams_serially_and_batches(client, recordings):
    from forcestate.stream.distributed import identify_batch, identify_dask

    rec = recordings[0]
    reference = identify(rec, mass=0.9, terms=TERMS, estimator="smoother", uncertainty=False)
    result = identify_dask(
        _source(rec), mass=0.9, terms=TERMS, chunk_size=400, estimator="smoother"
    )
    assert result.options["estimator"] == "smoother"
    got = result.model.values()
    for name, value in reference.model.values().items():
        np.testing.assert_allclose(got[name], value, rtol=1e-9, atol=0, err_msg=f"dask {name}")
    batch = identify_batch(
        [_source(r) for r in recordings], mass=0.9, terms=TERMS, estimator="smoother"
    )
    got = batch.records[0].model.values()
    for name, value in reference.model.values().items():
        np.testing.assert_allclose(got[name], value, rtol=1e-9, atol=0, err_msg=f"batch {name}")


def test_batch_pools_the_uncertainty_of_every_record(client, recordings):
    """Pooled batch means over both records' batches equal the in-memory batch means of
    the two records end to end (equal lengths: 30 + 30 batches = 60 over the whole)."""
    from forcestate.fit.linear import sample_mask
    from forcestate.fit.uncertainty import batch_means_uncertainty
    from forcestate.stream.distributed import identify_batch
    from forcestate.terms import StateData, design_matrix

    assert recordings[0].n_samples == recordings[1].n_samples
    batch = identify_batch([_source(r) for r in recordings], mass=0.9, terms=TERMS)
    assert batch.uncertainty is not None
    names = tuple(TERMS.split(","))
    coefficients = np.array([batch.coefficients[name] for name in names])
    designs, targets, index, offset = [], [], [], 0
    for rec in recordings:
        ref = identify(rec, mass=0.9, terms=TERMS, estimator="observer", uncertainty=False)
        used = sample_mask(ref.states.velocity, names, settle_samples=ref.states.settle_samples)
        np.testing.assert_array_equal(used, ref.used, err_msg="used samples")
        data = StateData(ref.states.displacement[used], ref.states.velocity[used], 1000.0)
        designs.append(design_matrix(names, data, {}))
        targets.append(ref.transmitted_force[used])
        index.append(offset + np.flatnonzero(used))
        offset += rec.n_samples
    design = np.vstack(designs)
    residual = np.concatenate(targets) - design @ coefficients
    reference = batch_means_uncertainty(
        design,
        residual,
        coefficients,
        names,
        sample_index=np.concatenate(index),
        n_total=offset,
        n_batches=60,
    )
    np.testing.assert_allclose(
        batch.uncertainty.stderr, reference.stderr, rtol=1e-9, atol=0, err_msg="pooled stderr"
    )
    np.testing.assert_allclose(
        batch.uncertainty.critical, reference.critical, rtol=1e-12, atol=0, err_msg="t quantile"
    )
    assert "+-" in batch.summary()
    pooled = batch.to_dict()["pooled"]["parameters"]["k1"]
    assert pooled["ci95"][0] < pooled["value"] < pooled["ci95"][1]
    single = identify_batch([_source(recordings[0])], mass=0.9, terms=TERMS)
    np.testing.assert_allclose(
        single.uncertainty.stderr,
        single.records[0].uncertainty.stderr,
        rtol=1e-9,
        atol=0,
        err_msg="one record pooled alone",
    )


def test_cli_batch_reads_every_format_and_pools(client, recordings, tmp_path, capsys):
    """``forcestate batch``: HDF5 streamed, NPZ read whole, each record in its own task."""
    import json

    h5py = pytest.importorskip("h5py")
    from forcestate.cli import main

    paths = []
    for i, rec in enumerate(recordings):
        path = tmp_path / f"rec{i}.h5"
        with h5py.File(path, "w") as handle:
            handle.attrs["sample_rate"] = rec.sample_rate
            for role in ("force", "acceleration", "displacement"):
                handle.create_dataset(role, data=getattr(rec, role))
        paths.append(str(path))
    npz = tmp_path / "rec2.npz"
    np.savez(
        npz, time=recordings[0].time, **{r.value: c.data for r, c in recordings[0].channels.items()}
    )
    paths.append(str(npz))
    common = ["--mass", "0.9", "--terms", TERMS, "--estimator", "observer", "--quiet"]
    out = tmp_path / "batch.json"
    assert main(["batch", *paths, *common, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["recording"]["source"] for r in data["records"]] == paths
    from forcestate.io import read_recording

    as_read = read_recording(npz)  # the NPZ's rate comes from its time column
    for rec, got in zip([*recordings, as_read], data["records"], strict=True):
        alone = _alone(rec)
        for name, value in alone.model.values().items():
            np.testing.assert_allclose(
                got["parameters"][name]["value"], value, rtol=1e-9, atol=0, err_msg=name
            )
    pooled = data["pooled"]["parameters"]
    assert {"value", "unit", "stderr", "ci95"} <= set(pooled["k1"])
    on_cluster = tmp_path / "cluster.json"
    address = client.scheduler.address
    assert main(["batch", *paths, *common, "--dask", address, "--json", str(on_cluster)]) == 0
    assert json.loads(on_cluster.read_text())["pooled"] == data["pooled"]
    assert main(["batch", *paths, str(tmp_path / "missing.h5"), *common]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.h5" in err[0], err
