"""CSV and NPZ recordings with the columns time, force, acceleration, displacement[, velocity].

CSV: a header row naming the columns, SI units, one sample per row; a ``time``
column [s] (uniform, increasing) or an explicit ``sample_rate`` [Hz].
NPZ: arrays with the same names (``time`` or a scalar ``sample_rate``).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from forcestate.errors import InputError
from forcestate.recording import Channel, Recording, Role, check_sample_rate, check_signal

ROLE_NAMES = {role.value: role for role in Role}
TIME_RTOL = 1e-3  # allowed relative jitter of a time column's steps


def _rate_from_time(time: np.ndarray, source: str) -> tuple:
    if time.size < 2:
        raise InputError("the time column has fewer than 2 samples", source=source, channel="time")
    steps = np.diff(time)
    if np.any(steps <= 0):
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise InputError(f"time is not increasing at sample {bad}", source=source, channel="time")
    step = float(np.median(steps))
    jitter = np.abs(steps - step) > TIME_RTOL * step
    if jitter.any():
        bad = int(np.flatnonzero(jitter)[0]) + 1
        raise InputError(
            f"time is not uniformly sampled (step at sample {bad} differs from "
            f"the median {step:.6g} s by more than {TIME_RTOL:.0e})",
            source=source,
            channel="time",
        )
    return 1.0 / step, float(time[0])


def _build(columns: dict, source: str, sample_rate=None) -> Recording:
    time = columns.pop("time", None)
    if time is not None:
        rate, start = _rate_from_time(check_signal(time, name="time", source=source), source)
        if sample_rate is not None and not np.isclose(rate, sample_rate, rtol=1e-3):
            raise InputError(
                f"time column gives {rate:.6g} Hz but sample rate {sample_rate} Hz was given",
                source=source,
            )
    elif sample_rate is not None:
        rate, start = check_sample_rate(sample_rate, source=source), 0.0
    else:
        raise InputError("no time column and no sample rate given", source=source)
    if "force" not in columns:
        raise InputError("missing column 'force'", source=source)
    if not any(name in columns for name in ("displacement", "velocity", "acceleration")):
        raise InputError(
            "missing motion column (need displacement, velocity or acceleration)", source=source
        )
    n = None
    channels = {}
    for name, values in columns.items():
        role = ROLE_NAMES.get(name)
        if role is None:
            continue
        data = check_signal(values, name=name, source=source, length=n)
        n = data.size
        channels[role] = Channel(name, role, data, role.si_unit)
    if time is not None and np.size(time) != n:
        raise InputError(
            f"time has {np.size(time)} samples but force has {n}", source=source, channel="time"
        )
    return Recording(sample_rate=rate, channels=channels, start_time=start, source=source)


def read_csv(path, *, sample_rate: float | None = None) -> Recording:
    """Read a CSV recording with a header row (see module docstring).

    Parameters
    ----------
    path : str or Path
        The file.
    sample_rate : float, optional
        Sample rate fs [Hz] when the file has no time column.

    Returns
    -------
    Recording
    """
    source = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            rows = list(csv.reader(stream))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read file: {exc.__class__.__name__}", source=source) from None
    rows = [row for row in rows if any(cell.strip() for cell in row)]
    if not rows:
        raise InputError("the file is empty", source=source)
    header = [cell.strip().lower() for cell in rows[0]]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"duplicate column '{dup}'", source=source)
    columns = {}
    for j, name in enumerate(header):
        values = np.empty(len(rows) - 1)
        for i, row in enumerate(rows[1:]):
            if j >= len(row):
                raise InputError(
                    f"row {i + 2} has {len(row)} cells, the header has {len(header)}", source=source
                )
            try:
                values[i] = float(row[j])
            except ValueError:
                raise InputError(
                    f"non-numeric cell '{row[j][:20]}' in row {i + 2}", source=source, channel=name
                ) from None
        columns[name] = values
    return _build(columns, source, sample_rate)


def read_npz(path, *, sample_rate: float | None = None) -> Recording:
    """Read an ``.npz`` recording with arrays named like the CSV columns."""
    source = str(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            columns = {key.lower(): archive[key] for key in archive.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(
            f"not a readable .npz file ({exc.__class__.__name__})", source=source
        ) from None
    if "sample_rate" in columns:
        rate = columns.pop("sample_rate")
        sample_rate = sample_rate or float(np.asarray(rate).reshape(-1)[0])
    for name, values in columns.items():
        if np.asarray(values).dtype.kind not in "biuf":
            raise InputError(
                f"array has non-numeric dtype {np.asarray(values).dtype}",
                source=source,
                channel=name,
            )
    return _build(columns, source, sample_rate)


READERS = {".csv": read_csv, ".txt": read_csv, ".npz": read_npz}


def read_recording(path, **options) -> Recording:
    """Read a recording, choosing the reader from the file's extension."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", source=str(path))
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        raise InputError(
            f"unsupported file type '{path.suffix}'; supported: {', '.join(READERS)}",
            source=str(path),
        )
    return reader(path, **options)
