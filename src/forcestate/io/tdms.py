"""NI TDMS recordings via npTDMS.

Channels are named ``group/channel`` (the channel name alone also matches when
unique).  The unit comes from the ``unit_string`` property, the sample rate from
``wf_increment`` [s] (and the start from ``wf_start_offset`` [s]); a channel named
``time`` or timestamps can serve as the time column instead.
"""

from __future__ import annotations

import contextlib
import logging

import numpy as np

from forcestate.errors import InputError
from forcestate.io.raw import RawChannel, RawTable, finish
from forcestate.recording import Recording


def _values(channel) -> np.ndarray:
    data = np.asarray(channel[:])
    if data.dtype.kind == "M":
        return (data - data[0]).astype("timedelta64[ns]").astype(float) * 1e-9
    return data


class _Silence(logging.Filter):
    """Drops every record (npTDMS's own console lines during a read)."""

    def filter(self, record) -> bool:
        return False


@contextlib.contextmanager
def quiet_loggers(package: str):
    """Nothing logged by ``package``'s loggers (``nptdms``, ``nptdms.reader``, ...) inside
    the block: a filter of its own on each, removed afterwards (levels and handlers are
    left alone, and overlapping blocks each remove only their own filter)."""
    silence = _Silence()
    known = list(logging.root.manager.loggerDict.items())  # placeholders included
    loggers = [
        logger
        for name, logger in known
        if name.split(".")[0] == package and isinstance(logger, logging.Logger)
    ]
    for logger in loggers:
        logger.addFilter(silence)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(silence)


def _channels(tdms) -> list:
    """The :class:`RawChannel` of every channel of a read ``TdmsFile``, group by group."""
    channels = []
    for group in tdms.groups():
        for channel in group.channels():
            props = channel.properties
            increment = props.get("wf_increment")
            rate = 1.0 / float(increment) if increment else None
            channels.append(
                RawChannel(
                    f"{group.name}/{channel.name}",
                    _values(channel),
                    str(props.get("unit_string", props.get("NI_UnitDescription", "")) or ""),
                    rate,
                    float(props.get("wf_start_offset", 0.0) or 0.0),
                )
            )
    return channels


def tdms_table(path) -> RawTable:
    """The raw channels of a TDMS file."""
    source = str(path)
    try:
        from nptdms import TdmsFile
    except ImportError:
        raise InputError(
            "reading TDMS needs npTDMS: pip install 'forcestate[io]'", source=source
        ) from None
    try:
        with quiet_loggers("nptdms"):  # a damaged file: its warnings, then our one line
            channels = _channels(TdmsFile.read(str(path)))
    except InputError:
        raise
    except Exception as exc:
        raise InputError(
            f"not a readable TDMS file ({exc.__class__.__name__}: {str(exc)[:80]})", source=source
        ) from None
    if not channels:
        raise InputError("no channels in the file", source=source)
    return RawTable(tuple(channels), source)


def read_tdms(path, **options) -> Recording:
    """Read a TDMS recording (see module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.tdms`` file.
    **options
        ``sample_rate`` [Hz], ``channel_map``, ``channels``, ``strict``
        (see :func:`forcestate.io.raw.finish`).

    Returns
    -------
    Recording
    """
    return finish(tdms_table(path), **options)
