"""What ``forcestate identify`` imports on its in-memory paths (the start-up cost).

Each run is a fresh interpreter: the modules a command loads are those its path uses.
The streaming engine (``forcestate.stream``, 0.3 s with its kernels) is not loaded by an
in-memory run, and scipy.signal (0.7-0.9 CPU-s: it loads scipy.stats) by none of these.
The default run (given mass, fixed terms), ``--fit-mass`` and ``--terms auto`` load
neither numba (0.5-0.9 CPU-s to import, about as much again for the first dispatch of its
cached kernels) nor scipy.linalg or scipy.special (0.3-0.7 CPU-s of scipy's array-API layer
on the 2-core test machine).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

PROBE = (
    "import json, sys\n"
    "from forcestate.cli import main\n"
    "code = main(sys.argv[1:])\n"
    "names = ('forcestate.stream', 'scipy.signal', 'scipy.stats', 'scipy.optimize',\n"
    "         'numba', 'scipy.linalg', 'scipy.special', 'scipy')\n"
    "print(json.dumps({'code': code, 'loaded': [n for n in names if n in sys.modules]}))\n"
)


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """A 2e4-sample cubic + Coulomb joint at 1 kHz with all channels (.npz)."""
    rate, n = 1000.0, 20000
    t = np.arange(n) / rate
    x = 1e-3 * np.sin(2 * np.pi * 5.0 * t) * (1.0 + 0.3 * np.sin(2 * np.pi * 0.3 * t))
    v = np.gradient(x, t)
    a = np.gradient(v, t)
    force = 0.9 * a + 1e5 * x + 2e9 * x**3 + 20.0 * v + 3.0 * np.sign(v)
    noise = np.random.default_rng(5).standard_normal((3, n))
    path = tmp_path_factory.mktemp("imports") / "rec.npz"
    np.savez(
        path,
        time=t,
        force=force + 0.01 * noise[0],
        acceleration=a + 0.01 * noise[1],
        displacement=x + 1e-8 * noise[2],
    )
    return path


def _loaded(args) -> list:
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *args], capture_output=True, text=True, check=True
    )
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["code"] == 0, done.stderr
    return seen["loaded"]


@pytest.mark.parametrize(
    ("options", "allowed"),
    [
        (["--mass", "0.9", "--terms", "k1,b1,k3,f_f"], []),
        # the band filter (forcestate.zero_phase) is numpy: no numba, no scipy
        (["--fit-mass", "--terms", "k1,b1,k3,f_f"], []),
        # the selection's solves (fit/blockstats) are numpy's
        (["--mass", "0.9", "--terms", "auto"], []),
    ],
)
def test_in_memory_identify_loads_only_its_path(record, tmp_path, options, allowed):
    out = tmp_path / "r.json"
    loaded = _loaded(["identify", str(record), *options, "--json", str(out), "--quiet"])
    assert out.is_file()
    assert sorted(loaded) == sorted(allowed), loaded


def test_streamed_identify_still_loads_the_engine(record, tmp_path):
    out = tmp_path / "r.json"
    options = ["--mass", "0.9", "--terms", "k1,b1", "--chunk-size", "8192"]
    loaded = _loaded(["identify", str(record), *options, "--json", str(out), "--quiet"])
    assert "forcestate.stream" in loaded, loaded


def test_version_loads_neither_numpy_nor_metadata():
    """``forcestate --version`` parses and prints: no numpy, no reader, no importlib.metadata
    (the version is written once, in forcestate/version.py, and pyproject reads it there)."""
    probe = (
        "import json, sys\n"
        "from forcestate.cli import main\n"
        "code = main(['--version'])\n"
        "names = ('numpy', 'importlib.metadata', 'forcestate.io.atomic', 'forcestate.io.readers')\n"
        "print(json.dumps({'code': code, 'loaded': [n for n in names if n in sys.modules]}))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    lines = done.stdout.strip().splitlines()
    seen = json.loads(lines[-1])
    assert seen == {"code": 0, "loaded": []}, seen
    assert lines[0].startswith("forcestate "), lines


def test_version_is_the_installed_metadata():
    """The one version string is what pip installed (pyproject's dynamic version)."""
    import importlib.metadata

    import forcestate

    assert importlib.metadata.version("forcestate") == forcestate.__version__
