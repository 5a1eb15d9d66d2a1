"""Universal File Format dataset 58 (function at nodal DOF) via pyuff.

Only time responses (function type 1) are channels.  The role comes from the ordinate
specific data type (8 displacement, 11 velocity, 12 acceleration, 9 and 13 force), the
unit from the ordinate axis units label, the sample rate from the abscissa increment.
UFF stores that increment as ``E13.5`` (six significant digits), so 1/increment is
off by up to 5e-6 relative: :func:`recover_rate` returns the simplest rate that
rounds to the stored increment (5120 Hz, not 5120.016 Hz).
"""

from __future__ import annotations

import math

import numpy as np

from forcestate.errors import InputError
from forcestate.io.raw import RawChannel, RawTable, finish
from forcestate.io.units import normalise_unit, unit_dimension
from forcestate.io.validate import time_base
from forcestate.recording import Recording

TIME_RESPONSE = 1
ROLE_OF_DATA_TYPE = {8: "displacement", 11: "velocity", 12: "acceleration", 9: "force", 13: "force"}
DIRECTIONS = {0: "", 1: "+X", 2: "+Y", 3: "+Z", -1: "-X", -2: "-Y", -3: "-Z"}
DIRECTIONS.update({4: "+RX", 5: "+RY", 6: "+RZ", -4: "-RX", -5: "-RY", -6: "-RZ"})


def recover_rate(increment: float, significant_digits: int = 6) -> float:
    """The sample rate [Hz] behind an increment [s] stored with few significant digits.

    Parameters
    ----------
    increment : float
        The stored abscissa increment [s].
    significant_digits : int
        Digits the file format keeps (6 for ``E13.5``).

    Returns
    -------
    float
        The rate with the fewest significant digits whose reciprocal rounds to
        ``increment``; 1/increment when none does.
    """
    if not increment > 0 or not math.isfinite(increment):
        raise InputError(f"abscissa increment {increment!r} s is not positive")
    exponent = math.floor(math.log10(increment))
    half_ulp = 0.51 * 10.0 ** (exponent - significant_digits + 1)
    raw = 1.0 / increment
    for digits in range(1, 13):
        candidate = float(f"{raw:.{digits}g}")
        if abs(1.0 / candidate - increment) <= half_ulp:
            return candidate
    return raw


def _label(value) -> str:
    text = str(value or "").strip()
    return "" if text.upper() == "NONE" else text


def _channel(dataset: dict, index: int, source: str) -> RawChannel:
    node, direction = dataset.get("rsp_node", 0), DIRECTIONS.get(dataset.get("rsp_dir", 0), "")
    data_type = int(dataset.get("ordinate_spec_data_type", 0) or 0)
    role = ROLE_OF_DATA_TYPE.get(data_type)
    name = _label(dataset.get("id1")) or f"{node}{direction}"
    unit = _label(dataset.get("ordinate_axis_units_lab"))
    values = np.asarray(dataset.get("data"))
    if np.iscomplexobj(values):
        raise InputError(
            "has complex ordinates; a time response must be real", source=source, channel=name
        )
    time_factor = 1.0
    time_unit = _label(dataset.get("abscissa_axis_units_lab"))
    if time_unit and normalise_unit(time_unit):
        dimension, factor = unit_dimension(time_unit, source=source, channel=name)
        if dimension == "time":
            time_factor = factor
    if int(dataset.get("abscissa_spacing", 1)) == 1:
        rate = recover_rate(float(dataset.get("abscissa_inc", 0.0)) * time_factor)
        start = float(dataset.get("abscissa_min", 0.0)) * time_factor
    else:
        x = np.asarray(dataset.get("x"), dtype=float) * time_factor
        rate, start, _ = time_base(x, source=source, channel=name)
    description = (
        f"UFF 58 set {index}: node {node} {direction or 'scalar'}, "
        f"ordinate type {data_type} ({role or 'unknown'})"
    )
    return RawChannel(name, values, unit, rate, start, role, description)


def uff_table(path) -> RawTable:
    """The time-response channels of a UFF file's 58 datasets."""
    source = str(path)
    try:
        import pyuff
    except ImportError:
        raise InputError(
            "reading UFF needs pyuff: pip install 'forcestate[io]'", source=source
        ) from None
    try:
        sets = pyuff.UFF(str(path)).read_sets()
    except Exception as exc:
        raise InputError(f"not a readable UFF file ({str(exc)[:80]})", source=source) from None
    if isinstance(sets, dict):
        sets = [sets]
    channels, warnings, skipped = [], [], 0
    for index, dataset in enumerate(sets):
        if dataset.get("type") != 58:
            continue
        if int(dataset.get("func_type", 0)) != TIME_RESPONSE:
            skipped += 1
            continue
        try:
            channels.append(_channel(dataset, index, source))
        except InputError as exc:
            if exc.source:
                raise
            raise InputError(f"dataset {index}: {exc}", source=source) from None
        except (TypeError, ValueError) as exc:  # a field pyuff left unparsed
            raise InputError(f"dataset {index} is malformed ({exc})", source=source) from None
    if skipped:
        warnings.append(f"{source}: skipped {skipped} dataset 58 that are not time responses")
    if not channels:
        raise InputError(
            "no dataset 58 time responses (function type 1) in the file", source=source
        )
    names = [ch.name for ch in channels]
    if len(set(names)) != len(names):  # repeated ID lines: fall back to node + direction
        channels = [
            RawChannel(
                f"{ch.name}@{ch.description.split('node ')[1].split(',')[0].replace(' ', '')}",
                *[getattr(ch, k) for k in ("values", "unit", "sample_rate", "start_time")],
                ch.role_hint,
                ch.description,
            )
            for ch in channels
        ]
    for ch in channels:
        if not ch.unit:
            warnings.append(f"{source}: channel '{ch.name}' has no unit label; assumed SI")
    return RawTable(tuple(channels), source, warnings=tuple(warnings))


def read_uff(path, **options) -> Recording:
    """Read a UFF dataset-58 recording (see module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.uff`` / ``.unv`` file.
    **options
        ``sample_rate`` [Hz], ``channel_map``, ``channels``, ``strict``
        (see :func:`forcestate.io.raw.finish`).

    Returns
    -------
    Recording
    """
    return finish(uff_table(path), **options)
