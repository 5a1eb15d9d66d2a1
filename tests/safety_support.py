"""Shared by the safety suites: small records in every format and the CLI invariants.

The invariants every run must keep (README, "Safety: the promises and how they are
tested"): exit 0 or 2; on 2 exactly one error line (``forcestate: error: ...``) after
any warning lines, never a traceback; no RuntimeWarning; on failure no new file (no
temporary either) and every earlier file byte for byte as it was.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import os
import warnings
from pathlib import Path

import numpy as np

from forcestate import modulated_sine, simulate
from forcestate.cli import main

MASS, K1, B1 = 1.0, 4000.0, 3.0


@functools.lru_cache(maxsize=1)
def columns() -> dict:
    """A small record (480 samples at 400 Hz) of a linear joint, SI units."""
    exc = modulated_sine(10.0, 10.0, 12, 400.0)
    sim = simulate({"k1": K1, "b1": B1}, MASS, exc.force, exc.sample_rate)
    return {
        "time": sim.time,
        "force": sim.force,
        "acceleration": sim.acceleration,
        "displacement": sim.displacement,
    }


def write_csv(path, cols=None, header=None, encoding="utf-8") -> Path:
    cols = cols or columns()
    header = header or list(cols)
    lines = [",".join(header)]
    lines += [",".join(repr(float(v)) for v in row) for row in zip(*cols.values(), strict=True)]
    Path(path).write_text("\n".join(lines) + "\n", encoding=encoding)
    return Path(path)


def _uff_set(values, rate, name, data_type, unit):
    blank = dict.fromkeys(("id2", "id3", "id4", "id5", "rsp_ent_name", "ref_ent_name"), "NONE")
    return {
        **blank,
        "type": 58,
        "binary": 0,
        "id1": name,
        "func_type": 1,
        "func_id": 0,
        "ver_num": 0,
        "load_case_id": 0,
        "rsp_node": 1,
        "rsp_dir": 3,
        "ref_node": 1,
        "ref_dir": 3,
        "ord_data_type": 4,
        "abscissa_spacing": 1,
        "x": np.arange(values.size) / rate,
        "data": values,
        "z_axis_value": 0.0,
        "abscissa_spec_data_type": 17,
        "abscissa_axis_lab": "Time",
        "abscissa_axis_units_lab": "s",
        "ordinate_spec_data_type": data_type,
        "ordinate_axis_lab": name,
        "ordinate_axis_units_lab": unit,
        **{
            f"{axis}_{key}": 0
            for axis in ("abscissa", "ordinate", "orddenom", "z_axis")
            for key in ("len_unit_exp", "force_unit_exp", "temp_unit_exp")
        },
        "orddenom_spec_data_type": 0,
        "orddenom_axis_lab": "NONE",
        "orddenom_axis_units_lab": "NONE",
        "z_axis_spec_data_type": 0,
        "z_axis_axis_lab": "NONE",
        "z_axis_axis_units_lab": "NONE",
    }


def write_all_formats(folder: Path) -> dict:
    """The record as csv, npz, h5 (streaming layout), mat, uff, tdms and zarr."""
    import h5py
    import pyuff
    import scipy.io
    import zarr
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    cols = columns()
    rate = 400.0
    paths = {"csv": write_csv(folder / "rec.csv")}
    np.savez(folder / "rec.npz", **cols)
    paths["npz"] = folder / "rec.npz"
    with h5py.File(folder / "rec.h5", "w") as handle:
        handle.attrs["sample_rate"] = rate
        for role in ("force", "acceleration", "displacement"):
            handle[role] = cols[role]
    paths["h5"] = folder / "rec.h5"
    scipy.io.savemat(folder / "rec.mat", {"fs": rate, **{k: cols[k] for k in list(cols)[1:]}})
    paths["mat"] = folder / "rec.mat"
    sets = [
        _uff_set(cols["force"], rate, "force", 13, "N"),
        _uff_set(cols["acceleration"], rate, "acceleration", 12, "m/s^2"),
        _uff_set(cols["displacement"], rate, "displacement", 8, "m"),
    ]
    pyuff.UFF(str(folder / "rec.uff")).write_sets(sets, mode="overwrite")
    paths["uff"] = folder / "rec.uff"
    props = {"wf_increment": 1.0 / rate, "wf_start_offset": 0.0}
    with TdmsWriter(str(folder / "rec.tdms")) as writer:
        writer.write_segment(
            [RootObject({}), GroupObject("Rig")]
            + [
                ChannelObject("Rig", role, cols[role], {**props, "unit_string": unit})
                for role, unit in (("force", "N"), ("acceleration", "m/s^2"), ("displacement", "m"))
            ]
        )
    paths["tdms"] = folder / "rec.tdms"
    group = zarr.open_group(str(folder / "rec.zarr"), mode="w")
    group.attrs["sample_rate"] = rate
    for role in ("force", "acceleration", "displacement"):
        group.create_array(role, data=cols[role], chunks=(128,))
    paths["zarr"] = folder / "rec.zarr"
    return paths


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (hidden ones too) with the hash of its bytes."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            path = Path(root) / name
            if path.is_symlink() or not path.is_file():
                out[str(path)] = "special" if not path.is_dir() else "dir"
            else:
                out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def run_cli(argv) -> tuple:
    """``forcestate argv`` in this process: (exit code, stdout, stderr, RuntimeWarnings)."""
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in argv])
    numeric = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    return code, out.getvalue(), err.getvalue(), numeric


def assert_clean(code, err, numeric, *, where: str) -> None:
    """Exit 0 or 2; on 2 one error line last (warnings before it); no traceback."""
    assert code in (0, 2), f"{where}: exit {code}\n{err}"
    assert "Traceback" not in err, f"{where}: traceback\n{err}"
    assert not numeric, f"{where}: RuntimeWarning {[str(w.message) for w in numeric]}"
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("forcestate: error:")]
    if code == 2:
        assert len(errors) == 1 and lines[-1] == errors[0], f"{where}: not one error line\n{err}"
    else:
        assert not errors, f"{where}: exit 0 with an error line\n{err}"
