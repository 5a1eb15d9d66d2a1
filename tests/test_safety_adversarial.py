"""An adversarial suite: bad or odd inputs, options and outputs across every command
(identify, reconstruct, simulate, memory, batch, plan, demo) and format (csv, npz, h5,
mat, uff, tdms, zarr).

Each case states the exit code it must give (0 or 2), the words its one error line must
contain, the files a success must write and the files a failure must leave untouched;
:func:`safety_support.assert_clean` adds the common invariants (one line, no traceback,
no RuntimeWarning) and a snapshot of the run's folder checks that a failure wrote
nothing (no temporary either).  A few cases run as real subprocesses.
"""

from __future__ import annotations

import json
import os
import shlex
import stat
import subprocess
import sys

import numpy as np
import pytest

from safety_support import assert_clean, columns, run_cli, snapshot, write_all_formats, write_csv

FORMATS = ("csv", "npz", "h5", "mat", "uff", "tdms", "zarr")
ID = "identify {L}/rec.csv --mass 1 --terms k1,b1 --estimator observer --quiet"
GOOD_MODEL = None  # filled by the lab fixture


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Good records in every format, a model, and the odd files the cases name."""
    folder = tmp_path_factory.mktemp("lab")
    write_all_formats(folder)
    cols = columns()
    assert run_cli(["identify", folder / "rec.csv", "--mass", "1", "--terms", "k1,b1", "--json",
                    folder / "model.json", "--quiet"])[0] == 0  # fmt: skip
    model = json.loads((folder / "model.json").read_text())
    bad_models = {
        "nan": {"parameters": {"k1": {"value": "NaN"}}},
        "negmass": {"mass": {"value": -1.0, "unit": "kg"}},
        "zeromass": {"mass": {"value": 0.0, "unit": "kg"}},
        "massstr": {"mass": {"value": "1 kg"}},
        "paramlist": {"parameters": [1, 2]},
        "ci": {"parameters": {"k1": {"value": 1.0, "ci95": 5}}},
        "options": {"options": "smoother"},
        "map": {"map": "garbage"},
        "unknown": {"parameters": {"zz": {"value": 1.0}}, "terms": ["zz"]},
        "noshape": {"parameters": {"k_db": {"value": 1.0}}, "terms": ["k_db"]},
        "negshape": {
            "parameters": {"k_db": {"value": 1.0}, "x_db": {"value": -1e-3}},
            "terms": ["k_db"],
        },
        "terms": {"terms": "k1,b1"},
        "estimator": {"options": {"estimator": "magic"}},
        "ranges": {"map": {"displacement_range": [1.0]}},
        "stderr": {"parameters": {"k1": {"value": 1.0, "stderr": -1.0}}},
    }
    for name, change in bad_models.items():
        text = json.dumps({**model, **change})
        (folder / f"bad_{name}.json").write_text(text.replace('"NaN"', "NaN"))
    (folder / "inf.json").write_text(
        json.dumps(model).replace(str(model["parameters"]["k1"]["value"]), "Infinity", 1)
    )
    (folder / "list.json").write_text("[1, 2, 3]")
    (folder / "empty.json").write_text("")
    (folder / "deep.json").write_text("[" * 100000 + "]" * 100000)
    (folder / "random.json").write_bytes(np.random.default_rng(0).bytes(2000))
    (folder / "huge.json").write_bytes(b" " * (65 << 20))
    (folder / "huge.toml").write_bytes(b"#" * (2 << 20))
    (folder / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    (folder / "map.toml").write_text('[force]\nchannel = "force"\nsign = -1\n')
    (folder / "npy.npz").write_bytes(b"")
    np.save(folder / "npy.npy", cols["force"])
    os.replace(folder / "npy.npy", folder / "npy.npz")
    import h5py

    for name, value in (("str", "900 Hz"), ("empty", np.array([]))):
        with h5py.File(folder / f"rate_{name}.h5", "w") as handle:
            handle.attrs["sample_rate"] = value
            for role in ("force", "acceleration", "displacement"):
                handle[role] = cols[role]
    big = dict(cols, force=cols["force"] * 1e300)
    write_csv(folder / "big.csv", big)
    jitter = np.random.default_rng(1).uniform(-0.3, 0.3, cols["time"].size) / 400.0
    write_csv(folder / "jitter.csv", dict(cols, time=cols["time"] + jitter))
    write_csv(folder / "mm.csv", dict(cols, displacement=cols["displacement"] * 1e3))
    write_csv(folder / "const.csv", dict(cols, acceleration=np.ones_like(cols["force"])))
    nan = cols["force"].copy()
    nan[7] = np.nan
    write_csv(folder / "nan.csv", dict(cols, force=nan))
    write_csv(folder / "short.csv", {k: v[:3] for k, v in cols.items()})
    write_csv(folder / "bom.csv", encoding="utf-8-sig")
    write_csv(folder / "units.csv", {"time": cols["time"], "force": cols["force"] / 1e3},
              header=["time [s]", "force [kN]"])  # fmt: skip
    write_csv(folder / "noforce.csv", {"time": cols["time"], "load": cols["force"]})
    (folder / "adir.csv").mkdir()
    (folder / "twin.csv").symlink_to(folder / "rec.csv")
    return folder


def _setup(tmp, items) -> None:
    for kind, name, *rest in items:
        path = tmp / name
        if kind == "fifo":
            os.mkfifo(path)
        elif kind == "link":
            os.symlink(tmp / rest[0] if not rest[0].startswith("/") else rest[0], path)
        elif kind == "dir":
            path.mkdir()
        elif kind == "file":
            path.write_bytes(rest[0])
        elif kind == "device":
            try:
                os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 3))
            except (PermissionError, OSError):
                pytest.skip("creating a character device is not permitted here")


def _corrupt(lab, tmp, fmt, how) -> str:
    """A broken copy of a record: truncated, random bytes, empty, another format's bytes."""
    source = lab / f"rec.{fmt}"
    target = tmp / f"broken.{fmt}"
    if fmt == "zarr":
        target.mkdir()
        if how == "truncated":
            (target / "zarr.json").write_text('{"zarr_format": 3, "node_type": "gro')
        elif how == "random":
            (target / "zarr.json").write_bytes(np.random.default_rng(2).bytes(500))
        elif how == "foreign":
            (target / "zarr.json").write_text((lab / "rec.csv").read_text()[:500])
        return str(target)
    data = source.read_bytes()
    payload = {
        "truncated": data[: len(data) // 2],
        "random": np.random.default_rng(2).bytes(len(data) // 4 + 64),
        "empty": b"",
        "foreign": (lab / ("rec.npz" if fmt == "csv" else "rec.csv")).read_bytes(),
    }[how]
    target.write_bytes(payload)
    return str(target)


CASES = []


SLOW = {"out-all-ok", "out-fail-after-work", "mm-labelled-m-lenient-smoother", "terms-auto"}


def case(name, argv, code, match=None, setup=(), outputs=(), kept=()):
    marks = [pytest.mark.slow] if name in SLOW else []
    CASES.append(pytest.param(argv, code, match, setup, outputs, kept, id=name, marks=marks))


# --- every reader: good, broken, special files --------------------------------------------
for fmt in FORMATS:
    case(f"read-{fmt}-good", f"identify {{L}}/rec.{fmt} --mass 1 --terms k1,b1 --json {{T}}/r.json"
         " --estimator observer --quiet", 0, outputs=["r.json"])  # fmt: skip
    for how in ("truncated", "random", "empty", "foreign"):
        if fmt == "zarr" and how == "empty":
            how_argv = f"identify {{T}}/broken.{fmt} --mass 1 --terms k1 --estimator observer"
        else:
            how_argv = f"identify {{T}}/broken.{fmt} --mass 1 --terms k1 --estimator observer"
        case(f"read-{fmt}-{how}", how_argv + " --json {T}/r.json --quiet", 2,
             setup=[("corrupt", fmt, how)], kept=[])  # fmt: skip
    if fmt != "zarr":
        case(f"read-{fmt}-fifo", f"identify {{T}}/p.{fmt} --mass 1 --terms k1 --quiet", 2,
             "not a regular file", setup=[("fifo", f"p.{fmt}")])  # fmt: skip
        case(f"read-{fmt}-link-to-fifo", f"identify {{T}}/l.{fmt} --mass 1 --terms k1 --quiet",
             2, "not a regular file", setup=[("fifo", "p"), ("link", f"l.{fmt}", "p")])  # fmt: skip
        case(f"read-{fmt}-folder", f"identify {{T}}/d.{fmt} --mass 1 --terms k1 --quiet", 2,
             "folder", setup=[("dir", f"d.{fmt}")])  # fmt: skip
        case(f"read-{fmt}-missing", f"identify {{T}}/none.{fmt} --mass 1 --terms k1 --quiet", 2,
             "not found")  # fmt: skip
    case(f"batch-{fmt}", f"batch {{L}}/rec.{fmt} --mass 1 --terms k1,b1 --estimator observer "
         "--json {T}/b.json --quiet", 0, outputs=["b.json"])  # fmt: skip
    if fmt != "zarr":
        case(f"reconstruct-{fmt}", f"reconstruct {{L}}/model.json {{L}}/rec.{fmt} --estimator "
             "observer --json {T}/r.json --out {T}/r.csv --quiet", 0,
             outputs=["r.json", "r.csv"])  # fmt: skip

# --- data problems with their messages ---------------------------------------------------
case("npy-renamed-npz", "identify {L}/npy.npz --mass 1 --terms k1 --quiet", 2, "single .npy")
case("h5-rate-string", "identify {L}/rate_str.h5 --mass 1 --terms k1 --quiet", 2, "900 Hz")
case("h5-rate-empty", "identify {L}/rate_empty.h5 --mass 1 --terms k1 --quiet", 2, "empty array")
case("h5-rate-string-streamed", "identify {L}/rate_str.h5 --mass 1 --terms k1 --chunk-size 200"
     " --quiet", 2, "900 Hz")  # fmt: skip
case("h5-rate-empty-batch", "batch {L}/rate_empty.h5 --mass 1 --terms k1 --quiet", 2,
     "empty array")  # fmt: skip
case("force-1e300", "identify {L}/big.csv --mass 1 --terms k1 --quiet", 2, "overflow")
case("jittered-time", "identify {L}/jitter.csv --mass 1 --terms k1 --quiet", 2,
     "not uniformly sampled")  # fmt: skip
case("mm-labelled-m", "identify {L}/mm.csv --mass 1 --terms k1 --quiet", 2)
case("mm-labelled-m-lenient", "identify {L}/mm.csv --mass 1 --terms k1 --lenient --estimator "
     "observer --quiet", 0)  # fmt: skip
case("mm-labelled-m-lenient-smoother", "identify {L}/mm.csv --mass 1 --terms k1 --lenient "
     "--quiet", 0)  # fmt: skip
case("constant-channel", "identify {L}/const.csv --mass 1 --terms k1 --quiet", 2, "constant")
case("nan-sample", "identify {L}/nan.csv --mass 1 --terms k1 --quiet", 2, "NaN")
case("three-rows", "identify {L}/short.csv --mass 1 --terms k1 --quiet", 2, "samples")
case("bom-csv", "identify {L}/bom.csv --mass 1 --terms k1,b1 --estimator observer --quiet", 0)
case("sensitivity-overflow", ID + " --channel force=force:mV,sensitivity=1e-320mV/N", 2,
     "underflows")  # fmt: skip
case("sensitivity-negative-warns", ID + " --channel force=force,sign=-1", 0)
case("no-force-column", "identify {L}/noforce.csv --mass 1 --terms k1 --quiet", 2, "force")
case("unknown-extension", "identify {T}/x.xyz --mass 1 --terms k1 --quiet", 2, "unsupported",
     setup=[("file", "x.xyz", b"1,2\n")])  # fmt: skip
case("format-override-wrong", ID + " --format npz", 2)
case("data-is-folder-csv", "identify {L}/adir.csv --mass 1 --terms k1 --quiet", 2, "folder")

# --- options: ranges where they are parsed --------------------------------------------------
for value in ("-5", "0", "1", "100000", "2.5", "abc", "nan"):
    case(f"bins-{value}", ID + f" --bins {value}", 2, "--bins")
case("bins-2-ok", ID + " --bins 2", 0)
for value in ("-1", "0", "nan", "inf", "abc"):
    case(f"mass-{value}", f"identify {{L}}/rec.csv --mass {value} --terms k1 --quiet", 2, "--mass")
for value in ("''", "zz", "k1,k1", "k1,,"):
    case(f"terms-{value.strip(chr(39)) or 'empty'}", f"identify {{L}}/rec.csv --mass 1 --terms "
         f"{value} --estimator observer --quiet", 0 if value == "k1,," else 2)  # fmt: skip
case("terms-auto", "identify {L}/rec.csv --mass 1 --terms auto --quiet", 0)
case("terms-auto-observer", "identify {L}/rec.csv --mass 1 --terms auto --estimator observer "
     "--quiet", 0)  # fmt: skip
for value in ("x_db=-1", "x_db=nan", "x_db=inf", "q=1", "x_db", "x_db=abc", "p=0", "v_s=-1"):
    case(f"shape-{value}", "identify {L}/rec.csv --mass 1 --terms k1,b1,k_db --shape "
         f"{value} --quiet", 2, "--shape")  # fmt: skip
case("shape-ok", "identify {L}/rec.csv --mass 1 --terms k1,b1,k_db --shape x_db=0.001 "
     "--estimator observer --quiet", 0)  # fmt: skip
for value in ("nan,nan", "1", "1,2,3,4", "-1,-2", "a,b", "inf,1"):
    case(f"gains-{value}", ID + f" --estimator observer --observer-gains {value}", 2, "gains")
case("gains-without-observer", "identify {L}/rec.csv --mass 1 --terms k1 --observer-gains 50,600",
     2, "--estimator observer")  # fmt: skip
case("gains-ok", ID + " --estimator observer --observer-gains 400,40000", 0)
for value in ("-0.1", "1", "2", "nan"):
    case(f"svf-{value}", ID + f" --sign-velocity-fraction {value}", 2, "fraction")
for value in ("-1", "0", "nan", "123"):
    case(f"sample-rate-{value}", ID + f" --sample-rate {value}", 2)
for value in ("0", "-1", "1e12", "10", "2.5"):
    case(f"chunk-{value}", ID + f" --chunk-size {value}", 2, "--chunk-size")
case("chunk-ok", ID + " --chunk-size 200 --estimator observer", 0)
for flag in ("--estimator magic", "--fit-on cells", "--refine free", "--plot-format gif",
             "--format xls", "--unknown-flag"):  # fmt: skip
    case(f"choice-{flag.split()[0][2:]}", ID + f" {flag}", 2)
case("plot-format-without-plots", ID + " --plot-format svg", 2, "give --plots DIR")
case("shape-unused", ID + " --shape x_db=0.001", 2, "no fitted term uses it")
case("mass-and-fit-mass", ID + " --fit-mass", 2, "give either --mass KG or --fit-mass, not both")
case("auto-on-map", ID.replace("k1,b1", "auto") + " --fit-on map", 2, "drop --fit-on map")
case("shape-twice", "identify {L}/rec.csv --mass 1 --terms k1,b1,k_db --estimator observer"
     " --shape x_db=0.001 --shape x_db=0.002 --quiet", 2, "x_db is given twice")  # fmt: skip
case("terms-empty-name-chunked", "identify {L}/rec.csv --mass 1 --terms k1,,b1 --estimator"
     " observer --chunk-size 1000 --quiet", 0)  # fmt: skip
for value in ("bad", "force=nope", "force=,sign=2", "speed=force", "force=force,gain=2"):
    case(f"channel-{value}", ID + f" --channel {value}", 2)
case("channel-sign-override", ID + " --channel-map {L}/map.toml --channel force=,sign=1", 0)
case("no-mass", "identify {L}/rec.csv --terms k1 --quiet", 2, "--mass")
case("no-command", "", 2)

# --- channel maps: bounded, regular files ---------------------------------------------------
case("map-missing", ID + " --channel-map {T}/none.toml", 2, "not found")
case("map-fifo", ID + " --channel-map {T}/p.toml", 2, "not a regular file",
     setup=[("fifo", "p.toml")])  # fmt: skip
case("map-link-fifo", ID + " --channel-map {T}/l.toml", 2, "not a regular file",
     setup=[("fifo", "p"), ("link", "l.toml", "p")])  # fmt: skip
case("map-device", ID + " --channel-map {T}/dev", 2, "not a regular file",
     setup=[("device", "dev")])  # fmt: skip
case("map-folder", ID + " --channel-map {T}", 2, "folder")
case("map-huge", ID + " --channel-map {L}/huge.toml", 2, "larger than")
case("map-binary", ID + " --channel-map {L}/bin.toml", 2, "UTF-8")

# --- outputs: one transaction, nothing replaced that is not a regular file -------------------
OUT = ID + " --json {T}/r.json"
case("out-fifo", ID + " --json {T}/p", 2, "not a regular file", setup=[("fifo", "p")])
case("out-link-fifo", ID + " --json {T}/l", 2, "not a regular file",
     setup=[("fifo", "p"), ("link", "l", "p")])  # fmt: skip
case("out-device", ID + " --json {T}/dev", 2, "not a regular file", setup=[("device", "dev")])
case("out-link-device", ID + " --json {T}/l", 2, "not a regular file",
     setup=[("device", "dev"), ("link", "l", "dev")])  # fmt: skip
case("out-dangling-link", ID + " --json {T}/l", 2, "dangling",
     setup=[("link", "l", "nowhere")])  # fmt: skip
case("out-folder", ID + " --json {T}/d", 2, "folder", setup=[("dir", "d")])
case("out-missing-parent", ID + " --json {T}/none/r.json", 2, "does not exist")
case("out-report-missing-parent", OUT + " --report {T}/none/rep.html", 2, "does not exist",
     setup=[("file", "r.json", b"earlier")], kept=["r.json"])  # fmt: skip
case("out-mapcsv-folder", OUT + " --map-csv {T}/d", 2, "folder",
     setup=[("file", "r.json", b"earlier"), ("dir", "d")], kept=["r.json"])  # fmt: skip
case("out-plots-is-file", OUT + " --plots {T}/f", 2, "not a folder",
     setup=[("file", "f", b"x")], kept=["f"])  # fmt: skip
case("out-same-twice", OUT + " --map-csv {T}/r.json", 2, "same output")
case("out-is-input", "identify {T}/in.csv --mass 1 --terms k1 --json {T}/in.csv --quiet", 2,
     "also an input", setup=[("copy", "in.csv", "rec.csv")], kept=["in.csv"])  # fmt: skip
case("out-link-to-file-followed", ID + " --json {T}/l", 0, outputs=["target.json"],
     setup=[("file", "target.json", b"old"), ("link", "l", "target.json")])  # fmt: skip
case("out-stdout", ID + " --json -", 0)
case("out-two-stdout", OUT.replace("{T}/r.json", "-") + " --map-csv -", 2, "same output")
case("out-plots-dash", ID + " --plots -", 2, "folder")
case("out-json-ext", ID + " --json {T}/r.csv", 0, outputs=["r.csv"])
case("out-all-ok", OUT + " --map-csv {T}/m.csv --report {T}/rep.html", 0,
     outputs=["r.json", "m.csv", "rep.html"])  # fmt: skip
case("out-fail-after-work", OUT + " --plots {T}/plots", 2, "not a regular file",
     setup=[("file", "r.json", b"earlier"), ("dir", "plots"), ("fifo", "plots/map_surface.png")],
     kept=["r.json"])  # fmt: skip

# --- reconstruct: the model file's schema ---------------------------------------------------
REC = "reconstruct {M} {L}/rec.csv --estimator observer --quiet --json {T}/r.json"
for name, words in (("nan", "finite"), ("negmass", "mass"), ("zeromass", "mass"),
                    ("massstr", "number"), ("paramlist", "parameters"), ("ci", "ci95"),
                    ("options", "options"), ("map", "map"), ("unknown", "unknown"),
                    ("noshape", "x_db"), ("negshape", "x_db"), ("terms", "terms"),
                    ("estimator", "estimator"), ("ranges", "displacement_range"),
                    ("stderr", "stderr")):  # fmt: skip
    case(f"model-{name}", REC.replace("{M}", f"{{L}}/bad_{name}.json"), 2, words)
for name, words in (("inf", "finite"), ("list", "not a forcestate model"), ("empty", "JSON"),
                    ("deep", "JSON"), ("random", "UTF-8"), ("huge", "larger than")):  # fmt: skip
    case(f"model-{name}", REC.replace("{M}", f"{{L}}/{name}.json"), 2, words)
case("model-fifo", REC.replace("{M}", "{T}/p.json"), 2, "not a regular file",
     setup=[("fifo", "p.json")])  # fmt: skip
case("model-device", REC.replace("{M}", "{T}/dev"), 2, "not a regular file",
     setup=[("device", "dev")])  # fmt: skip
case("model-missing", REC.replace("{M}", "{T}/none.json"), 2, "not found")
case("model-folder", REC.replace("{M}", "{T}"), 2, "folder")
case("reconstruct-out-missing-parent", REC.replace("{M}", "{L}/model.json")
     + " --out {T}/none/r.csv", 2, "does not exist",
     setup=[("file", "r.json", b"earlier")], kept=["r.json"])  # fmt: skip
case("reconstruct-out-fifo", REC.replace("{M}", "{L}/model.json") + " --out {T}/p", 2,
     "not a regular file", setup=[("fifo", "p")])  # fmt: skip
case("reconstruct-bad-estimator", "reconstruct {L}/model.json {L}/rec.csv --estimator magic "
     "--quiet", 2, "estimator")  # fmt: skip

# --- simulate ---------------------------------------------------------------------------------
SIM = "simulate --mass 1 --term k1=4000 --term b1=3 --frequency 10 --amplitude 10 --cycles 6"
for flag, value in (("--cycles", "1e10"), ("--cycles", "0"), ("--cycles", "nan"),
                    ("--mass", "0"), ("--frequency", "0"), ("--amplitude", "inf"),
                    ("--sample-rate", "0"), ("--noise", "-1"), ("--resolution", "2"),
                    ("--friction-velocity", "0"), ("--seed", "-1"), ("--sweep-start", "-1"),
                    ("--bias", "nan")):  # fmt: skip
    case(f"sim{flag}-{value}", f"{SIM} {flag} {value} --out {{T}}/s.csv --quiet", 2, flag)
for term, words in (("k3=nan", "finite"), ("zz=1", "unknown"), ("k1", "NAME=VALUE"),
                    ("k_db=1", "x_db"), ("x_db=-1", "x_db")):  # fmt: skip
    case(f"sim-term-{term}", f"{SIM} --term {term} --out {{T}}/s.csv --quiet", 2, words)
case("sim-tiny", "simulate --mass 1 --term k1=1 --frequency 10 --amplitude 1 --cycles 0.001 "
     "--out {T}/s.csv --quiet", 2, "samples")  # fmt: skip
case("sim-no-term", "simulate --mass 1 --frequency 10 --amplitude 1 --out {T}/s.csv", 2, "term")
for ext in ("csv", "npz", "h5"):
    case(f"sim-out-{ext}", f"{SIM} --out {{T}}/s.{ext} --quiet", 0, outputs=[f"s.{ext}"])
case("sim-out-json-warns", f"{SIM} --out {{T}}/s.json --quiet", 0, outputs=["s.json"])
case("sim-out-fifo", f"{SIM} --out {{T}}/p --quiet", 2, "not a regular file",
     setup=[("fifo", "p")])  # fmt: skip
case("sim-out-missing-parent", f"{SIM} --out {{T}}/none/s.csv --quiet", 2, "does not exist")
SIMM = "simulate --model {L}/model.json --out {T}/o.csv --quiet --input"
case("sim-input-bom", SIMM + " {L}/bom.csv", 0, outputs=["o.csv"])
case("sim-input-units", SIMM + " {L}/units.csv", 0, outputs=["o.csv"])
case("sim-input-npz", SIMM + " {L}/rec.npz", 0, outputs=["o.csv"])
case("sim-input-noforce", SIMM + " {L}/noforce.csv", 2, "force")
case("sim-input-fifo", SIMM + " {T}/p.csv", 2, "not a regular file", setup=[("fifo", "p.csv")])
case("sim-input-npy", SIMM + " {L}/npy.npz", 2, "single .npy")
case("sim-input-jitter", SIMM + " {L}/jitter.csv", 2, "uniformly")
case("sim-input-missing", "simulate --model {L}/model.json --out {T}/o.csv", 2, "--input")
case("sim-model-bad", "simulate --model {L}/bad_negmass.json --input {L}/rec.csv --out {T}/o.csv",
     2, "mass")  # fmt: skip
case("sim-model-fifo", "simulate --model {T}/p --input {L}/rec.csv --out {T}/o.csv", 2,
     "not a regular file", setup=[("fifo", "p")])  # fmt: skip
for value in ("nan,0", "x", "1,2,3"):
    case(f"sim-initial-{value}", SIMM + f" {{L}}/rec.csv --initial {value}", 2, "--initial")
case("sim-initial-measured-missing", SIMM + " {L}/units.csv --initial measured", 2, "displacement")

# --- memory, batch, plan, demo ---------------------------------------------------------------
MEM = "memory {L}/rec.csv --mass 1 --estimator observer --quiet"
case("memory-single-warns", MEM + " --json {T}/m.json", 0, outputs=["m.json"])
case("memory-twice-warns", MEM.replace("{L}/rec.csv", "{L}/rec.csv {L}/rec.npz {L}/rec.csv"), 0)
case("memory-significance-0", MEM + " --significance 0", 2, "--significance")
case("memory-significance-1.5", MEM + " --significance 1.5", 2, "--significance")
case("memory-mass-and-fit", MEM + " --fit-mass", 2, "exactly one")
case("memory-report-missing-parent", MEM + " --json {T}/m.json --report {T}/none/m.html", 2,
     "does not exist", setup=[("file", "m.json", b"earlier")], kept=["m.json"])  # fmt: skip
case("memory-fifo", "memory {T}/p.csv --mass 1 --quiet", 2, "not a regular file",
     setup=[("fifo", "p.csv")])  # fmt: skip
BAT = "batch {L}/rec.csv --mass 1 --terms k1,b1 --estimator observer --quiet"
case("batch-bins--2", BAT + " --bins -2", 2, "--bins")
case("batch-twice-warns", BAT.replace("{L}/rec.csv", "{L}/rec.csv {L}/twin.csv"), 0)
case("batch-fifo", "batch {T}/p.csv --mass 1 --terms k1 --quiet", 2, "not a regular file",
     setup=[("fifo", "p.csv")])  # fmt: skip
case("batch-chunk-5", BAT + " --chunk-size 5", 2, "--chunk-size")
case("batch-estimator-none", BAT + " --estimator none", 2)
case("batch-shape-bad", BAT + " --shape x_db=-1", 2, "x_db")
case("batch-json-fifo", BAT + " --json {T}/p", 2, "not a regular file", setup=[("fifo", "p")])
for flag, value in (("--mass", "0"), ("--mass", "nan"), ("--stiffness", "-1"),
                    ("--max-displacement", "0")):  # fmt: skip
    args = {"--mass": "1", "--stiffness": "4000", "--max-displacement": "0.001", flag: value}
    argv = "plan " + " ".join(f"{k} {v}" for k, v in args.items()) + " --quiet"
    case(f"plan{flag}-{value}", argv, 2, flag)
case("plan-ok", "plan --mass 1 --stiffness 4000 --json {T}/p.json --quiet", 0, outputs=["p.json"])
case("plan-json-device", "plan --mass 1 --stiffness 4000 --json {T}/dev --quiet", 2,
     "not a regular file", setup=[("device", "dev")])  # fmt: skip
case("demo-out-is-file", "demo --out {T}/f --quiet", 2, "not a folder",
     setup=[("file", "f", b"x")], kept=["f"])  # fmt: skip
case("demo-out-fifo", "demo --out {T}/p --quiet", 2, "not a folder", setup=[("fifo", "p")])
case("demo-seed-negative", "demo --out {T}/o --seed -1 --quiet", 2, "--seed")
case("demo-out-dash", "demo --out - --quiet", 2, "folder")


@pytest.mark.parametrize(("argv", "code", "match", "setup", "outputs", "kept"), CASES)
def test_adversarial_case(lab, tmp_path, argv, code, match, setup, outputs, kept):
    setup = list(setup)
    for item in [s for s in setup if s[0] == "corrupt"]:
        _corrupt(lab, tmp_path, item[1], item[2])
    for item in [s for s in setup if s[0] == "copy"]:
        (tmp_path / item[1]).write_bytes((lab / item[2]).read_bytes())
    _setup(tmp_path, [s for s in setup if s[0] not in ("corrupt", "copy")])
    before = snapshot(tmp_path)
    words = shlex.split(argv.format(L=lab, T=tmp_path))
    got, out, err, numeric = run_cli(words)
    assert_clean(got, err, numeric, where=argv)
    assert got == code, f"{argv}: expected exit {code}, got {got}\n{err}"
    if match is not None and code == 2:
        assert match.lower() in err.lower(), f"{argv}: '{match}' not in\n{err}"
    after = snapshot(tmp_path)
    if got == 2:
        assert after == before, f"{argv}: a failed run changed its folder"
    else:
        for name in outputs:
            assert (tmp_path / name).is_file(), f"{argv}: {name} not written"
        assert not [p for p in after if p.endswith(".tmp")], f"{argv}: temporaries left"
    for name in kept:
        assert after[str(tmp_path / name)] == before[str(tmp_path / name)], f"{name} changed"
    if "--json -" in argv and got == 0:
        assert json.loads(out)["parameters"]["k1"]["unit"] == "N/m"


def test_the_suite_is_large_enough():
    commands = {str(p.values[0]).split()[0] if p.values[0] else "" for p in CASES}
    assert {"identify", "reconstruct", "simulate", "memory", "batch", "plan", "demo"} <= commands
    assert len(CASES) >= 150, len(CASES)


SUBPROCESS_CASES = [
    ("identify {T}/p --mass 1 --terms k1", 2, [("fifo", "p")]),
    ("identify {L}/rec.csv --mass 1 --terms k1 --bins 100000", 2, []),
    ("reconstruct {L}/bad_paramlist.json {L}/rec.csv", 2, []),
    (
        "simulate --mass 1 --term k1=1 --frequency 1 --amplitude 1 --cycles 1e10 --out {T}/s.csv",
        2,
        [],
    ),
    ("identify {L}/rec.csv --mass 1 --terms k1,b1 --json {T}/dev", 2, [("device", "dev")]),
]


@pytest.mark.parametrize(("argv", "code", "setup"), SUBPROCESS_CASES)
def test_adversarial_subprocess(lab, tmp_path, argv, code, setup):
    _setup(tmp_path, setup)
    before = snapshot(tmp_path)
    words = shlex.split(argv.format(L=lab, T=tmp_path))
    run = subprocess.run([sys.executable, "-m", "forcestate.cli", *words], capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert run.returncode == code, run.stderr
    assert "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert snapshot(tmp_path) == before
