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
