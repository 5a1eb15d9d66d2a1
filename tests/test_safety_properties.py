"""Property-based safety (hypothesis): the CLI's options, the model JSON and every reader.

Whatever the values, a run exits 0 or 2 with one error line and no traceback, writes
nothing when it fails and leaves an earlier output intact; a model file either loads
into a model with finite values and a positive mass or is refused with an InputError
naming the file; a reader either returns a Recording or raises an InputError.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forcestate.errors import InputError
from forcestate.io import read_recording
from forcestate.model import IdentifiedModel
from safety_support import assert_clean, run_cli, snapshot, write_all_formats

SETTINGS = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
ODD_NUMBERS = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "0", "-0", "-1", "1e308", "1e-320", "abc", "", "1,2"]),
    st.floats(allow_nan=False, allow_infinity=False, width=32).map(repr),
    st.integers(-(10**12), 10**12).map(str),
)


@functools.lru_cache(maxsize=1)
def lab() -> Path:
    """Records in every format and a model, made once per session."""
    folder = Path(tempfile.mkdtemp(prefix="forcestate-safety-"))
    write_all_formats(folder)
    argv = ["identify", folder / "rec.csv", "--mass", "1", "--terms", "k1,b1", "--estimator"]
    assert run_cli([*argv, "observer", "--json", folder / "model.json", "--quiet"])[0] == 0
    return folder


def _check_run(argv, tmp: Path, earlier: str = "r.json") -> int:
    """Run with an earlier output in place; assert the invariants; return the exit code."""
    earlier = tmp / earlier
    earlier.write_text("an earlier result")
    before = snapshot(tmp)
    code, _, err, numeric = run_cli(argv)
    assert_clean(code, err, numeric, where=" ".join(map(str, argv)))
    if code == 2:
        assert snapshot(tmp) == before, f"a failed run changed its folder: {argv}"
    return code


def _fresh() -> Path:
    return Path(tempfile.mkdtemp(prefix="forcestate-run-"))


@SETTINGS
@given(
    option=st.sampled_from(
        ["--bins", "--mass", "--sign-velocity-fraction", "--sample-rate", "--chunk-size"]
    ),
    value=ODD_NUMBERS,
    gains=st.one_of(st.none(), st.lists(ODD_NUMBERS, min_size=1, max_size=4).map(",".join)),
    shape=st.one_of(st.none(), ODD_NUMBERS.map(lambda v: f"x_db={v}")),
)
def test_identify_options(option, value, gains, shape):
    tmp = _fresh()
    try:
        argv = ["identify", lab() / "rec.csv", "--mass", "1", "--terms", "k1,b1", "--estimator"]
        argv += ["observer", option, value, "--json", tmp / "r.json", "--quiet"]
        if gains is not None:
            argv += ["--observer-gains", gains]
        if shape is not None:
            argv[4] = "k1,b1,k_db"
            argv += ["--shape", shape]
        if _check_run(argv, tmp) == 0:
            assert json.loads((tmp / "r.json").read_text())["parameters"]
    finally:
        shutil.rmtree(tmp)


@SETTINGS
@given(mass=ODD_NUMBERS, stiffness=ODD_NUMBERS, displacement=ODD_NUMBERS, out=st.booleans())
def test_plan_options(mass, stiffness, displacement, out):
    tmp = _fresh()
    try:
        argv = ["plan", "--mass", mass, "--stiffness", stiffness]
        argv += ["--max-displacement", displacement, "--quiet"]
        argv += ["--json", tmp / "r.json"] if out else []
        _check_run(argv, tmp)
    finally:
        shutil.rmtree(tmp)


@SETTINGS
@given(
    option=st.sampled_from(
        ["--cycles", "--frequency", "--amplitude", "--sample-rate", "--noise", "--resolution",
         "--friction-velocity", "--bias", "--sweep-start", "--seed", "--mass"]
    ),
    value=ODD_NUMBERS,
    term=st.one_of(st.just("k1=4000"), ODD_NUMBERS.map(lambda v: f"k3={v}")),
    suffix=st.sampled_from([".csv", ".npz", ".h5", ".json", ""]),
)  # fmt: skip
def test_simulate_options(option, value, term, suffix):
    tmp = _fresh()
    try:
        argv = ["simulate", "--mass", "1", "--term", term, "--frequency", "10", "--amplitude"]
        argv += ["10", "--cycles", "4", "--sample-rate", "400", option, value, "--quiet"]
        _check_run([*argv, "--out", tmp / f"s{suffix}"], tmp, earlier=f"s{suffix}")
    finally:
        shutil.rmtree(tmp)


JSON = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.floats(),
        st.integers(-(10**20), 10**20),
        st.text(max_size=8),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _paths(document, prefix=()):
    yield prefix
    if isinstance(document, dict):
        for key, value in document.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(document, list):
        for index, value in enumerate(document):
            yield from _paths(value, (*prefix, index))


def _mutated(document, where: int, value, drop: bool):
    out = copy.deepcopy(document)
    paths = [p for p in _paths(out) if p]
    path = paths[where % len(paths)]
    parent = out
    for key in path[:-1]:
        parent = parent[key]
    if drop and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return out


@settings(max_examples=300, deadline=None)
@given(where=st.integers(0, 10**6), value=JSON, drop=st.booleans())
def test_model_json_loads_valid_or_refuses_naming_the_file(where, value, drop):
    saved = json.loads((lab() / "model.json").read_text())
    document = _mutated(saved, where, value, drop)
    try:
        model = IdentifiedModel.from_dict(document, source="m.json")
    except InputError as exc:
        assert str(exc).startswith("m.json: ") and "\n" not in str(exc), str(exc)
        return
    assert model.mass.value > 0
    assert all(math.isfinite(p.value) for p in model.parameters.values())
    assert set(model.terms) <= set(model.parameters)


@SETTINGS
@given(where=st.integers(0, 10**6), value=JSON, drop=st.booleans())
def test_reconstruct_with_a_mutated_model(where, value, drop):
    tmp = _fresh()
    try:
        saved = json.loads((lab() / "model.json").read_text())
        (tmp / "m.json").write_text(json.dumps(_mutated(saved, where, value, drop)))
        argv = ["reconstruct", tmp / "m.json", lab() / "rec.csv", "--estimator", "observer"]
        _check_run([*argv, "--json", tmp / "r.json", "--quiet"], tmp)
    finally:
        shutil.rmtree(tmp)


FORMATS = ("csv", "npz", "h5", "mat", "uff", "tdms")


@settings(max_examples=120, deadline=None)
@given(
    fmt=st.sampled_from(FORMATS),
    cut=st.floats(0, 1),
    at=st.floats(0, 1),
    junk=st.binary(min_size=0, max_size=64),
)
def test_every_reader_returns_or_refuses(fmt, cut, at, junk):
    data = (lab() / f"rec.{fmt}").read_bytes()
    start = int(at * len(data))
    broken = data[:start] + junk + data[start + len(junk) :]
    broken = broken[: max(1, int(cut * len(broken))) if cut < 0.9 else len(broken)]
    tmp = _fresh()
    try:
        path = tmp / f"broken.{fmt}"
        path.write_bytes(broken)
        try:
            recording = read_recording(path)
        except InputError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc), str(exc)
            return
        assert recording.n_samples >= 16
        assert all(np.isfinite(ch.data).all() for ch in recording.channels.values())
    finally:
        shutil.rmtree(tmp)


@settings(max_examples=30, deadline=None)
@given(junk=st.binary(max_size=200), target=st.sampled_from(["zarr.json", "force/zarr.json"]))
def test_zarr_store_returns_or_refuses(junk, target):
    tmp = _fresh()
    try:
        store = tmp / "rec.zarr"
        shutil.copytree(lab() / "rec.zarr", store)
        (store / target).write_bytes(junk)
        argv = ["identify", store, "--mass", "1", "--terms", "k1,b1", "--estimator", "observer"]
        _check_run([*argv, "--json", tmp / "r.json", "--quiet"], tmp)
    finally:
        shutil.rmtree(tmp)
