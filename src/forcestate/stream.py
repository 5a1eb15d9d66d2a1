"""Chunked, streaming identification in memory bounded by the chunk size.

Every heavy step of the pipeline is a reduction over samples with a small carried
state, so a record is processed chunk by chunk and never held whole:

* the estimation filter (:mod:`forcestate.estimation.observer`) is the discrete
  state-space recursion s_{k+1} = Ad s_k + Bd u_k, y_k = Cd s_k + Dd u_k on the
  pre-corrected inputs; its state (3 numbers) is carried from chunk to chunk, and
  the pre-correction reads one sample on either side of a chunk;
* the force-state map is per-cell count, sum and sum of squares;
* the linear fit accumulates the normal equations G = A^T A, A^T y of the raw
  columns, scales them by the column RMS afterwards (``fit.linear``'s scaling) and
  refines the solution once with A^T r from an exact residual pass, so its error is
  of order eps * cond (not cond^2).

Three passes read the record: (1) run the filter, record the state at each chunk
start and find max |x'| (the friction threshold of :func:`fit.linear.sample_mask`);
(2) the mask, the data range of the map grid and the normal equations; (3) the map,
the residual sums and the refinement.  Passes 2 and 3 restart the filter at each
chunk from its recorded state, which is also what :mod:`forcestate.distributed` does
in parallel.  The results equal :func:`forcestate.pipeline.identify` with the
observer to a relative 1e-9 (``tests/test_stream.py``).

Term bases are evaluated by a compiled kernel keyed by term name; every registered
term except the memory term ``kappa`` is supported and is cross-checked against
:func:`forcestate.terms.design_matrix` in the tests.  With ``test_frequency`` not
given, records of up to ``EXACT_SPECTRUM_LIMIT`` samples use the in-memory rule
(:func:`estimation.states.highest_test_frequency`); longer ones a segment-averaged
spectrum of the same rule, whose frequency resolution is fs / ``SPECTRUM_SEGMENT``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from forcestate.errors import InputError
from forcestate.estimation.observer import ObserverGains, observer_gains
from forcestate.estimation.states import highest_test_frequency
from forcestate.fit.linear import DEFAULT_SIGN_VELOCITY_FRACTION, FitStatistics, fit_linear
from forcestate.forcemap import ForceStateMap, grid_edges
from forcestate.model import IdentifiedModel, Parameter
from forcestate.recording import check_sample_rate
from forcestate.terms import SHAPE_PARAMETERS, parse_terms, shape_names, unit_of

DEFAULT_CHUNK_SIZE = 1 << 18
DEFAULT_CACHE_BYTES = 64 << 20  # estimated states kept between passes (32 bytes a sample)
EXACT_SPECTRUM_LIMIT = 1 << 22
SPECTRUM_SEGMENT = 1 << 16
_BLOCK = 2048  # rows per partial sum of the normal equations

TERM_CODES = {"preload": 0, **{f"k{n}": n for n in range(1, 10)}}
TERM_CODES.update({f"b{n}": 9 + n for n in range(1, 10)})
TERM_CODES.update({"k_db": 19, "b_db": 20, "f_f": 21, "g": 22, "f_f_pos": 23})
TERM_CODES.update({"f_f_neg": 24, "f_s": 25})


# ----------------------------------------------------------------------------- kernels
@numba.njit(cache=True, nogil=True)
def _filter_block(u_ext, at_start, at_end, num, den, ad, cd, state, out):
    """Run the observer over one chunk from ``state`` (advanced in place) into ``out``.

    ``u_ext`` holds the raw inputs with two samples of either neighbour (shape
    (n_inputs, n + 4)); ``at_start``/``at_end`` say the chunk begins/ends the record,
    where the pre-correction uses the nearest centred second difference.  The
    arithmetic is that of :func:`estimation.observer.run_lti`: one direct-form-II
    transposed filter (``scipy.signal.lfilter``) per input/output pair, summed, plus
    the free response of the initial state until it decays below 1e-17 of its size.
    """
    m, p, nb = num.shape
    nz, n, length = nb - 1, ad.shape[0], u_ext.shape[1] - 4
    free = m * p * nz
    fx = state[free : free + n].copy()
    nxt = np.empty(n)
    for k in range(length):
        for i in range(p):
            out[k, i] = 0.0
        centre = k + 2
        if at_start and k == 0:
            centre = 3
        elif at_end and k == length - 1:
            centre = k + 1
        for j in range(m):
            second = (u_ext[j, centre + 1] - 2.0 * u_ext[j, centre]) + u_ext[j, centre - 1]
            x = u_ext[j, k + 2] - second / 12.0
            for i in range(p):
                z = (j * p + i) * nz
                y = state[z] + num[j, i, 0] * x
                for q in range(nz - 1):
                    state[z + q] = state[z + q + 1] + x * num[j, i, q + 1] - y * den[q + 1]
                state[z + nz - 1] = x * num[j, i, nz] - y * den[nz]
                out[k, i] += y
        if state[free + n + 1] > 0.0:
            for i in range(p):
                acc = 0.0
                for r in range(n):
                    acc += cd[i, r] * fx[r]
                out[k, i] += acc
            size = 0.0
            for i in range(n):
                acc = 0.0
                for r in range(n):
                    acc += ad[i, r] * fx[r]
                nxt[i] = acc
                size = max(size, abs(acc))
            fx[:] = nxt
            if size < 1e-17 * state[free + n]:
                state[free + n + 1] = 0.0
    state[free : free + n] = fx


@numba.njit(cache=True, nogil=True)
def _filter_block_233(u_ext, at_start, at_end, num, den, state, out):
    """:func:`_filter_block` for 2 inputs, 3 outputs and 3 delays, in registers."""
    length = u_ext.shape[1] - 4
    a1, a2, a3 = den[1], den[2], den[3]
    b = num.reshape(6, 4)
    z = state[:18].copy().reshape(6, 3)
    p00, p01, p02 = z[0, 0], z[0, 1], z[0, 2]
    p10, p11, p12 = z[1, 0], z[1, 1], z[1, 2]
    p20, p21, p22 = z[2, 0], z[2, 1], z[2, 2]
    q00, q01, q02 = z[3, 0], z[3, 1], z[3, 2]
    q10, q11, q12 = z[4, 0], z[4, 1], z[4, 2]
    q20, q21, q22 = z[5, 0], z[5, 1], z[5, 2]
    for k in range(length):
        c = k + 2
        if at_start and k == 0:
            c = 3
        elif at_end and k == length - 1:
            c = k + 1
        x = u_ext[0, k + 2] - ((u_ext[0, c + 1] - 2.0 * u_ext[0, c]) + u_ext[0, c - 1]) / 12.0
        w = u_ext[1, k + 2] - ((u_ext[1, c + 1] - 2.0 * u_ext[1, c]) + u_ext[1, c - 1]) / 12.0
        y0 = p00 + b[0, 0] * x
        p00 = p01 + x * b[0, 1] - y0 * a1
        p01 = p02 + x * b[0, 2] - y0 * a2
        p02 = x * b[0, 3] - y0 * a3
        y1 = p10 + b[1, 0] * x
        p10 = p11 + x * b[1, 1] - y1 * a1
        p11 = p12 + x * b[1, 2] - y1 * a2
        p12 = x * b[1, 3] - y1 * a3
        y2 = p20 + b[2, 0] * x
        p20 = p21 + x * b[2, 1] - y2 * a1
        p21 = p22 + x * b[2, 2] - y2 * a2
        p22 = x * b[2, 3] - y2 * a3
        e0 = q00 + b[3, 0] * w
        q00 = q01 + w * b[3, 1] - e0 * a1
        q01 = q02 + w * b[3, 2] - e0 * a2
        q02 = w * b[3, 3] - e0 * a3
        e1 = q10 + b[4, 0] * w
        q10 = q11 + w * b[4, 1] - e1 * a1
        q11 = q12 + w * b[4, 2] - e1 * a2
        q12 = w * b[4, 3] - e1 * a3
        e2 = q20 + b[5, 0] * w
        q20 = q21 + w * b[5, 1] - e2 * a1
        q21 = q22 + w * b[5, 2] - e2 * a2
        q22 = w * b[5, 3] - e2 * a3
        out[k, 0] = (0.0 + y0) + e0
        out[k, 1] = (0.0 + y1) + e1
        out[k, 2] = (0.0 + y2) + e2
    values = (p00, p01, p02, p10, p11, p12, p20, p21, p22)
    values2 = (q00, q01, q02, q10, q11, q12, q20, q21, q22)
    for i in range(9):
        state[i] = values[i]
        state[9 + i] = values2[i]


@numba.njit(cache=True, nogil=True)
def _free_response(ad, cd, state, free, out):
    """Add the initial state's free response to ``out`` while it is active."""
    n = ad.shape[0]
    fx = state[free : free + n].copy()
    nxt = np.empty(n)
    for k in range(out.shape[0]):
        if state[free + n + 1] == 0.0:
            break
        for i in range(cd.shape[0]):
            acc = 0.0
            for r in range(n):
                acc += cd[i, r] * fx[r]
            out[k, i] += acc
        size = 0.0
        for i in range(n):
            acc = 0.0
            for r in range(n):
                acc += ad[i, r] * fx[r]
            nxt[i] = acc
            size = max(size, abs(acc))
        fx[:] = nxt
        if size < 1e-17 * state[free + n]:
            state[free + n + 1] = 0.0
    state[free : free + n] = fx


@numba.njit(cache=True, nogil=True, inline="always")
def _basis(code, x, v, x_db, v_s):
    if code == 0:
        return 1.0
    if code <= 18:
        base = x if code <= 9 else v
        value = base
        for _ in range((code - 1) % 9):
            value *= base
        return value
    sg = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
    if code == 19:
        return x - x_db if x > x_db else (x + x_db if x < -x_db else 0.0)
    if code == 20:
        return v if abs(x) > x_db else 0.0
    if code == 21:
        return sg
    if code == 22:
        return abs(x) * sg
    if code == 23:
        return 1.0 if v > 0.0 else 0.0
    if code == 24:
        return -1.0 if v < 0.0 else 0.0
    return sg * np.exp(-((v / v_s) ** 2))


@numba.njit(cache=True, nogil=True)
def _basis_rows(x, v, codes, x_db, v_s):
    """Design columns of the coded terms, shape (n, n_terms) (for the cross-check)."""
    out = np.empty((x.size, codes.size))
    for k in range(x.size):
        for j in range(codes.size):
            out[k, j] = _basis(codes[j], x[k], v[k], x_db, v_s)
    return out


@numba.njit(cache=True, nogil=True)
def _normal_equations(states, ft, first, threshold, codes, x_db, v_s, gram, cross, sums):
    """Add the used rows of a chunk to G, A^T y; sums = [n, sum y, xmin, xmax, vmin, vmax]."""
    p = codes.size
    row = np.empty(p)
    block_g = np.zeros((p, p))
    block_c = np.zeros(p)
    count, total = 0, 0.0
    x_lo, x_hi, v_lo, v_hi = sums[2], sums[3], sums[4], sums[5]
    in_block = 0
    for k in range(first, ft.size):
        x, v, y = states[k, 0], states[k, 1], ft[k]
        if abs(v) < threshold:
            continue
        for j in range(p):
            row[j] = _basis(codes[j], x, v, x_db, v_s)
        for i in range(p):
            block_c[i] += row[i] * y
            for j in range(i + 1):
                block_g[i, j] += row[i] * row[j]
        count += 1
        total += y
        x_lo, x_hi = min(x_lo, x), max(x_hi, x)
        v_lo, v_hi = min(v_lo, v), max(v_hi, v)
        in_block += 1
        if in_block == _BLOCK:
            for i in range(p):
                cross[i] += block_c[i]
                block_c[i] = 0.0
                for j in range(i + 1):
                    gram[i, j] += block_g[i, j]
                    block_g[i, j] = 0.0
            in_block = 0
    for i in range(p):
        cross[i] += block_c[i]
        for j in range(i + 1):
            gram[i, j] += block_g[i, j]
    sums[0] += count
    sums[1] += total
    sums[2], sums[3], sums[4], sums[5] = x_lo, x_hi, v_lo, v_hi


@numba.njit(cache=True, nogil=True, inline="always")
def _cell(value, edges, inverse_width):
    # largest i with edges[i] <= value, as searchsorted(side="right") - 1
    n = edges.size - 1
    if value < edges[0]:
        return -1
    g = min(int((value - edges[0]) * inverse_width), n)
    while g >= 0 and edges[g] > value:
        g -= 1
    while g < n and edges[g + 1] <= value:
        g += 1
    return g


@numba.njit(cache=True, nogil=True)
def _map_and_residual(
    states, ft, first, threshold, codes, x_db, v_s, coef, mean, x_edges, v_edges, cells, resid
):
    """Map sums, per-cell column sums and residual sums of a chunk's used rows.

    cells: (n_cells, 3 + n_terms) = count, sum F_T, sum F_T^2, column sums;
    resid: (3 + n_terms,) = sum r^2, sum (y - mean)^2, sum y^2, A^T r.
    """
    p = codes.size
    nx, nv = x_edges.size - 1, v_edges.size - 1
    x_inv = nx / (x_edges[nx] - x_edges[0])
    v_inv = nv / (v_edges[nv] - v_edges[0])
    row = np.empty(p)
    a_r = np.zeros(p)
    rr, ss, yy = 0.0, 0.0, 0.0
    for k in range(first, ft.size):
        x, v, y = states[k, 0], states[k, 1], ft[k]
        if abs(v) < threshold:
            continue
        r = y
        for j in range(p):
            row[j] = _basis(codes[j], x, v, x_db, v_s)
            r -= row[j] * coef[j]
        rr += r * r
        ss += (y - mean) * (y - mean)
        yy += y * y
        for j in range(p):
            a_r[j] += row[j] * r
        ix, iv = _cell(x, x_edges, x_inv), _cell(v, v_edges, v_inv)
        if ix < 0 or ix >= nx or iv < 0 or iv >= nv:
            continue
        c = ix * nv + iv
        cells[c, 0] += 1.0
        cells[c, 1] += y
        cells[c, 2] += y * y
        for j in range(p):
            cells[c, 3 + j] += row[j]
    resid[0] += rr
    resid[1] += ss
    resid[2] += yy
    for j in range(p):
        resid[3 + j] += a_r[j]


# ----------------------------------------------------------------------------- sources
class ArraySource:
    """A record held in memory (SI arrays), read chunk by chunk.

    Parameters
    ----------
    sample_rate : float
        fs [Hz].
    force, acceleration, displacement : ndarray, shape (n_samples,)
        [N], [m/s^2], [m].
    velocity : ndarray, shape (n_samples,), optional
        [m/s].
    """

    def __init__(self, sample_rate, force, acceleration, displacement, velocity=None, name=""):
        self.sample_rate = check_sample_rate(sample_rate, source=name or None)
        self.arrays = {"force": force, "acceleration": acceleration, "displacement": displacement}
        if velocity is not None:
            self.arrays["velocity"] = velocity
        self.name = name or "<memory>"
        sizes = {key: np.shape(value) for key, value in self.arrays.items()}
        if len({s for s in sizes.values()}) != 1 or len(sizes["force"]) != 1:
            raise InputError(f"channels must be 1-D and equally long, got {sizes}", source=name)
        self.n_samples = int(sizes["force"][0])

    @property
    def has_velocity(self) -> bool:
        return "velocity" in self.arrays

    def read(self, role: str, start: int, stop: int) -> np.ndarray:
        return np.asarray(self.arrays[role][start:stop], dtype=float)

    def close(self) -> None:
        """Nothing to release for in-memory arrays."""


def open_source(path) -> ArraySource:
    """Open an HDF5 (``.h5``/``.hdf5``) or Zarr (``.zarr``) record for chunked reading.

    The file holds 1-D datasets ``force`` [N], ``acceleration`` [m/s^2] and
    ``displacement`` [m] (``velocity`` [m/s] optional) and an attribute
    ``sample_rate`` [Hz] on the root.  Close it with ``source.close()``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        import h5py

        if not path.is_file():
            raise InputError("no such file", source=str(path))
        try:
            handle = h5py.File(path, "r")
        except OSError as exc:
            raise InputError(f"not a readable HDF5 file ({exc})", source=str(path)) from None
    elif suffix == ".zarr":
        try:
            import zarr
        except ImportError:
            raise InputError("reading Zarr needs the 'zarr' package", source=str(path)) from None
        handle = zarr.open(str(path), mode="r")
    else:
        raise InputError("streaming reads .h5, .hdf5 or .zarr records", source=str(path))
    missing = [role for role in ("force", "acceleration", "displacement") if role not in handle]
    if missing or "sample_rate" not in handle.attrs:
        what = ", ".join(missing + ([] if "sample_rate" in handle.attrs else ["attr sample_rate"]))
        _close(handle)
        raise InputError(f"the record lacks {what}", source=str(path))
    roles = ("force", "acceleration", "displacement", "velocity")
    source = ArraySource(
        float(handle.attrs["sample_rate"]),
        *(handle[role] if role in handle else None for role in roles),
        name=str(path),
    )
    source.close = lambda: _close(handle)
    return source


def _close(handle) -> None:
    close = getattr(handle, "close", None)
    if close is not None:
        close()


# ----------------------------------------------------------------------------- pieces
def chunk_inputs(source: ArraySource, start: int, stop: int, channels: tuple) -> tuple:
    """Filter inputs of samples start:stop with two neighbours either side.

    Returns
    -------
    u_ext : ndarray, shape (n_channels, stop - start + 4)
        Placeholders (never used) beyond the ends of the record.
    at_start, at_end : bool
        Whether the chunk begins / ends the record.
    """
    lo, hi = max(start - 2, 0), min(stop + 2, source.n_samples)
    rows = np.zeros((len(channels), stop - start + 4))
    offset = 2 - (start - lo)
    for i, role in enumerate(channels):
        values = source.read(role, lo, hi)
        rows[i, offset : offset + values.size] = values
    return rows, start == 0, stop == source.n_samples


@dataclass(frozen=True)
class FilterForm:
    """The observer as the transfer functions :func:`run_lti` applies.

    Attributes
    ----------
    num : ndarray, shape (n_inputs, n_outputs, n_states + 1)
        Numerators of each input/output pair.
    den : ndarray, shape (n_states + 1,)
        Common denominator (den[0] = 1).
    ad, cd : ndarray
        Discrete state and output matrices (free response of the initial state).

    The carried state is a flat vector: the lfilter delays of every pair
    (n_inputs * n_outputs * n_states), the free-response state (n_states), its
    initial size and a flag that it is still being added.
    """

    num: np.ndarray
    den: np.ndarray
    ad: np.ndarray
    cd: np.ndarray

    def __post_init__(self):
        for name in ("num", "den", "ad", "cd"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), float))

    @property
    def n_delays(self) -> int:
        return self.num.shape[0] * self.num.shape[1] * (self.num.shape[2] - 1)


def filter_form(gains: ObserverGains) -> FilterForm:
    """Transfer-function form of designed gains (as :func:`run_lti` builds it)."""
    from scipy import signal

    nums = []
    den = None
    for j in range(gains.bd.shape[1]):
        num, den = signal.ss2tf(gains.ad, gains.bd[:, [j]], gains.cd, gains.dd[:, [j]])
        nums.append(num)
    den = np.asarray(den, dtype=float)
    return FilterForm(np.array(nums) / den[0], den / den[0], gains.ad, gains.cd)


def filter_chunk(form: FilterForm, u_ext, at_start, at_end, state) -> np.ndarray:
    """Observer outputs of one chunk, shape (n, n_outputs); ``state`` is advanced in place."""
    out = np.empty((u_ext.shape[1] - 4, form.cd.shape[0]))
    if form.num.shape == (2, 3, 4):
        _filter_block_233(u_ext, at_start, at_end, form.num, form.den, state, out)
        _free_response(form.ad, form.cd, state, form.n_delays, out)
    else:
        _filter_block(u_ext, at_start, at_end, form.num, form.den, form.ad, form.cd, state, out)
    if not (np.isfinite(out[-1]).all() and np.isfinite(state).all()):
        raise InputError("the motion channels contain non-finite values (NaN or inf)")
    return out


def initial_state(form: FilterForm, source, sample_rate: float, channels: tuple, dd):
    """The carried filter state at the first sample (as :func:`run_observer` starts).

    With a first-order hold the internal state is x - Dd u_0 of the corrected first input.
    """
    head = source.read("displacement", 0, 2)
    n = form.ad.shape[0]
    x0 = np.zeros(n)
    x0[0] = head[0]
    if source.has_velocity:
        x0[1] = source.read("velocity", 0, 1)[0]
    else:
        x0[1] = (head[1] - head[0]) * sample_rate
    first = np.array([source.read(role, 0, 3) for role in channels])
    x0 = x0 - dd @ (first[:, 0] - ((first[:, 2] - 2.0 * first[:, 1]) + first[:, 0]) / 12.0)
    scale = np.max(np.abs(x0)) or 1.0
    return np.concatenate([np.zeros(form.n_delays), x0, [scale, 1.0]])


def transmitted_chunk(source, design, start, stop, states, mass) -> np.ndarray:
    """F_T = F - M (a_m + bias) of a chunk [N]."""
    force = source.read("force", start, stop)
    acceleration = source.read("acceleration", start, stop)
    if design.augmented:
        acceleration = acceleration + states[:, 2]
    ft = force - float(mass) * acceleration
    if not np.isfinite(ft).all():
        raise InputError("the force or acceleration channel contains non-finite values")
    return ft


def stream_frequency(source: ArraySource, chunk_size: int, fraction: float = 0.99) -> float:
    """Highest test frequency [Hz] of the force (the in-memory rule, segment-averaged)."""
    n = source.n_samples
    if n <= EXACT_SPECTRUM_LIMIT:
        return highest_test_frequency(source.read("force", 0, n), source.sample_rate, fraction)
    power = np.zeros(SPECTRUM_SEGMENT // 2 + 1)
    for start in range(0, n - SPECTRUM_SEGMENT + 1, SPECTRUM_SEGMENT):
        segment = source.read("force", start, start + SPECTRUM_SEGMENT)
        power += np.abs(np.fft.rfft(segment - segment.mean())) ** 2
    if power.sum() == 0:
        raise InputError("the force channel is constant; it carries no excitation")
    freqs = np.fft.rfftfreq(SPECTRUM_SEGMENT, 1.0 / source.sample_rate)
    cumulative = np.cumsum(power) / power.sum()
    return float(freqs[min(np.searchsorted(cumulative, fraction), freqs.size - 1)]) or freqs[1]


@dataclass(frozen=True)
class FitSums:
    """Sufficient statistics of the linear fit: add them across chunks or records.

    Attributes
    ----------
    names : tuple of str
        Term names, in column order.
    gram : ndarray, shape (n_terms, n_terms)
        A^T A of the raw (unscaled) used rows.
    cross : ndarray, shape (n_terms,)
        A^T y [N x column unit].
    n_used : int
        Rows accumulated.
    target_sum : float
        Sum of the target F_T [N].
    extremes : ndarray, shape (4,)
        min x, max x [m], min x', max x' [m/s] over the used rows.
    """

    names: tuple
    gram: np.ndarray
    cross: np.ndarray
    n_used: int
    target_sum: float
    extremes: np.ndarray

    def merged(self, other: FitSums) -> FitSums:
        """Statistics of both row sets."""
        if self.names != other.names:
            raise InputError("fit statistics of different term lists cannot be merged")
        lo = np.minimum(self.extremes, other.extremes)
        hi = np.maximum(self.extremes, other.extremes)
        return FitSums(
            self.names,
            self.gram + other.gram,
            self.cross + other.cross,
            self.n_used + other.n_used,
            self.target_sum + other.target_sum,
            np.array([lo[0], hi[1], lo[2], hi[3]]),
        )

    def scale(self) -> np.ndarray:
        """RMS of each column, shape (n_terms,)."""
        return np.sqrt(np.diag(self.gram) / max(self.n_used, 1))

    def solve(self, correction=None) -> tuple:
        """Column-scaled normal-equation solution.

        Parameters
        ----------
        correction : ndarray, shape (n_terms,), optional
            A^T r of a previous solution's residual; the result then refines it.

        Returns
        -------
        coefficients : ndarray, shape (n_terms,)
        singular : ndarray, shape (n_terms,)
            Singular values of the scaled design.
        """
        n_terms = len(self.names)
        if self.n_used <= n_terms:
            raise InputError(f"only {self.n_used} usable rows for {n_terms} terms")
        scale = self.scale()
        zero = [self.names[i] for i in np.flatnonzero(scale == 0)]
        if zero:
            raise InputError(
                f"term(s) {', '.join(zero)} are zero on every used sample; "
                "the data cannot identify them"
            )
        scaled = self.gram / np.outer(scale, scale)
        rhs = (self.cross if correction is None else correction) / scale
        eigen = np.clip(np.linalg.eigvalsh(scaled)[::-1], 0.0, None)
        solution = np.linalg.lstsq(scaled, rhs, rcond=None)[0]
        return solution / scale, np.sqrt(eigen)


def empty_sums(names: tuple) -> FitSums:
    p = len(names)
    extremes = np.array([np.inf, -np.inf, np.inf, -np.inf])
    return FitSums(names, np.zeros((p, p)), np.zeros(p), 0, 0.0, extremes)


def sums_of_chunk(states, ft, first, threshold, names, shape) -> FitSums:
    """FitSums of one chunk's used rows (rows from ``first`` with |x'| >= threshold)."""
    codes = _codes(names)
    p = codes.size
    gram, cross = np.zeros((p, p)), np.zeros(p)
    sums = np.array([0.0, 0.0, np.inf, -np.inf, np.inf, -np.inf])
    x_db, v_s = float(shape.get("x_db", 0.0)), float(shape.get("v_s", 1.0))
    _normal_equations(states, ft, first, threshold, codes, x_db, v_s, gram, cross, sums)
    gram = np.tril(gram) + np.tril(gram, -1).T
    return FitSums(tuple(names), gram, cross, int(sums[0]), float(sums[1]), sums[2:].copy())


def map_of_chunk(states, ft, first, threshold, names, shape, coef, mean, edges) -> tuple:
    """(cells, resid) arrays of :func:`_map_and_residual` for one chunk."""
    codes = _codes(names)
    n_cells = (edges[0].size - 1) * (edges[1].size - 1)
    cells = np.zeros((n_cells, 3 + codes.size))
    resid = np.zeros(3 + codes.size)
    x_db, v_s = float(shape.get("x_db", 0.0)), float(shape.get("v_s", 1.0))
    _map_and_residual(
        states, ft, first, threshold, codes, x_db, v_s, coef, mean, edges[0], edges[1], cells, resid
    )
    return cells, resid


def _codes(names) -> np.ndarray:
    unsupported = [name for name in names if name not in TERM_CODES]
    if unsupported:
        raise InputError(
            f"term(s) {', '.join(unsupported)} are not supported by the streaming path; "
            "use the in-memory identify"
        )
    return np.array([TERM_CODES[name] for name in names], dtype=np.int64)


# ----------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class StreamPlan:
    """Everything the per-chunk passes need; small and picklable.

    Attributes
    ----------
    names : tuple of str
        Term names.
    shape : dict
        Fixed shape parameters.
    mass : float
        M [kg].
    gains : ObserverGains
        The designed estimation filter.
    form : FilterForm
        Its transfer-function form.
    channels : tuple of str
        Filter inputs in order (acceleration, displacement[, velocity]).
    chunks : tuple of (int, int)
        Sample ranges start:stop of the chunks.
    settle_samples : int
        Leading samples left out of the fit and the map.
    sign_fraction : float or None
        Friction threshold fraction of max |x'|, None without sign terms.
    map_bins : tuple of int
        Cells per axis.
    map_min_count : int
        Cells with fewer samples are holes.
    fit_on : str
        ``"samples"`` or ``"map"``.
    n_samples : int
        Length of the record.
    sample_rate : float
        fs [Hz].
    source : str
        Name of the record.
    test_frequency : float
        Highest test frequency used by the gain design [Hz].
    """

    names: tuple
    shape: dict
    mass: float
    gains: ObserverGains
    form: FilterForm
    channels: tuple
    chunks: tuple
    settle_samples: int
    sign_fraction: float | None
    map_bins: tuple
    map_min_count: int
    fit_on: str
    n_samples: int
    sample_rate: float
    source: str
    test_frequency: float

    def first_row(self, index: int) -> int:
        """Rows of chunk ``index`` before this one are in the start-up transient."""
        start, stop = self.chunks[index]
        return min(max(self.settle_samples - start, 0), stop - start)


def plan_identification(
    source: ArraySource,
    *,
    mass: float,
    terms,
    shape: dict | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    test_frequency: float | None = None,
    gains=None,
    augmented: bool = True,
    fit_on: str = "samples",
    map_bins=(25, 25),
    map_min_count: int = 3,
    sign_velocity_fraction: float = DEFAULT_SIGN_VELOCITY_FRACTION,
) -> StreamPlan:
    """Validate the options and design the filter (see :func:`identify_stream`)."""
    from forcestate.terms import get_term

    names = parse_terms(terms)
    _codes(names)
    mass = float(mass)
    if not np.isfinite(mass) or mass < 0:
        raise InputError(f"mass must be finite and non-negative, got {mass}")
    if fit_on not in ("samples", "map"):
        raise InputError(f"fit_on must be 'samples' or 'map', got '{fit_on}'")
    shape = {key: float(value) for key, value in (shape or {}).items()}
    for key in shape:
        if key not in SHAPE_PARAMETERS:
            raise InputError(f"unknown shape parameter '{key}'")
    missing = [s for s in shape_names(names) if s not in shape]
    if missing:
        raise InputError(
            f"terms need shape parameter(s) {', '.join(missing)}; give them with --shape NAME=VALUE"
        )
    chunk_size = int(chunk_size)
    if chunk_size < 16:
        raise InputError(f"chunk size must be at least 16 samples, got {chunk_size}")
    n = source.n_samples
    if n < 16:
        raise InputError(f"only {n} samples; at least 16 are needed", source=source.name)
    if int(map_min_count) < 1:
        raise InputError(f"min_count must be at least 1, got {map_min_count}")
    sign = any(get_term(name).uses_sign for name in names)
    if sign and not 0.0 <= sign_velocity_fraction < 1.0:
        raise InputError("sign_velocity_fraction must be in [0, 1)")
    outputs = ("displacement", "velocity") if source.has_velocity else ("displacement",)
    f_max = test_frequency or stream_frequency(source, chunk_size)
    design = observer_gains(
        f_max, source.sample_rate, augmented=augmented, outputs=outputs, gains=gains
    )
    bins = tuple(int(b) for b in np.broadcast_to(map_bins, (2,)))
    return StreamPlan(
        names=names,
        shape=shape,
        mass=mass,
        gains=design,
        form=filter_form(design),
        channels=("acceleration", *outputs),
        chunks=tuple((s, min(s + chunk_size, n)) for s in range(0, n, chunk_size)),
        settle_samples=min(design.settle_samples, n // 4),
        sign_fraction=float(sign_velocity_fraction) if sign else None,
        map_bins=bins,
        map_min_count=int(map_min_count),
        fit_on=fit_on,
        n_samples=n,
        sample_rate=source.sample_rate,
        source=source.name,
        test_frequency=float(f_max),
    )


# ----------------------------------------------------------------------------- passes
def chunk_states(source, plan: StreamPlan, index: int, state, force: bool = True) -> tuple:
    """Observer outputs and F_T of chunk ``index`` started from ``state`` (a copy is used).

    Returns
    -------
    states : ndarray, shape (n, n_states)
    ft : ndarray, shape (n,)
    end_state : ndarray, shape (n_states,)
    """
    start, stop = plan.chunks[index]
    u_ext, at_start, at_end = chunk_inputs(source, start, stop, plan.channels)
    end = np.array(state, dtype=float)
    states = filter_chunk(plan.form, u_ext, at_start, at_end, end)
    if not force:
        return states, None, end
    return states, transmitted_chunk(source, plan.gains, start, stop, states, plan.mass), end


def velocity_extent(states, first: int, augmented: bool) -> np.ndarray:
    """[max |x'|, sum of bias, rows] over rows from ``first`` of a chunk."""
    tail = states[first:]
    if tail.shape[0] == 0:
        return np.zeros(3)
    bias = float(tail[:, 2].sum()) if augmented else 0.0
    return np.array([float(np.max(np.abs(tail[:, 1]))), bias, tail.shape[0]])


def pass_extent(source, plan, index, state) -> tuple:
    """Pass 1 on one chunk: (end state, velocity extent)."""
    states, _, end = chunk_states(source, plan, index, state, force=False)
    return end, velocity_extent(states, plan.first_row(index), plan.gains.augmented)


def pass_sums(source, plan, index, state, threshold, cached=None) -> FitSums:
    """Pass 2 on one chunk: the normal equations and data range of its used rows."""
    states, ft, _ = cached or chunk_states(source, plan, index, state)
    return sums_of_chunk(states, ft, plan.first_row(index), threshold, plan.names, plan.shape)


def pass_map(source, plan, index, state, threshold, coef, mean, edges, cached=None) -> tuple:
    """Pass 3 on one chunk: map cells and residual sums."""
    states, ft, _ = cached or chunk_states(source, plan, index, state)
    first = plan.first_row(index)
    return map_of_chunk(states, ft, first, threshold, plan.names, plan.shape, coef, mean, edges)


def combine_extents(extents) -> tuple:
    """(max |x'|, mean bias) from per-chunk :func:`velocity_extent` results."""
    total = np.array([0.0, 0.0, 0.0])
    for extent in extents:
        total = np.array([max(total[0], extent[0]), total[1] + extent[1], total[2] + extent[2]])
    return total[0], (total[1] / total[2] if total[2] else float("nan"))


def threshold_of(plan: StreamPlan, vmax: float) -> float:
    """|x'| below which used rows are dropped (0 without sign terms)."""
    return 0.0 if plan.sign_fraction is None else plan.sign_fraction * vmax


def edges_of(plan: StreamPlan, sums: FitSums) -> tuple:
    """Map grid spanning the used rows (as :func:`forcemap.grid_edges`)."""
    if sums.n_used == 0:
        raise InputError("no usable samples for the force-state map")
    lo_hi = sums.extremes
    return grid_edges(lo_hi[0:2], lo_hi[2:4], plan.map_bins)


def initial_fit(sums: FitSums) -> tuple:
    """(coefficients, mean target) of the first normal-equation solve."""
    return sums.solve()[0], sums.target_sum / sums.n_used


# ----------------------------------------------------------------------------- result
@dataclass(frozen=True)
class StreamIdentification:
    """The result of a chunked identification (no per-sample arrays are kept).

    Attributes
    ----------
    model : IdentifiedModel
        Mass and parameters with units.
    fit : FitStatistics
        Goodness of fit.
    force_map : ForceStateMap
        The binned transmitted force.
    sums : FitSums
        The sufficient statistics of the sample fit (to pool records).
    gains : ObserverGains
        The estimation filter used.
    n_samples : int
        Samples in the record.
    sample_rate : float
        fs [Hz].
    settle_samples : int
        Leading samples left out (filter start-up).
    mean_bias : float
        Mean estimated accelerometer bias after the start-up [m/s^2].
    source : str
        The record.
    options : dict
        Options the identification ran with.
    warnings : tuple of str
        Warnings from the data and the fit.
    """

    model: IdentifiedModel
    fit: FitStatistics
    force_map: ForceStateMap
    sums: FitSums
    gains: ObserverGains
    n_samples: int
    sample_rate: float
    settle_samples: int
    mean_bias: float
    source: str
    options: dict = field(default_factory=dict)
    warnings: tuple = ()

    @property
    def parameters(self) -> dict:
        return self.model.parameters

    def to_dict(self) -> dict:
        from forcestate.pipeline import __version__

        return {
            "forcestate_version": __version__,
            **self.model.to_dict(),
            "fit": self.fit.to_dict(),
            "estimation": {
                "estimator": "observer",
                "gains": self.gains.to_dict(),
                "mean_bias": None
                if not self.gains.augmented
                else {"value": self.mean_bias, "unit": "m/s^2"},
                "settle_samples": self.settle_samples,
            },
            "map": self.force_map.to_dict(),
            "recording": {
                "source": self.source,
                "sample_rate": {"value": self.sample_rate, "unit": "Hz"},
                "n_samples": self.n_samples,
            },
            "options": dict(self.options),
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """A readable parameter table with units and the fit statistics."""
        lines = [f"{'parameter':<10} {'value':>14}  unit"]
        for p in (self.model.mass, *self.model.parameters.values()):
            lines.append(f"{p.name:<10} {p.value:14.6g}  {p.unit}{'  (fixed)' * p.fixed}")
        f = self.fit
        lines += [
            "",
            f"fit on {f.n_used} {f.on} ({f.n_excluded} excluded): RMS residual "
            f"{f.rms_residual:.4g} N, R^2 {f.r2:.6f}, condition {f.condition_number:.3g}",
            f"states: observer, {self.n_samples} samples streamed in "
            f"{self.options.get('n_chunks', '?')} chunks of {self.options.get('chunk_size')}",
            self.force_map.summary(),
        ]
        return "\n".join(lines + [f"warning: {w}" for w in self.warnings])


def finish(
    plan, vmax, mean_bias, sums, coef, cells, resid, n_chunks, engine
) -> StreamIdentification:
    """Assemble the result from the reduced pass outputs."""
    edges = edges_of(plan, sums)
    nx, nv = plan.map_bins
    count = np.rint(cells[:, 0]).astype(np.int64)
    fmap = ForceStateMap(
        edges[0],
        edges[1],
        count.reshape(nx, nv),
        cells[:, 1].reshape(nx, nv),
        cells[:, 2].reshape(nx, nv),
        plan.map_min_count,
    )
    p = len(plan.names)
    rr, ss_tot, yy, a_r = resid[0], resid[1], resid[2], resid[3:]
    delta, singular = sums.solve(correction=a_r)
    rr = max(rr - 2.0 * delta @ a_r + delta @ sums.gram @ delta, 0.0)
    n_used = sums.n_used
    tolerance = np.finfo(float).eps * max(n_used, p) * singular[0]
    rank = int(np.sum(singular > tolerance))
    if plan.fit_on == "samples":
        coefficients = coef + delta
        rms = float(np.sqrt(rr / n_used))
        rms_target = float(np.sqrt(yy / n_used))
        stats = FitStatistics(
            rms,
            1.0 - rr / ss_tot if ss_tot > 0 else float("nan"),
            rms / rms_target if rms_target > 0 else float("nan"),
            n_used,
            plan.n_samples - n_used,
            float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf"),
            "samples",
        )
    else:
        used = count >= plan.map_min_count
        design = cells[used, 3:] / count[used, None]
        target = cells[used, 1] / count[used]
        fitted = fit_linear(design, target, plan.names, n_excluded=int((~used).sum()), on="map")
        coefficients, stats, rank = fitted.coefficients, fitted.statistics, fitted.rank
    parameters = {
        name: Parameter(name, float(value), unit_of(name))
        for name, value in zip(plan.names, coefficients, strict=True)
    }
    for name, value in plan.shape.items():
        parameters[name] = Parameter(name, float(value), unit_of(name), fixed=True)
    model = IdentifiedModel(Parameter("mass", plan.mass, "kg", fixed=True), parameters, plan.names)
    warnings = []
    if rank < p:
        warnings.append(
            f"the design is rank deficient ({rank} of {p}): some "
            "terms are not identifiable from these data"
        )
    options = {
        "terms": list(plan.names),
        "estimator": "observer",
        "fit_on": plan.fit_on,
        "map_bins": list(plan.map_bins),
        "map_min_count": plan.map_min_count,
        "sign_velocity_fraction": plan.sign_fraction,
        "shape": dict(plan.shape),
        "test_frequency": plan.test_frequency,
        "chunk_size": plan.chunks[0][1] - plan.chunks[0][0],
        "n_chunks": n_chunks,
        "engine": engine,
    }
    return StreamIdentification(
        model,
        stats,
        fmap,
        sums,
        plan.gains,
        plan.n_samples,
        plan.sample_rate,
        plan.settle_samples,
        float(mean_bias),
        plan.source,
        options,
        tuple(warnings),
    )


def run_plan(
    source: ArraySource, plan: StreamPlan, *, cache_bytes: int = 0, workers: int = 1
) -> StreamIdentification:
    """The three passes over the chunks, in memory bounded by the chunk size.

    Parameters
    ----------
    source : ArraySource
        The record.
    plan : StreamPlan
        From :func:`plan_identification`.
    cache_bytes : int
        Keep the estimated states of pass 1 for passes 2 and 3 instead of recomputing
        them (same numbers) when the whole record needs at most this many bytes
        (32 per sample).
    workers : int
        Threads for passes 2 and 3 (the compiled kernels release the GIL).
    """
    from concurrent.futures import ThreadPoolExecutor

    state = initial_state(plan.form, source, plan.sample_rate, plan.channels, plan.gains.dd)
    starts, extents, cache = [], [], []
    for index in range(len(plan.chunks)):
        starts.append(state)
        keep = plan.n_samples * 32 <= cache_bytes
        states, ft, state = chunk_states(source, plan, index, state, force=keep)
        cache.append((states, ft, None) if keep else None)
        extents.append(velocity_extent(states, plan.first_row(index), plan.gains.augmented))
    vmax, mean_bias = combine_extents(extents)
    threshold = threshold_of(plan, vmax)
    with ThreadPoolExecutor(max_workers=max(int(workers), 1)) as pool:
        parts = pool.map(
            lambda i: pass_sums(source, plan, i, starts[i], threshold, cache[i]),
            range(len(starts)),
        )
        sums = empty_sums(plan.names)
        for part in parts:
            sums = sums.merged(part)
        coef, mean = initial_fit(sums)
        edges = edges_of(plan, sums)
        maps = list(
            pool.map(
                lambda i: pass_map(
                    source, plan, i, starts[i], threshold, coef, mean, edges, cache[i]
                ),
                range(len(starts)),
            )
        )
    cells = sum(m[0] for m in maps)
    resid = sum(m[1] for m in maps)
    return finish(plan, vmax, mean_bias, sums, coef, cells, resid, len(plan.chunks), "serial")


def identify_stream(
    source, *, mass: float, terms="k1,b1", chunk_size=DEFAULT_CHUNK_SIZE, **options
):
    """Identify a joint from a record read chunk by chunk (the observer estimator).

    Parameters
    ----------
    source : str, Path or ArraySource
        An HDF5 (``.h5``/``.hdf5``) or Zarr (``.zarr``) file with 1-D datasets
        ``force`` [N], ``acceleration`` [m/s^2], ``displacement`` [m] (``velocity``
        [m/s] optional) and a root attribute ``sample_rate`` [Hz]; or an
        :class:`ArraySource`.
    mass : float
        Effective mass M [kg].
    terms : str or sequence of str
        Term names (``"k1,b1,k3,f_f"``); every registered term but ``kappa``.
    chunk_size : int
        Samples per chunk; memory is O(chunk_size), independent of the record length.
    **options
        ``shape`` (dict), ``test_frequency`` [Hz], ``gains``, ``augmented``, ``fit_on``,
        ``map_bins``, ``map_min_count``, ``sign_velocity_fraction``, as in
        :func:`forcestate.pipeline.identify`; ``cache_bytes`` (states kept between
        passes, default 64 MiB) and ``workers`` (threads, default 1) of :func:`run_plan`.

    Returns
    -------
    StreamIdentification
    """
    cache_bytes = int(options.pop("cache_bytes", DEFAULT_CACHE_BYTES))
    workers = int(options.pop("workers", 1))
    opened = not isinstance(source, ArraySource)
    record = open_source(source) if opened else source
    try:
        plan = plan_identification(record, mass=mass, terms=terms, chunk_size=chunk_size, **options)
        return run_plan(record, plan, cache_bytes=cache_bytes, workers=workers)
    finally:
        if opened:
            record.close()


def identify_arrays(
    force, acceleration, displacement, *, sample_rate, velocity=None, mass, terms="k1,b1", **options
) -> StreamIdentification:
    """:func:`identify_stream` on SI arrays in memory (no design matrix is formed).

    Parameters
    ----------
    force, acceleration, displacement : ndarray, shape (n_samples,)
        [N], [m/s^2], [m].
    sample_rate : float
        fs [Hz].
    velocity : ndarray, shape (n_samples,), optional
        [m/s].
    mass : float
        M [kg].
    terms, **options
        As :func:`identify_stream` (with ``chunk_size``).
    """
    source = ArraySource(sample_rate, force, acceleration, displacement, velocity)
    return identify_stream(source, mass=mass, terms=terms, **options)
