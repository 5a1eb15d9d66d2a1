"""Broken data are refused with one line naming file, channel and problem; odd data warn."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from forcestate import identify, modulated_sine, simulate
from forcestate.cli import main
from forcestate.errors import InputError
from forcestate.io import read_csv, read_npz

G = 9.80665


@functools.lru_cache(maxsize=1)
def known():
    exc = modulated_sine(5.0, 10.0, 20, 512.0)
    return simulate({"k1": 1000.0, "b1": 2.0}, 1.0, exc.force, exc.sample_rate)


def columns(**changes):
    sim = known()
    out = {
        "time": sim.time.copy(),
        "force": sim.force.copy(),
        "acceleration": sim.acceleration.copy(),
        "displacement": sim.displacement.copy(),
    }
    out.update(changes)
    return {k: v for k, v in out.items() if v is not None}


def write_csv(path, cols, header=None):
    names = header or list(cols)
    rows = [",".join(names)]
    for values in zip(*cols.values(), strict=True):
        rows.append(",".join(v if isinstance(v, str) else repr(float(v)) for v in values))
    path.write_text("\n".join(rows) + "\n")
    return path


def test_nan_and_inf_are_counted_and_located(tmp_path):
    acc = known().acceleration.copy()
    acc[[10, 11, 400]] = np.nan
    acc[900] = np.inf
    path = write_csv(tmp_path / "nan.csv", columns(acceleration=acc))
    with pytest.raises(InputError) as info:
        read_csv(path)
    message = str(info.value)
    assert "channel 'acceleration'" in message and str(path) in message
    assert "4 non-finite value(s) (3 NaN, 1 inf)" in message and "10, 11, 400, 900" in message


def test_non_numeric_cell_names_row_and_column(tmp_path):
    force = [repr(float(v)) for v in known().force]
    force[5] = "overload"
    path = write_csv(tmp_path / "text.csv", columns(force=force))
    with pytest.raises(InputError, match=r"channel 'force': non-numeric cell 'overload' in row 7"):
        read_csv(path)


def test_duplicate_and_missing_channels(tmp_path):
    cols = columns()
    path = write_csv(tmp_path / "dup.csv", cols, ["time", "force", "acceleration", "Force"])
    with pytest.raises(InputError, match="duplicate channel 'Force'"):
        read_csv(path)
    path = write_csv(tmp_path / "nof.csv", columns(force=None))
    with pytest.raises(InputError, match="no force channel"):
        read_csv(path)
    path = write_csv(tmp_path / "nom.csv", columns(acceleration=None, displacement=None))
    with pytest.raises(InputError, match="no motion channel"):
        read_csv(path)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda t: np.concatenate([t[:100], t[99:-1]]), "not increasing at sample 100"),
        (lambda t: np.concatenate([t[:300], t[301:], [t[-1] + 1]]), "gap"),
        (lambda t: t + 0.4 * (t[1] - t[0]) * (np.arange(t.size) == 500), "not uniformly sampled"),
    ],
)
def test_bad_time_columns(tmp_path, mutate, match):
    path = write_csv(tmp_path / "time.csv", columns(time=mutate(known().time)))
    with pytest.raises(InputError, match=match):
        read_csv(path)


def test_time_jitter_warns(tmp_path):
    t = known().time
    jitter = 0.05 * (t[1] - t[0]) * np.sin(np.arange(t.size))
    recording = read_csv(write_csv(tmp_path / "jitter.csv", columns(time=t + jitter)))
    assert any("jitters" in w for w in recording.warnings)


def test_mismatched_lengths_and_too_few_samples(tmp_path):
    sim = known()
    path = tmp_path / "short.npz"
    np.savez(path, force=sim.force, acceleration=sim.acceleration[:-3], sample_rate=512.0)
    with pytest.raises(InputError, match="has 2046 samples but 'force' has 2049"):
        read_npz(path)
    np.savez(path, force=sim.force[:10], acceleration=sim.acceleration[:10], sample_rate=512.0)
    with pytest.raises(InputError, match="only 10 samples"):
        read_npz(path)


def test_too_few_cycles(tmp_path):
    sim = known()
    n = 120  # about 1.2 cycles at 5 Hz
    cols = {k: v[:n] for k, v in columns().items()}
    with pytest.raises(InputError, match="excitation cycle"):
        read_csv(write_csv(tmp_path / "few.csv", cols))
    assert sim.force.size > n


def test_constant_channel(tmp_path):
    path = write_csv(tmp_path / "flat.csv", columns(displacement=np.full(known().force.size, 1e-3)))
    with pytest.raises(InputError, match="channel 'displacement': is constant"):
        read_csv(path)


def test_clipped_channel_is_an_error_and_a_touch_is_a_warning(tmp_path):
    acc = known().acceleration
    limit = 0.6 * np.max(np.abs(acc))
    path = write_csv(tmp_path / "clip.csv", columns(acceleration=np.clip(acc, -limit, limit)))
    with pytest.raises(InputError, match="channel 'acceleration': is clipped"):
        read_csv(path)
    touched = acc.copy()
    peak = int(np.argmax(touched))
    touched[peak + 1] = touched[peak]
    recording = read_csv(write_csv(tmp_path / "touch.csv", columns(acceleration=touched)))
    assert any("may be clipped" in w for w in recording.warnings)


def test_displacement_in_mm_read_as_metres(tmp_path):
    path = write_csv(tmp_path / "mm.csv", columns(displacement=known().displacement * 1e3))
    with pytest.raises(InputError, match=r"disagree in magnitude by a factor 0\.00099"):
        read_csv(path)


def test_acceleration_in_g_read_as_si_and_lenient_mode(tmp_path):
    path = write_csv(tmp_path / "g.csv", columns(acceleration=known().acceleration / G))
    with pytest.raises(InputError, match=r"near 0\.1 or 9\.8 g vs m/s"):
        read_csv(path)
    recording = read_csv(path, strict=False)
    assert any("disagree in magnitude" in w for w in recording.warnings)
    result = identify(recording, mass=1.0, terms="k1,b1")
    assert any("disagree in magnitude" in w for w in result.warnings), "carried into the result"


def test_inverted_sign_and_huge_displacement(tmp_path):
    path = write_csv(tmp_path / "sign.csv", columns(acceleration=-known().acceleration))
    with pytest.raises(InputError, match="opposite signs"):
        read_csv(path)
    path = write_csv(
        tmp_path / "big.csv",
        columns(displacement=known().displacement * 1e3, acceleration=None),
    )
    with pytest.raises(InputError, match="implausibly large"):
        read_csv(path)


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    acc = known().acceleration.copy()
    acc[7] = np.nan
    path = write_csv(tmp_path / "nan.csv", columns(acceleration=acc))
    out = tmp_path / "out.json"
    code = main(["identify", str(path), "--mass", "1", "--terms", "k1,b1", "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("forcestate: error:") and "sample(s) 7" in err
    assert not out.exists()


def test_time_base_equals_a_least_squares_line_and_the_checks_equal_plain_numpy():
    """Independent references: numpy.polyfit for the rate and start, and whole-array numpy
    for the clipping count and the hysteresis crossings of the compiled passes."""
    from forcestate.io import validate

    rng = np.random.default_rng(3)
    n, fs = 300_001, 2500.0
    time = 12.5 + np.arange(n) / fs + 0.004 / fs * rng.standard_normal(n)  # 0.4 % jitter
    rate, start, warnings = validate.time_base(time, source="x")
    slope, intercept = np.polyfit(np.arange(n, dtype=float), time, 1)
    np.testing.assert_allclose(rate, 1.0 / slope, rtol=1e-12, err_msg="rate [Hz] vs polyfit")
    np.testing.assert_allclose(start, time[0], rtol=0, atol=0, err_msg="start [s]")
    worst = np.max(np.abs(time - (intercept + slope * np.arange(n)))) / slope
    assert warnings == [
        f"x: time jitters by up to {100 * worst:.1f} % of a step; treated as uniform at "
        f"{1.0 / slope:.6g} Hz"
    ]
    signal = np.sin(2 * np.pi * 3.0 * np.arange(n) / fs) + 0.01 * rng.standard_normal(n)
    signal[1000:1010] = signal.max()  # a flat run at the upper rail
    low, high = signal.min(), signal.max()
    tolerance = 1e-9 * (high - low)
    at = signal >= high - tolerance
    expected = int(at.sum()) if (at[1:] & at[:-1]).any() else 0
    at = signal <= low + tolerance
    expected += int(at.sum()) if (at[1:] & at[:-1]).any() else 0
    found = validate.check_clipping(signal, source="x", channel="force")
    assert found == [f"x: channel 'force' may be clipped ({expected} samples at its extremes)"]
    centred = signal - signal.mean()
    level = 0.1 * np.sqrt(np.mean(centred**2))
    signs = np.where(centred > level, 1, np.where(centred < -level, -1, 0))
    signs = signs[signs != 0]
    assert validate.count_cycles(signal) == np.count_nonzero(np.diff(signs)) / 2.0


def test_npz_unused_text_array_is_skipped_and_a_picked_one_refused(tmp_path):
    """An unused string array refused the whole record ("channel 'note': array has
    non-numeric dtype <U5"); now only a picked one is, with the same words."""
    path = tmp_path / "rec.npz"
    cols = columns()
    np.savez(path, **cols, note=np.array("hello"), flags=np.zeros(3, bool))
    recording = read_npz(path)
    np.testing.assert_array_equal(recording.force, cols["force"], err_msg="force")
    np.savez(path, **columns(force=known().force.astype(str)), note=np.array("hello"))
    with pytest.raises(InputError) as error:
        read_npz(path)
    assert str(error.value) == f"{path}: channel 'force': array has non-numeric dtype <U32"
    np.savez(path, **columns(), note=np.array("hello"))
    with pytest.raises(InputError, match="channel 'note': array has non-numeric dtype <U5"):
        read_npz(path, channels=["force=note"])
    np.savez(path, **columns(displacement=known().displacement + 0j))
    with pytest.raises(InputError, match="channel 'displacement': array has non-numeric dtype"):
        read_npz(path)


@pytest.mark.parametrize("factor", [1e-200, 2.0**-700, 1e-300, 1e140])
def test_count_cycles_does_not_depend_on_the_unit(factor):
    """A force scaled by 1e-200 counted 0 cycles (its squares underflowed)."""
    from forcestate.io import validate

    force = known().force
    cycles = validate.count_cycles(force)
    assert cycles >= 10
    assert validate.count_cycles(force * factor) == cycles, factor
    assert validate.check_cycles(force * factor, source="x", channel="force") == []


def test_tiny_force_in_a_csv_is_refused_for_its_size_not_for_no_cycles(tmp_path):
    cols = {k: v if k == "time" else v * 1e-200 for k, v in columns().items()}
    with pytest.raises(InputError, match=r"peak displacement .* implausibly small"):
        read_csv(write_csv(tmp_path / "tiny.csv", cols))
