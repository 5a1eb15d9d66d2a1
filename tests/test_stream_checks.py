"""The pieces of a streamed record's checks (:mod:`forcestate.stream.checks`): a column
read in spans gives the in-memory checks' results bitwise (the same blocked passes, the
same mean), and the whole-record finite pass refuses in the in-memory words."""

from __future__ import annotations

import numpy as np
import pytest

from forcestate.errors import InputError
from forcestate.io import validate
from forcestate.stream import checks
from forcestate.stream.checks import SpanColumn, pairwise_sum, span_extremes
from forcestate.stream.layout import ScaledColumn


def _signal(n: int, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    return 40.0 * np.sin(2 * np.pi * 3.0 * t) + 17.0 + rng.normal(scale=2.0, size=n)


@pytest.mark.parametrize("n", [1, 7, 129, 4097, 65_537, 1_000_003, 3_000_017])
@pytest.mark.parametrize("limit", [1 << 10, 1 << 16, None])
def test_pairwise_sum_is_numpys_mean_bitwise(n, limit):
    values = _signal(n)
    total = pairwise_sum(lambda lo, hi: values[lo:hi], n, limit)
    assert total / n == np.mean(values), (n, limit, total / n - np.mean(values))


@pytest.fixture(params=[4096, 100_000, 1 << 20], ids=["span 4096", "span 1e5", "span 2^20"])
def span(request, monkeypatch):
    """Spans shorter than, unaligned with and longer than the checks' 2^16-sample blocks."""
    monkeypatch.setattr(checks, "SPAN", request.param)
    return request.param


def test_checks_on_a_column_read_in_spans_equal_the_array_read_whole(span):
    values = _signal(400_001)
    column = SpanColumn(values)
    assert np.mean(column) == np.mean(values)
    assert validate.count_cycles(column) == validate.count_cycles(values)
    extremes = (float(values.min()), float(values.max()))
    clipped = np.clip(values, -10.0, 50.0)
    bounds = (float(clipped.min()), float(clipped.max()))
    for data, limits in ((values, extremes), (clipped, bounds)):
        try:
            expected = validate.check_clipping(data, source="r", channel="f", extremes=limits)
        except InputError as refusal:
            with pytest.raises(InputError) as streamed:
                validate.check_clipping(SpanColumn(data), source="r", channel="f", extremes=limits)
            assert str(streamed.value) == str(refusal)
        else:
            got = validate.check_clipping(
                SpanColumn(data), source="r", channel="f", extremes=limits
            )
            assert got == expected
    displacement = np.sin(np.arange(400_001) / 50.0) * 1e-3
    acceleration = -displacement * (1000.0 / 50.0) ** 2
    expected = validate.kinematic_ratio(displacement, acceleration, 1000.0)
    got = validate.kinematic_ratio(SpanColumn(displacement), SpanColumn(acceleration), 1000.0)
    assert got == expected


@pytest.mark.parametrize("n", [5_001, 1_100_001])  # the median step of all steps / of blocks
def test_time_base_of_a_column_read_in_spans_is_bitwise(span, n):
    rng = np.random.default_rng(2)
    time = 12.5 + np.arange(n) / 2000.0 + rng.uniform(-1e-5, 1e-5, size=n)  # 2 % jitter
    expected = validate.time_base(time, source="r")
    assert "jitters" in expected[2][0], expected
    assert validate.time_base(SpanColumn(time), source="r") == expected
    gapped = np.delete(time, np.arange(3000, 3007))
    with pytest.raises(InputError) as refusal:
        validate.time_base(gapped, source="r")
    with pytest.raises(InputError) as streamed:
        validate.time_base(SpanColumn(gapped), source="r")
    assert str(streamed.value) == str(refusal.value) and "gap" in str(refusal.value)
    swapped = time.copy()
    swapped[[n - 10, n - 9]] = swapped[[n - 9, n - 10]]
    with pytest.raises(InputError) as refusal:
        validate.time_base(swapped, source="r")
    with pytest.raises(InputError) as streamed:
        validate.time_base(SpanColumn(swapped), source="r")
    assert str(streamed.value) == str(refusal.value) and "not increasing" in str(refusal.value)


def test_a_column_read_in_spans_slices_and_indexes_like_the_array(span):
    values = _signal(250_000)
    column = SpanColumn(values)
    assert column.size == len(column) == 250_000 and column.shape == (250_000,)
    for lo, hi in ((0, 10), (4095, 4097), (99_999, 200_001), (249_990, 260_000), (7, 7)):
        np.testing.assert_array_equal(column[lo:hi], values[lo:hi], err_msg=f"{lo}:{hi}")
    assert (
        column[0] == values[0] and column[-1] == values[-1] and column[123_456] == values[123_456]
    )
    np.testing.assert_array_equal(np.asarray(column), values, err_msg="whole")
    with pytest.raises(IndexError):
        column[250_000]
    with pytest.raises(TypeError):
        column[::2]
    assert not column[0:10].flags.writeable  # the cache is not the callers' to change


def _refusal(function, *args, **keywords) -> str:
    with pytest.raises(InputError) as refusal:
        function(*args, **keywords)
    return str(refusal.value)


@pytest.mark.parametrize(
    "change",
    [
        lambda v: v.__setitem__(slice(10, 19), np.nan),  # more than five: "..."
        lambda v: v.__setitem__(-1, -np.inf),
        lambda v: v.__setitem__(123_456, np.nan),
        lambda v: v.__setitem__(5, 1e200),  # finite, too large
    ],
    ids=["nine NaN", "last inf", "one NaN", "overflow"],
)
def test_span_extremes_refuses_in_the_in_memory_words(span, change):
    values = _signal(300_000)
    change(values)
    expected = _refusal(validate.finite_values, values, source="r", channel="force")
    assert _refusal(span_extremes, values, source="r", channel="force") == expected


def test_span_extremes_checks_the_stored_values_then_si_as_read_whole(span):
    """A ScaledColumn (a kN, mm ... column): the stored values are checked first, so a
    stored 1e160 is refused with its stored size (as the in-memory reader refuses it), an
    SI overflow with the SI one; otherwise the SI extremes and mean of the SI values."""
    stored = _signal(200_000)
    stored[77] = 1e160
    column = ScaledColumn(stored, 1e-3, 0.25)
    assert "values up to 1e+160" in _refusal(span_extremes, column, source="r", channel="f")
    stored[77] = 1e149
    column = ScaledColumn(stored, 1e3, 0.0)
    si = column[0 : stored.size]
    expected = _refusal(validate.finite_values, si, source="r", channel="f")
    assert _refusal(span_extremes, column, source="r", channel="f") == expected
    stored[77] = 3.0
    column = ScaledColumn(stored, -1e3, 0.25)
    si = column[0 : stored.size]
    (low, high), mean = span_extremes(column, source="r", channel="f")
    assert (low, high) == (si.min(), si.max()) and mean == np.mean(si)


def test_an_empty_column_has_no_extremes():
    (low, high), mean = span_extremes(np.zeros(0), source="r", channel="f")
    assert np.isnan(low) and np.isnan(high) and np.isnan(mean)
