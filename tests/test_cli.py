"""The command line: simulate -> identify, and one-line errors with exit code 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from forcestate.cli import main


@pytest.fixture(scope="module")
def simulated_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "sim.csv"
    code = main(
        [
            "simulate",
            "--mass",
            "0.9",
            "--term",
            "k1=1.0e5",
            "--term",
            "b1=20",
            "--term",
            "k3=3e10",
            "--frequency",
            "10",
            "--amplitude",
            "100",
            "--cycles",
            "30",
            "--out",
            str(path),
            "--quiet",
        ]
    )
    assert code == 0
    return path


def test_identify_writes_json_with_the_contract(simulated_csv, tmp_path, capsys):
    out = tmp_path / "result.json"
    code = main(
        [
            "identify",
            str(simulated_csv),
            "--mass",
            "0.9",
            "--terms",
            "k1,b1,k3",
            "--json",
            str(out),
            "--map-csv",
            str(tmp_path / "map.csv"),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "N/m^3" in printed and "R^2" in printed
    data = json.loads(out.read_text())
    assert data["terms"] == ["k1", "b1", "k3"]
    np.testing.assert_allclose(
        data["parameters"]["k3"]["value"],
        3e10,
        rtol=1e-3,
        atol=0,
        err_msg="k3 through the CLI [N/m^3]",
    )
    assert {"rms_residual", "r2"} <= set(data["fit"])
    assert (tmp_path / "map.csv").read_text().startswith("displacement,velocity,count")


def _bad_files(tmp_path, good_text):
    lines = good_text.splitlines()
    header = lines[0].split(",")
    missing = [
        ",".join(c for i, c in enumerate(line.split(",")) if header[i] != "force") for line in lines
    ]
    nonnumeric = lines.copy()
    nonnumeric[5] = nonnumeric[5].replace(nonnumeric[5].split(",")[1], "abc", 1)
    nan = lines.copy()
    nan[7] = ",".join(["0.006", "nan", *nan[7].split(",")[2:]])
    backwards = lines.copy()
    backwards[3], backwards[4] = backwards[4], backwards[3]
    return {
        "missing column": ("\n".join(missing), "missing column 'force'"),
        "non-numeric cell": ("\n".join(nonnumeric), "non-numeric cell"),
        "NaN values": ("\n".join(nan), "non-finite"),
        "non-increasing time": ("\n".join(backwards), "not increasing"),
    }


def test_bad_input_exits_2_with_one_line(simulated_csv, tmp_path):
    for problem, (text, message) in _bad_files(tmp_path, simulated_csv.read_text()).items():
        path = tmp_path / f"{problem.replace(' ', '_')}.csv"
        path.write_text(text)
        out = tmp_path / "never.json"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "forcestate.cli",
                "identify",
                str(path),
                "--mass",
                "0.9",
                "--terms",
                "k1,b1",
                "--json",
                str(out),
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        assert proc.returncode == 2, f"{problem}: exit {proc.returncode}: {proc.stderr}"
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, f"{problem}: stderr is not one line: {proc.stderr}"
        assert str(path) in lines[0] and message in lines[0], f"{problem}: {lines[0]}"
        assert "Traceback" not in proc.stderr
        assert not out.exists(), f"{problem}: an output file was written"


def test_unknown_term_and_missing_option_are_one_line(simulated_csv, capsys):
    assert main(["identify", str(simulated_csv), "--mass", "1", "--terms", "k1,zz"]) == 2
    assert main(["identify", str(simulated_csv), "--terms", "k1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "unknown term 'zz'" in err[0] and "--mass" in err[1]


def test_explicit_observer_gains(simulated_csv, tmp_path):
    out = tmp_path / "observer.json"
    code = main(
        [
            "identify",
            str(simulated_csv),
            "--mass",
            "0.9",
            "--terms",
            "k1,b1,k3",
            "--estimator",
            "observer",
            "--observer-gains",
            "300,3e4,1e6",
            "--json",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert data["estimation"]["estimator"] == "observer"
    np.testing.assert_allclose(
        data["parameters"]["k1"]["value"],
        1e5,
        rtol=1e-4,
        atol=0,
        err_msg="k1 with explicit observer gains [N/m]",
    )
    assert (
        main(
            [
                "identify",
                str(simulated_csv),
                "--mass",
                "0.9",
                "--terms",
                "k1",
                "--observer-gains",
                "1,2,3",
            ]
        )
        == 2
    )


def test_python_dash_m_runs_the_same_command():
    """``python -m forcestate`` is the ``forcestate`` command: same output, same codes."""
    import forcestate

    done = subprocess.run(
        [sys.executable, "-m", "forcestate", "--version"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"forcestate {forcestate.__version__}"
    bad = subprocess.run(
        [sys.executable, "-m", "forcestate", "identify", "no-such-file.npz", "--mass", "1"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def _run_into_closed_pipe(argv, cwd):
    """``python -m forcestate ARGV`` with standard output a pipe whose reader has gone (as
    ``| head`` after its line, or ``| true``): every write to it fails (EPIPE)."""
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run(
            [sys.executable, "-m", "forcestate", *map(str, argv)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            cwd=cwd,
            timeout=600,
        )
    finally:
        os.close(write_end)


@pytest.fixture(scope="module")
def pipe_inputs(tmp_path_factory):
    """Two small records (CSV) and a model identified from the first, for the pipe runs."""
    from safety_support import write_csv

    folder = tmp_path_factory.mktemp("pipe")
    first = write_csv(folder / "rec.csv")
    second = write_csv(folder / "rec2.csv")
    model = folder / "model.json"
    argv = ["identify", first, "--mass", "1", "--terms", "k1,b1", "--json", model, "--quiet"]
    assert main([str(a) for a in argv]) == 0
    return {"rec": first, "rec2": second, "model": model}


SUMMARY_RUNS = {  # command -> (argv with {name} placeholders, the files it writes)
    "simulate": (
        "simulate --mass 1 --term k1=4000 --frequency 10 --amplitude 10 --cycles 6 --out s.csv",
        ("s.csv",),
    ),
    "identify": (
        "identify {rec} --mass 1 --terms k1,b1 --json i.json --map-csv m.csv",
        ("i.json", "m.csv"),
    ),
    "identify streamed": (
        "identify {rec} --mass 1 --terms k1,b1 --chunk-size 256 --json c.json",
        ("c.json",),
    ),
    "identify joint": ("identify {rec} {rec2} --mass 1 --terms k1,b1 --json j.json", ("j.json",)),
    "identify --json -": (
        "identify {rec} --mass 1 --terms k1,b1 --json - --map-csv d.csv",
        ("d.csv",),
    ),
    "reconstruct": ("reconstruct {model} {rec} --json r.json --out r.csv", ("r.json", "r.csv")),
    "memory": ("memory {rec} --mass 1 --json mem.json", ("mem.json",)),
    "batch": ("batch {rec} {rec2} --mass 1 --terms k1,b1 --json b.json", ("b.json",)),
    "plan": ("plan --mass 1 --stiffness 4000 --json p.json", ("p.json",)),
}


@pytest.mark.parametrize("command", list(SUMMARY_RUNS))
def test_a_closed_stdout_never_loses_the_outputs(command, pipe_inputs, tmp_path):
    """B5: the reader of standard output gone (``| true``, ``| head -1``) must not undo the
    outputs: every file is written whole, the exit code is 0 and stderr stays clean."""
    template, written = SUMMARY_RUNS[command]
    argv = template.format(**{k: str(v) for k, v in pipe_inputs.items()}).split()
    done = _run_into_closed_pipe(argv, tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr
    for name in written:
        path = tmp_path / name
        assert path.is_file(), f"{command}: {name} lost when stdout's reader went away"
        text = path.read_text()
        if name.endswith(".json"):
            assert json.loads(text), f"{command}: {name} is empty"
        else:
            assert len(text.splitlines()) > 2, f"{command}: {name} is incomplete"
    assert not list(tmp_path.glob(".*.tmp")), "a staged temporary was left behind"


class _OutputProbe:
    """A standard output that notes, at its first write, whether the files exist."""

    def __init__(self, paths):
        self.paths, self.existed, self.text = paths, None, []

    def write(self, text):
        if self.existed is None:
            self.existed = [path.is_file() for path in self.paths]
        self.text.append(text)
        return len(text)

    def flush(self):
        pass


@pytest.mark.parametrize("command", ["identify", "plan"])
def test_the_summary_is_printed_after_the_outputs_are_committed(
    command, pipe_inputs, tmp_path, monkeypatch
):
    template, written = SUMMARY_RUNS[command]
    argv = template.format(**{k: str(v) for k, v in pipe_inputs.items()}).split()
    paths = [tmp_path / name for name in written]
    argv = [str(tmp_path / a) if a in written else a for a in argv]
    probe = _OutputProbe(paths)
    monkeypatch.setattr(sys, "stdout", probe)
    assert main(argv) == 0
    assert probe.text, "no summary printed"
    assert probe.existed == [True] * len(paths), "the summary came before the outputs"


def test_batch_refuses_terms_auto_before_any_work(tmp_path, capsys):
    """B11: pooling adds up statistics of one term list; ``--terms auto`` (a selection per
    record) is refused at once, in one line saying why, before any record is read."""
    missing = [tmp_path / "not-read-a.h5", tmp_path / "not-read-b.h5"]
    argv = ["batch", *map(str, missing), "--mass", "1", "--terms", " auto ", "--json", "b.json"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("forcestate: error:"), err
    assert "--terms" in err[0] and "pooled" in err[0] and "term list" in err[0], err
    assert not (tmp_path / "b.json").exists()
