"""``--dask`` errors in one line: a malformed address, a bad record on the local cluster
(no worker log on stderr), the local cluster's dashboard port; the smoother under --dask;
negative-coefficient warnings of ``batch`` and of a joint fit."""

from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import warnings

import numpy as np
import pytest

from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.model import PASSIVE_TERMS

pytest.importorskip("dask")
pytest.importorskip("distributed")

FS = 1000.0  # [Hz]
TERMS = "k1,b1,k3,f_f"


def _save(path, rec, force=None, n=None):
    n = rec.n_samples if n is None else n
    np.savez(
        path,
        time=np.arange(n) / rec.sample_rate,
        force=(rec.force if force is None else force)[:n],
        acceleration=rec.acceleration[:n],
        displacement=rec.displacement[:n],
    )
    return str(path)


@pytest.fixture(scope="module")
def records(tmp_path_factory, stream_recording):
    """A good record (conftest's cubic + Coulomb joint), one with a NaN force sample, a
    too-short one and one whose force sign is flipped (negative stiffness): paths by name."""
    rec = stream_recording
    folder = tmp_path_factory.mktemp("dask_errors")
    nan_force = rec.force.copy()
    nan_force[100] = np.nan
    return {
        "rec": _save(folder / "rec.npz", rec),
        "nan": _save(folder / "nan.npz", rec, force=nan_force),
        "short": _save(folder / "short.npz", rec, n=5),
        "flip": _save(folder / "flip.npz", rec, force=-rec.force),
    }


@pytest.mark.parametrize(
    ("address", "problem"),
    [
        ("not an address", "missing port number"),
        ("localhost", "missing port number"),
        ("foo://127.0.0.1:1", "unknown address scheme 'foo'"),
        ("tcp://127.0.0.1:notaport", "invalid literal"),
    ],
)
def test_malformed_address_is_one_input_error_naming_it(address, problem):
    from forcestate.stream.distributed import connect

    with pytest.raises(InputError, match=problem) as caught:
        with connect(address):
            pass
    assert repr(address) in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("command", ["identify", "batch", "memory"])
def test_malformed_address_exits_2_in_one_line(records, capsys, command):
    argv = [command, records["rec"], "--mass", "0.9", "--dask", "localhost"]
    if command != "memory":
        argv += ["--terms", "k1,b1"]
    if command == "memory":
        argv.insert(2, records["rec"])  # memory wants several tests
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) - sum("is the same record" in line for line in err) == 1, err
    assert "not a Dask scheduler address: 'localhost'" in err[-1], err


def _run(*argv):
    return subprocess.run(
        [sys.executable, "-m", "forcestate", *argv], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["batch", "{rec}", "{nan}", "--terms", "k1,b1"], "1 non-finite value(s)"),
        (["batch", "{rec}", "{short}", "--terms", "k1,b1"], "only 5 samples"),
        (["memory", "{rec}", "{nan}"], "1 non-finite value(s)"),
    ],
    ids=["batch-nan", "batch-short", "memory-nan"],
)
def test_bad_record_on_local_cluster_prints_only_the_error(records, argv, message):
    done = _run(*[part.format(**records) for part in argv], "--mass", "0.9", "--dask")
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr  # no "Compute Failed", traceback or worker warning
    assert lines[0].startswith("forcestate: error: ") and message in lines[0], lines[0]


def test_connect_restores_the_distributed_log_levels():
    from forcestate.stream.distributed import connect

    names = ("distributed", "distributed.client", "distributed.worker")
    before = [logging.getLogger(name).level for name in names]
    with connect(None):
        assert logging.getLogger("distributed").getEffectiveLevel() == logging.CRITICAL
        assert logging.getLogger("distributed.worker").getEffectiveLevel() == logging.CRITICAL
    assert [logging.getLogger(name).level for name in names] == before


def test_local_cluster_needs_no_dashboard_port():
    """With 8787 taken, the local cluster starts without a warning, on a loopback port."""
    from forcestate.stream.distributed import connect

    blocker = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        blocker.bind(("", 8787))
        blocker.listen(1)
    except OSError:  # another cluster holds it already: it is taken either way
        pass
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with connect(None) as client:
                server = client.cluster.scheduler.http_server
                address, port = server.address, server.port
        messages = [str(w.message) for w in caught if "already in use" in str(w.message)]
        assert messages == []
        assert address == "127.0.0.1" and port != 8787, (address, port)
    finally:
        blocker.close()


def test_smoother_on_dask_starts_no_cluster_and_says_so(records, capsys, monkeypatch):
    import forcestate.stream.distributed as distributed_module

    def refuse(address):
        raise AssertionError("the smoother started a Dask cluster")

    monkeypatch.setattr(distributed_module, "connect", refuse)
    argv = ["identify", records["rec"], "--mass", "0.9", "--terms", TERMS, "--quiet"]
    assert main([*argv, "--dask"]) == 0
    err = capsys.readouterr().err
    assert "the smoother's forward and backward passes run over the chunks in order" in err


def test_batch_warns_of_negative_coefficients(records, tmp_path, capsys):
    out = tmp_path / "batch.json"
    argv = ["batch", records["flip"], records["rec"], "--mass", "0.9", "--terms", TERMS]
    assert main([*argv, "--json", str(out)]) == 0
    summary = capsys.readouterr().out
    document = json.loads(out.read_text())
    pooled = document["pooled"]
    negative = [n for n, p in pooled["parameters"].items() if p["value"] < 0 and n in PASSIVE_TERMS]
    assert negative, "the flipped record should pull a pooled coefficient below zero"
    assert [w.split(" = ")[0] for w in pooled["warnings"]] == negative
    assert all("is negative" in w for w in pooled["warnings"])
    first = document["records"][0]
    flipped = [n for n, p in first["parameters"].items() if p["value"] < 0 and n in PASSIVE_TERMS]
    assert flipped and all(
        any(w.startswith(f"{name} = ") and "is negative" in w for w in first["warnings"])
        for name in flipped
    ), first["warnings"]
    assert not any("is negative" in w for w in document["records"][1]["warnings"])
    assert f"warning: pooled: {negative[0]} = " in summary, summary
    assert f"warning: record 1 ({records['flip']}): {flipped[0]} = " in summary, summary


def test_joint_fit_warns_of_negative_coefficients(records, tmp_path, capsys):
    out = tmp_path / "joint.json"
    argv = ["identify", records["flip"], records["rec"], "--mass", "0.9", "--terms", "k1,b1"]
    assert main([*argv, "--json", str(out)]) == 0
    summary = capsys.readouterr().out
    document = json.loads(out.read_text())
    negative = [
        n for n, p in document["parameters"].items() if p["value"] < 0 and n in PASSIVE_TERMS
    ]
    assert negative, document["parameters"]
    for name in negative:
        assert any(w.startswith(f"{name} = ") for w in document["warnings"]), document["warnings"]
        assert f"warning: {name} = " in summary, summary


@pytest.mark.parametrize("address", ["localhost", "tcp://127.0.0.1:1"])
def test_a_failed_connection_leaves_the_default_scheduler_alone(address):
    """After a malformed or unreachable address, dask.compute runs as before (a Client that
    fails to start has set itself as the default scheduler already)."""
    import dask

    from forcestate.stream.distributed import connect

    before = dask.config.get("scheduler", None)
    with pytest.raises(InputError):
        with connect(address):
            pass
    assert dask.config.get("scheduler", None) == before
    assert dask.compute(dask.delayed(sum)([1, 2]))[0] == 3
