"""First-order linear recursions w_k = lam w_{k-1} + d_k in numpy, without a compiled loop.

The smoother's modal matrices are block-diagonal with 1x1 and 2x2 blocks
(:func:`forcestate.estimation.smoother_design._real_modal`): each 1x1 block is a real
first-order recursion, each 2x2 block in coupled form [[a, b], [-b, a]] a complex one in
z = w_0 + i w_1 with lam = a - i b (any other 2x2 block after its eigendecomposition).
numpy has no recursion primitive (``scipy.signal.lfilter`` has one, but importing
scipy.signal imports scipy.linalg and costs ~0.4 s, more than the recursion at 1e6
samples); so each recursion runs as a scan:

* a slow pole, blocked: the samples in blocks of L, inside a block the zero-start solution
  lam^j cumsum(lam^-j d) (L chosen so that |lam|^-L stays below ``BLOCK_GROWTH`` and the
  phase of lam^L below ``BLOCK_PHASE`` rad: the powers and partial sums then carry a
  relative error of a few ulp times log L), the state entering each block by the same
  scan over the N / L block ends with the pole lam^L, then added as carry * lam^(j+1);
* a fast pole (|lam|^T below ``NEGLIGIBLE`` within T <= ``DOUBLING_SPAN`` samples), by
  recursive doubling: w[s:] += lam^s w[:-s] for s = 1, 2, 4, ... until lam^s is negligible
  (exact to rounding: what it leaves out is below 1e-17 of the terms kept); every factor
  has |lam^s| <= 1, so nothing grows.

These are pure numpy functions of arrays (no state, no numba).
"""

from __future__ import annotations

import numpy as np

BLOCK_GROWTH = 1e3  # bound on |lam|^-L inside a block: the partial sums' growth
BLOCK_PHASE = 64.0  # bound on |arg lam| L [rad]: the powers' phase error ~ eps * this
NEGLIGIBLE = 1e-17  # a contribution times |lam|^s below this fraction is dropped
DOUBLING_SPAN = 64  # poles with |lam|^64 < NEGLIGIBLE run by doubling (6 passes at most)


def _powers(lam: complex, exponents: np.ndarray) -> np.ndarray:
    """lam ** exponents, real for a real lam; |lam|^j exp(i j arg lam) for a complex one
    (the complex power of numpy goes through log and exp with the same rounding)."""
    if isinstance(lam, complex):
        return np.abs(lam) ** exponents * np.exp(1j * np.angle(lam) * exponents)
    return lam**exponents


def _doubling(lam, drive: np.ndarray, start, span: int) -> np.ndarray:
    """Scan by recursive doubling over ``span`` samples of memory (see the module)."""
    values = np.empty(drive.size + 1, dtype=np.result_type(drive, lam))
    values[0] = start
    values[1:] = drive
    shift, factor = 1, lam
    while shift < values.size:
        values[shift:] += factor * values[:-shift]
        if 2 * shift >= span:  # every output now holds the terms up to lam^(2 shift - 1)
            break
        shift, factor = 2 * shift, factor * factor
    return values[1:]


def _doubling_span(magnitude: float) -> int:
    """Samples after which |lam|^s < NEGLIGIBLE (0 for lam = 0)."""
    if magnitude == 0.0:
        return 0
    return int(np.ceil(np.log(NEGLIGIBLE) / np.log(magnitude)))


def first_order_scan(lam, drive: np.ndarray, start=0.0) -> np.ndarray:
    """w_k = lam w_{k-1} + d_k for k = 0 .. N-1 from w_{-1} = ``start``.

    Parameters
    ----------
    lam : float or complex
        The pole (dimensionless, per sample); |lam| <= 1 keeps the recursion stable.
    drive : ndarray, shape (N,)
        The inputs d_k, real or complex (same units as w).
    start : float or complex
        The state before the first sample.

    Returns
    -------
    ndarray, shape (N,)
        The states w_k, complex when ``lam``, ``drive`` or ``start`` is.
    """
    drive = np.asarray(drive)
    if isinstance(lam, complex) or np.iscomplexobj(drive) or isinstance(start, complex):
        lam, drive, start = complex(lam), drive.astype(complex, copy=False), complex(start)
    else:
        lam, drive, start = float(lam), drive.astype(float, copy=False), float(start)
    size = drive.size
    magnitude = abs(lam)
    if size == 0:
        return drive.copy()
    if magnitude == 0.0:
        return drive.copy()
    span = _doubling_span(magnitude) if magnitude < 1.0 else size + 1
    if span <= DOUBLING_SPAN:
        return _doubling(lam, drive, start, span)
    rate = abs(np.log(magnitude))
    phase = abs(np.angle(lam)) if isinstance(lam, complex) else 0.0
    length = min(size, np.log(BLOCK_GROWTH) / max(rate, 1e-300), BLOCK_PHASE / max(phase, 1e-300))
    length = max(int(length), 2)
    blocks = -(-size // length)
    padded = np.zeros(blocks * length, dtype=drive.dtype)
    padded[:size] = drive
    padded = padded.reshape(blocks, length)
    exponents = np.arange(length, dtype=float)
    up = _powers(lam, exponents)  # lam^j, j = 0 .. L-1
    down = _powers(lam, -exponents)  # lam^-j
    local = np.cumsum(padded * down, axis=1)
    local *= up  # zero-start solution inside each block
    entering = np.empty(blocks, dtype=local.dtype)  # the state before each block
    entering[0] = start
    if blocks > 1:
        entering[1:] = first_order_scan(_powers(lam, float(length)), local[:-1, -1], start)
    local += entering[:, None] * (up * lam)[None, :]
    return local.reshape(-1)[:size]


def block_poles(specs) -> tuple:
    """The scalar recursions of a block-diagonal modal matrix.

    Parameters
    ----------
    specs : sequence of (int, ndarray)
        (first state index, block) pairs, each block (1, 1) or (2, 2).

    Returns
    -------
    tuple of (int, int, complex or float, ndarray or None)
        (start, size, pole, basis): a 1x1 block's real pole; a coupled 2x2 block's complex
        pole a - i b in z = w_0 + i w_1 (basis None); any other 2x2 block its two
        eigenvalues and eigenvector basis V (pole an array, w = Re V z).
    """
    poles = []
    for start, block in specs:
        block = np.asarray(block, dtype=float)
        if block.shape == (1, 1):
            poles.append((start, 1, float(block[0, 0]), None))
        elif block[0, 0] == block[1, 1] and block[0, 1] == -block[1, 0]:
            poles.append((start, 2, complex(block[0, 0], -block[0, 1]), None))
        else:
            values, basis = np.linalg.eig(block)
            poles.append((start, 2, values.astype(complex), basis.astype(complex)))
    return tuple(poles)


def modal_scan(poles, drive: np.ndarray, state: np.ndarray, out: np.ndarray) -> np.ndarray:
    """w_k = B w_{k-1} + e_k for the block-diagonal B of ``poles`` (:func:`block_poles`).

    Parameters
    ----------
    poles : tuple
        From :func:`block_poles`.
    drive : ndarray, shape (n, N)
        The inputs e_k in modal coordinates.
    state : ndarray, shape (n,)
        w_{-1}.
    out : ndarray, shape (n, N)
        Receives the states w_k (may be ``drive`` itself).

    Returns
    -------
    ndarray, shape (n,)
        The last state w_{N-1} (``state`` when N = 0).
    """
    for start, size, pole, basis in poles:
        rows = slice(start, start + size)
        if size == 1:
            out[start] = first_order_scan(pole, drive[start], state[start])
        elif basis is None:
            z = first_order_scan(
                pole, drive[start] + 1j * drive[start + 1], complex(state[start], state[start + 1])
            )
            out[start], out[start + 1] = z.real, z.imag
        else:
            inverse = np.linalg.inv(basis)
            z0, z1 = inverse @ drive[rows], inverse @ state[rows]
            z = np.stack([first_order_scan(p, d, s) for p, d, s in zip(pole, z0, z1, strict=True)])
            out[rows] = (basis @ z).real
    return out[:, -1].copy() if out.shape[1] else np.array(state, dtype=float)


def apply_matrix(matrix: np.ndarray, values: np.ndarray, out: np.ndarray | None = None):
    """matrix @ values for a small matrix (at most 4 x 4) and values (k, N), column by column
    in a fixed order of additions: each column's result depends only on that column (a BLAS
    product may sum in an order that depends on the array's length and alignment), so the
    smoother's result does not depend on its block size.

    Parameters
    ----------
    matrix : ndarray, shape (r, k)
    values : ndarray, shape (k, N)
    out : ndarray, shape (r, N), optional
        Receives the product; must not overlap ``values``.

    Returns
    -------
    ndarray, shape (r, N)
    """
    rows, inner = matrix.shape
    out = np.empty((rows, values.shape[1])) if out is None else out
    term = np.empty(values.shape[1])
    for i in range(rows):
        np.multiply(values[0], matrix[i, 0], out=out[i])
        for j in range(1, inner):
            np.multiply(values[j], matrix[i, j], out=term)
            out[i] += term
    return out
