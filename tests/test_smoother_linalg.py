"""The smoother design's numpy linear algebra against scipy.linalg (issue 13).

The default path does not import scipy.linalg (0.4-0.55 s of a fresh command): the process
noise in closed form, the Riccati equation by eigenvectors (doubling as the fallback), the
Lyapunov equation by the direct Kronecker solve.  scipy stays the reference here.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy import linalg

from forcestate.estimation import smoother_gains
from forcestate.estimation.smoother_design import (
    _doubling_dare,
    _eigen_dare,
    discrete_lyapunov,
    process_noise,
    scaled_model,
)

FS = 1000.0
OPTIONS = {"bias_frequency": 0.5, "drift_frequency": 1.0}


def _van_loan(n: int, q_jerk: float, q_bias: float):
    a = np.zeros((n, n))
    a[0, 1] = a[1, 2] = 1.0
    qc = np.zeros((n, n))
    qc[2, 2] = q_jerk
    if n == 4:
        qc[3, 3] = q_bias
    vanloan = linalg.expm(np.block([[-a, qc], [np.zeros((n, n)), a.T]]))
    transition = vanloan[n:, n:].T
    covariance = transition @ vanloan[:n, n:]
    return transition, 0.5 * (covariance + covariance.T)


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("q_jerk", [1e-12, 1e-3, 1.0, 1e4])
def test_process_noise_closed_form_equals_van_loan(n, q_jerk):
    q_bias = 3e-7 if n == 4 else 0.0
    transition, covariance = process_noise(n, q_jerk, q_bias)
    ref_transition, ref_covariance = _van_loan(n, q_jerk, q_bias)
    # expm's rounding is relative to the norm of Van Loan's block matrix, max(1, q_jerk)
    np.testing.assert_allclose(
        transition,
        ref_transition,
        rtol=0,
        atol=1e-14 * max(1.0, q_jerk),
        err_msg="transition F (scaled)",
    )
    np.testing.assert_allclose(
        covariance,
        ref_covariance,
        rtol=1e-13,
        atol=1e-15 * q_jerk,
        err_msg="process-noise covariance Q (scaled)",
    )


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("n", [3, 4, 6])
def test_discrete_lyapunov_equals_scipy(seed, n):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    a *= 0.95 / np.max(np.abs(np.linalg.eigvals(a)))  # stable
    b = rng.standard_normal((n, n))
    q = b @ b.T
    ours = discrete_lyapunov(a, q)
    ref = linalg.solve_discrete_lyapunov(a, q)
    np.testing.assert_allclose(
        ours, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)), err_msg="Lyapunov solution X"
    )
    np.testing.assert_allclose(
        a @ ours @ a.T + q - ours,
        0.0,
        atol=1e-11 * np.max(np.abs(ref)),
        err_msg="Lyapunov residual",
    )


@pytest.mark.parametrize(
    "noise",
    [
        {"displacement": 2e-6, "acceleration": 1e-2},
        {"velocity": 2e-4, "acceleration": 1e-2},
        {"displacement": 2e-6},
        {"acceleration": 1e-2},
    ],
)
@pytest.mark.parametrize("jerk", [1e-2, 1e2, 1e6])
def test_riccati_numpy_solvers_equal_schur(noise, jerk):
    model = scaled_model(FS, noise, jerk, **OPTIONS)
    n = model.n_states
    transition, covariance = process_noise(n, model.jerk, 1e-9 if n == 4 else 0.0)
    args = (transition.T, model.observation.T, covariance, model.noise_covariance)
    doubling = _doubling_dare(*args)
    try:
        schur = linalg.solve_discrete_are(*args)
    except ValueError:  # the Schur method fails on the wide scales of acceleration only
        schur = None
    eigen = _eigen_dare(*args)
    ref = doubling if schur is None else schur
    scale = np.max(np.abs(ref))
    if eigen is not None:
        np.testing.assert_allclose(
            eigen, ref, rtol=0, atol=1e-9 * scale, err_msg="eigenvector DARE vs Schur/doubling"
        )
    if schur is not None:
        np.testing.assert_allclose(
            doubling, schur, rtol=0, atol=1e-9 * scale, err_msg="doubling vs Schur"
        )
    a, b, q, r = args
    for x in (doubling, eigen):
        if x is None:
            continue
        gain = np.linalg.solve(r + b.T @ x @ b, b.T @ x @ a)
        residual = a.T @ x @ a - x + q - a.T @ x @ b @ gain
        assert np.max(np.abs(residual)) <= 1e-8 * scale, "Riccati residual"


@pytest.mark.parametrize(
    "noise",
    [{"displacement": 2e-6, "acceleration": 1e-2}, {"velocity": 2e-4, "acceleration": 1e-2}],
)
def test_final_design_equals_the_scipy_design(noise):
    """The gains' Riccati solution and Kalman gain as the design computed them with scipy
    (Van Loan's expm, solve_discrete_are, solve(assume_a="pos")), to rounding."""
    gains = smoother_gains(FS, noise, 30.0, **OPTIONS)
    model = scaled_model(FS, noise, 30.0, **OPTIONS)
    n, hs, rs = model.n_states, model.observation, model.noise_covariance
    transition, covariance = _van_loan(n, model.jerk, gains._modal["q_bias"])
    pred = linalg.solve_discrete_are(transition.T, hs.T, covariance, rs)
    pred = 0.5 * (pred + pred.T)
    ks = linalg.solve(hs @ pred @ hs.T + rs, hs @ pred, assume_a="pos").T
    ours = gains._modal["predicted"]
    d = np.sqrt(np.outer(np.diag(pred), np.diag(pred)))
    np.testing.assert_allclose(
        ours / d, pred / d, rtol=0, atol=1e-10, err_msg="predicted covariance P (normalised)"
    )
    ours_k = np.linalg.solve(hs @ ours @ hs.T + rs, hs @ ours).T
    np.testing.assert_allclose(
        ours_k, ks, rtol=1e-9, atol=1e-12 * np.max(np.abs(ks)), err_msg="Kalman gain K (scaled)"
    )
    smoothed = linalg.solve_discrete_lyapunov(
        _rts_gain(ours, ks, hs, transition),
        _lyapunov_rhs(ours, ks, hs, transition),
    )
    scale = np.diag(gains._modal["scale"])
    ref_si = scale @ smoothed @ scale
    d = np.sqrt(np.outer(np.diag(ref_si), np.diag(ref_si)))
    np.testing.assert_allclose(
        gains.smoothed_covariance / d,
        ref_si / d,
        rtol=0,
        atol=1e-10,
        err_msg="smoothed covariance P_s (normalised)",
    )


def _rts_gain(pred, ks, hs, transition):
    filt = (np.eye(pred.shape[0]) - ks @ hs) @ pred
    return filt @ transition.T @ np.linalg.inv(pred)


def _lyapunov_rhs(pred, ks, hs, transition):
    filt = (np.eye(pred.shape[0]) - ks @ hs) @ pred
    gain = _rts_gain(pred, ks, hs, transition)
    return filt - gain @ pred @ gain.T


def test_default_design_does_not_import_scipy_linalg():
    """A fresh interpreter's smoother design: no forcestate module imports scipy.linalg.

    (numba itself imports scipy.linalg for its BLAS; an import whose importer is numba is
    not counted, so this holds before and after the smoother's kernels leave numba.)
    """
    script = textwrap.dedent(
        """
        import builtins, sys
        importers = []
        original = builtins.__import__
        def spy(name, globals=None, locals=None, fromlist=(), level=0):
            wanted = name.startswith("scipy.linalg") or (
                name == "scipy" and fromlist and "linalg" in fromlist
            )
            if wanted:
                importers.append((globals or {}).get("__name__", "?"))
            return original(name, globals, locals, fromlist, level)
        builtins.__import__ = spy
        import numpy as np
        import forcestate
        rng = np.random.default_rng(3)
        t = np.arange(20000) / 1000.0
        x = 1e-3 * np.sin(2 * np.pi * 5 * t) + 1e-3 * np.sin(2 * np.pi * 13 * t)
        a = -((2 * np.pi * 5) ** 2) * 1e-3 * np.sin(2 * np.pi * 5 * t)
        a = a - (2 * np.pi * 13) ** 2 * 1e-3 * np.sin(2 * np.pi * 13 * t)
        rec = forcestate.Recording.from_arrays(
            sample_rate=1000.0,
            force=0.9 * a + 100 * x + rng.standard_normal(t.size),
            displacement=x + 1e-6 * rng.standard_normal(t.size),
            acceleration=a + 1e-2 * rng.standard_normal(t.size),
        )
        from forcestate.estimation.smoother import smoother_states
        states = smoother_states(rec)
        assert "jerk_intensity" in states.design.estimated
        ours = sorted({m for m in importers if m.startswith("forcestate")})
        print("OURS", ",".join(ours))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=True
    )
    line = next(row for row in out.stdout.splitlines() if row.startswith("OURS"))
    assert line == "OURS ", f"forcestate modules importing scipy.linalg: {line[5:]}"


# design_smoother on the seeded multisine of tests/test_smoother_gcv.py (2^16 samples,
# seed 5) as the design computed it with scipy.linalg and the former GCV code (commit
# 246f98d): jerk intensity [m^2/s^5], K[0, 0] (SI), smoothed velocity std [m/s]
FORMER_DESIGNS = {
    ("displacement", "acceleration"): (
        4.086738520436799,
        0.13752582189616838,
        3.866353521556066e-05,
    ),
    ("velocity", "acceleration"): (
        2.258360954758088,
        0.0009107233260303712,
        3.9467981047025884e-05,
    ),
    ("acceleration",): (0.9644470558806293, 2.4419358751441e-07, 9.342499522122115e-05),
    ("displacement",): (82.63072592180085, 0.6492338430104252, 0.0003095469067352431),
}


@pytest.mark.parametrize("channels", list(FORMER_DESIGNS))
def test_design_equals_the_former_scipy_design(channels):
    from forcestate.estimation import design_smoother
    from test_smoother_gcv import _multisine

    measured, noise = _multisine(1 << 16, 5, channels)
    gains = design_smoother(FS, noise_std=noise, **OPTIONS, **measured)
    jerk, gain, velocity_std = FORMER_DESIGNS[channels]
    np.testing.assert_allclose(
        gains.jerk_intensity, jerk, rtol=1e-12, err_msg="jerk intensity (the search's choice)"
    )
    np.testing.assert_allclose(
        gains.kalman_gain[0, 0], gain, rtol=1e-9, err_msg="Kalman gain K[0, 0]"
    )
    np.testing.assert_allclose(
        gains.std["velocity"], velocity_std, rtol=1e-9, err_msg="smoothed velocity std"
    )


def test_design_reads_a_bounded_part_of_long_records(monkeypatch):
    """The jerk search's segment and the noise floors' blocks do not grow with the record:
    the design's cost is independent of the record's length."""
    from forcestate.estimation import design_smoother, smoother_gcv, smoother_noise
    from test_smoother_gcv import _multisine

    seen = {"segment": [], "floor": []}
    spectrum, blocks = smoother_gcv.segment_spectrum, smoother_noise.bounded_blocks

    def spy_spectrum(whitened):
        seen["segment"].append(whitened.shape[1])
        return spectrum(whitened)

    def spy_blocks(values, *args, **kwargs):
        out = blocks(values, *args, **kwargs)
        seen["floor"].append(out.size)
        return out

    monkeypatch.setattr(smoother_noise, "segment_spectrum", spy_spectrum)
    monkeypatch.setattr(smoother_noise, "bounded_blocks", spy_blocks)
    for n_samples in (1 << 19, 1 << 21):
        measured, noise = _multisine(n_samples, 5)
        design_smoother(
            FS, noise_std={"acceleration": noise["acceleration"]}, **OPTIONS, **measured
        )
    assert seen["segment"] == [1 << 17, 1 << 17], "jerk-search segment length [samples]"
    assert max(seen["floor"]) <= smoother_noise.FLOOR_SAMPLES, "noise-floor samples read"


# design_smoother estimating everything (noise levels and jerk intensity) on the seeded
# multisine (300 000 samples, seed 7) as the per-sample edge runs and the double-sum T
# computed it (before their closed forms): jerk intensity [m^2/s^5], K[0, 0] (SI),
# smoothed velocity std [m/s]
ESTIMATED_DESIGNS = {
    ("displacement", "acceleration"): (
        4.10173422638002,
        0.13748714101780354,
        3.871794825399047e-05,
    ),
    ("velocity", "acceleration"): (
        1.7805608097265206,
        0.0009101851899594985,
        3.793237123959957e-05,
    ),
}


@pytest.mark.parametrize("channels", list(ESTIMATED_DESIGNS))
def test_estimated_design_equals_the_design_before_the_closed_forms(channels):
    from forcestate.estimation import design_smoother
    from test_smoother_gcv import _multisine

    measured, _ = _multisine(300_000, 7, channels)
    gains = design_smoother(FS, **OPTIONS, **measured)
    assert gains.estimated == (*channels, "jerk_intensity"), "what the design estimated"
    jerk, gain, velocity_std = ESTIMATED_DESIGNS[channels]
    np.testing.assert_allclose(
        gains.jerk_intensity, jerk, rtol=1e-12, err_msg="jerk intensity (the search's choice)"
    )
    np.testing.assert_allclose(
        gains.kalman_gain[0, 0], gain, rtol=1e-9, err_msg="Kalman gain K[0, 0]"
    )
    np.testing.assert_allclose(
        gains.std["velocity"], velocity_std, rtol=1e-9, err_msg="smoothed velocity std"
    )


@pytest.mark.parametrize(
    ("channels", "missing"),
    [(("displacement", "acceleration"), "bias_frequency"), (("acceleration",), "drift_frequency")],
)
def test_design_names_a_missing_frequency_instead_of_failing_every_trial(channels, missing):
    """``design_smoother`` without the frequency its model needs: that one line (before, every
    jerk trial was refused and the message was "no jerk intensity gives a usable smoother")."""
    from forcestate.errors import InputError
    from forcestate.estimation import design_smoother

    rng = np.random.default_rng(4)
    t = np.arange(4096) / 1000.0
    x = 1e-3 * np.sin(2 * np.pi * 10 * t)
    signals = {
        "displacement": x + 1e-6 * rng.standard_normal(t.size),
        "acceleration": -((2 * np.pi * 10) ** 2) * x + 1e-2 * rng.standard_normal(t.size),
    }
    given = {name: signals[name] for name in channels}
    with pytest.raises(InputError, match=f"^{missing} \\[Hz\\] is needed") as info:
        design_smoother(1000.0, **given)
    assert "\n" not in str(info.value)
    other = "drift_frequency" if missing == "bias_frequency" else "bias_frequency"
    gains = design_smoother(1000.0, **given, **{missing: 1.0, other: 1.0})
    assert gains.jerk_intensity > 0, "with the frequency given the design runs"
