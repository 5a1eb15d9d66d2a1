"""Property: malformed CSV/NPZ files never crash the CLI or leave partial output.

Every run exits 0 with a whole JSON result, or 2 with one line on stderr and no output
file; never a traceback, never exit 1.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forcestate import modulated_sine, simulate
from forcestate.cli import main

NAMES = ["time", "force", "acceleration", "displacement", "velocity"]


@functools.lru_cache(maxsize=1)
def base_columns():
    exc = modulated_sine(10.0, 10.0, 12, 400.0)
    sim = simulate({"k1": 4000.0, "b1": 3.0}, 1.0, exc.force, exc.sample_rate)
    return {
        "time": sim.time,
        "force": sim.force,
        "acceleration": sim.acceleration,
        "displacement": sim.displacement,
        "velocity": sim.velocity,
    }


CELL_JUNK = st.sampled_from(["", "nan", "inf", "-inf", "abc", "1e999", "0x10", " ", "1,2", '"'])
MUTATIONS = st.lists(
    st.tuples(
        st.sampled_from(
            [
                "cell",
                "drop_column",
                "dup_column",
                "truncate",
                "rename",
                "constant",
                "scale",
                "reverse_time",
                "drop_row",
                "short_row",
                "header_unit",
                "clip",
                "garbage_line",
            ]
        ),
        st.integers(min_value=0, max_value=10_000),
        CELL_JUNK,
    ),
    max_size=4,
)


def mutate_table(mutations):
    cols = {k: v.copy() for k, v in base_columns().items()}
    header = list(cols)
    cells = [[repr(float(v)) for v in col] for col in cols.values()]
    extra_lines = []
    for kind, where, junk in mutations:
        j = where % len(header) if header else 0
        n = len(cells[0]) if cells else 0
        if not header or n == 0:
            break
        i = where % n
        if kind == "cell":
            cells[j][i] = junk
        elif kind == "drop_column" and len(header) > 1:
            del header[j], cells[j]
        elif kind == "dup_column":
            header.append(header[j])
            cells.append(list(cells[j]))
        elif kind == "truncate":
            cells = [col[: where % 40] for col in cells]
        elif kind == "rename":
            header[j] = junk or "x"
        elif kind == "constant":
            cells[j] = [cells[j][0]] * n
        elif kind == "scale":
            cells[j] = [repr(float(v) * 1e3) if _number(v) else v for v in cells[j]]
        elif kind == "reverse_time" and "time" in header:
            k = header.index("time")
            cells[k] = cells[k][::-1]
        elif kind == "drop_row":
            cells = [col[:i] + col[i + 1 :] for col in cells]
        elif kind == "short_row":
            extra_lines.append(",".join(["1"] * max(1, len(header) - 1)))
        elif kind == "header_unit":
            header[j] = f"{header[j]} [{junk or 'mm'}]"
        elif kind == "clip":
            values = [float(v) for v in cells[j] if _number(v)]
            if values:
                top = 0.5 * max(values)
                cells[j] = [repr(min(float(v), top)) if _number(v) else v for v in cells[j]]
        elif kind == "garbage_line":
            extra_lines.append(junk * 3)
    return header, cells, extra_lines


def _number(text) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def csv_text(mutations) -> str:
    header, cells, extra = mutate_table(mutations)
    lines = [",".join(header)] + [",".join(row) for row in zip(*cells, strict=False)]
    return "\n".join(lines + extra) + "\n"


def run_cli(argv) -> tuple:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def check_outcome(code, err, folder: Path, result: Path):
    assert code in (0, 2), f"exit {code}: {err}"
    leftovers = [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    assert not leftovers, f"temporary files left: {leftovers}"
    if code == 0:
        data = json.loads(result.read_text())
        assert "k1" in data["parameters"] and data["inputs"][0]["sha256"]
    else:
        assert err.startswith("forcestate: error:") and err.count("\n") == 1, err
        assert "Traceback" not in err
        assert not result.exists(), "a failed run must leave no output"


def identify_argv(data: Path, result: Path, *extra) -> list:
    return ["identify", str(data), "--mass", "1", "--terms", "k1,b1", "--json", str(result),
            "--quiet", *extra]  # fmt: skip


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=MUTATIONS, rate=st.sampled_from([None, "400", "0", "-1", "nan", "399"]))
def test_malformed_csv_never_crashes(mutations, rate):
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        data, result = folder / "rec.csv", folder / "result.json"
        data.write_text(csv_text(mutations))
        extra = ["--sample-rate", rate] if rate else []
        code, _, err = run_cli(identify_argv(data, result, *extra))
        check_outcome(code, err, folder, result)


ARRAYS = st.one_of(
    st.just("base"),
    st.sampled_from(["nan", "inf", "2d", "empty", "strings", "short", "bool", "scalar", "zeros"]),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    changes=st.dictionaries(st.sampled_from([*NAMES, "sample_rate"]), ARRAYS, max_size=3),
    corrupt=st.integers(min_value=-1, max_value=400),
)
def test_malformed_npz_never_crashes(changes, corrupt):
    arrays = {k: v.copy() for k, v in base_columns().items()}
    for key, kind in changes.items():
        n = base_columns()["force"].size
        arrays[key] = {
            "base": arrays.get(key, np.arange(n, dtype=float)),
            "nan": np.full(n, np.nan),
            "inf": np.r_[np.ones(n - 1), np.inf],
            "2d": np.ones((n, 2)),
            "empty": np.array([]),
            "strings": np.array(["a"] * 3),
            "short": np.arange(5.0),
            "bool": np.ones(n, dtype=bool),
            "scalar": np.array(400.0),
            "zeros": np.zeros(n),
        }[kind]
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        data, result = folder / "rec.npz", folder / "result.json"
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        raw = buffer.getvalue()
        if corrupt >= 0:
            raw = raw[: corrupt * max(1, len(raw) // 400)]
        data.write_bytes(raw)
        code, _, err = run_cli(identify_argv(data, result))
        check_outcome(code, err, folder, result)


def test_subprocess_bad_and_good_files(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,force,acceleration\n0,1,nan\n")
    result = tmp_path / "r.json"
    run = subprocess.run(
        [sys.executable, "-m", "forcestate.cli", *identify_argv(bad, result)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 2, run.stderr
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert not result.exists()
    good = tmp_path / "good.csv"
    good.write_text(csv_text([]))
    run = subprocess.run(
        [sys.executable, "-m", "forcestate.cli", *identify_argv(good, result)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(result.read_text())["inputs"][0]["path"] == str(good)
