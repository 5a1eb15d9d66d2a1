"""The smoother's recursions as cached numba kernels: the reference implementation of
:mod:`forcestate.estimation.smoother_scan`'s numpy scans, and the path of long records
(see ``NUMBA_SAMPLES`` in :mod:`forcestate.estimation.smoother_apply`).

Importing this module imports numba (~0.7 s) and the first call of each kernel loads it
from numba's cache (~0.05-0.1 s each): :mod:`~forcestate.estimation.smoother_apply`
imports it only when it runs these kernels.
"""

from __future__ import annotations

import numba
import numpy as np


def _dense_blocks(specs, n: int) -> np.ndarray:
    """The block-diagonal B as a dense (4, 4) matrix (zero-padded past ``n`` states)."""
    matrix = np.zeros((4, 4))
    for start, block in specs:
        size = block.shape[0]
        matrix[start : start + size, start : start + size] = block
    return matrix


def _padded(matrix: np.ndarray, rows: int = 4, columns: int = 4) -> np.ndarray:
    out = np.zeros((rows, columns))
    out[: matrix.shape[0], : matrix.shape[1]] = matrix
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _step(b, w0, w1, w2, w3, d0, d1, d2, d3):  # pragma: no cover
    """B w + d for a block-diagonal 4 x 4 B of 1x1 and 2x2 blocks, summed in pairs:
    (b_i0 w0 + b_i1 w1) + (b_i2 w2 + b_i3 w3), which with the zeros of B is exactly each
    block's own b_ii w_i + b_ij w_j, on a chain two additions deep."""
    return (
        ((b[0, 0] * w0 + b[0, 1] * w1) + (b[0, 2] * w2 + b[0, 3] * w3)) + d0,
        ((b[1, 0] * w0 + b[1, 1] * w1) + (b[1, 2] * w2 + b[1, 3] * w3)) + d1,
        ((b[2, 0] * w0 + b[2, 1] * w1) + (b[2, 2] * w2 + b[2, 3] * w3)) + d2,
        ((b[3, 0] * w0 + b[3, 1] * w1) + (b[3, 2] * w2 + b[3, 3] * w3)) + d3,
    )


@numba.njit(cache=True, nogil=True)
def _forward_kernel(y, inputs, blocks, state, out, offset):  # pragma: no cover
    """w_k = B w_{k-1} + K y_k from w_{-1} = ``state`` into ``out[:, offset + k]``; the last w.

    ``y`` (m, length) scaled measurements, ``inputs`` K (4, m) and ``blocks`` B (4, 4)
    zero-padded past the ``out.shape[0]`` states: every modal block advances in the same
    loop (their chains overlap), the input product fused into it (no array of inputs).
    """
    m, length = y.shape
    n = out.shape[0]
    w0, w1, w2, w3 = state[0], state[1], state[2], state[3]
    for k in range(length):
        d0 = d1 = d2 = d3 = 0.0
        for j in range(m):
            value = y[j, k]
            d0 += inputs[0, j] * value
            d1 += inputs[1, j] * value
            d2 += inputs[2, j] * value
            d3 += inputs[3, j] * value
        w0, w1, w2, w3 = _step(blocks, w0, w1, w2, w3, d0, d1, d2, d3)
        out[0, offset + k] = w0
        out[1, offset + k] = w1
        out[2, offset + k] = w2
        if n == 4:
            out[3, offset + k] = w3
    return np.array([w0, w1, w2, w3])


@numba.njit(cache=True, nogil=True)
def _backward_kernel(w, inputs, blocks, output, state):  # pragma: no cover
    """The backward recursion over ``w`` (n, N) in reverse time, overwriting it in place.

    At each k from N - 1 down to 0: u = B u + J w[:, k] (from u = ``state``), then
    w[:, k] = C u; J = ``inputs``, B = ``blocks``, C = ``output``, each (4, 4) zero-padded
    past the n states.  Returns the last u (the state at sample 0), shape (4,).
    """
    n, length = w.shape
    u0, u1, u2, u3 = state[0], state[1], state[2], state[3]
    for k in range(length - 1, -1, -1):
        x0, x1, x2 = w[0, k], w[1, k], w[2, k]
        x3 = w[3, k] if n == 4 else 0.0
        d0 = inputs[0, 0] * x0 + inputs[0, 1] * x1 + inputs[0, 2] * x2 + inputs[0, 3] * x3
        d1 = inputs[1, 0] * x0 + inputs[1, 1] * x1 + inputs[1, 2] * x2 + inputs[1, 3] * x3
        d2 = inputs[2, 0] * x0 + inputs[2, 1] * x1 + inputs[2, 2] * x2 + inputs[2, 3] * x3
        d3 = inputs[3, 0] * x0 + inputs[3, 1] * x1 + inputs[3, 2] * x2 + inputs[3, 3] * x3
        u0, u1, u2, u3 = _step(blocks, u0, u1, u2, u3, d0, d1, d2, d3)
        w[0, k] = output[0, 0] * u0 + output[0, 1] * u1 + output[0, 2] * u2 + output[0, 3] * u3
        w[1, k] = output[1, 0] * u0 + output[1, 1] * u1 + output[1, 2] * u2 + output[1, 3] * u3
        w[2, k] = output[2, 0] * u0 + output[2, 1] * u1 + output[2, 2] * u2 + output[2, 3] * u3
        if n == 4:
            w[3, k] = output[3, 0] * u0 + output[3, 1] * u1 + output[3, 2] * u2 + output[3, 3] * u3
    return np.array([u0, u1, u2, u3])


def operands(inputs: np.ndarray, specs, n: int) -> tuple:
    """(inputs, B) of the kernels, zero-padded to 4 states."""
    return _padded(inputs, 4, inputs.shape[1]), _dense_blocks(specs, n)


def state4(state, n: int) -> np.ndarray:
    """A modal state of n entries zero-padded to the kernels' 4."""
    out = np.zeros(4)
    out[:n] = np.asarray(state, dtype=float)[:n]
    return out


def run_modal(specs, inputs: np.ndarray, state: np.ndarray) -> np.ndarray:
    """w_k = B w_{k-1} + e_k (as ``smoother_apply._run_modal``) by the forward kernel with an
    identity input matrix (its products with the zeros and ones are exact)."""
    e = np.ascontiguousarray(inputs, dtype=float)
    n = e.shape[0]
    out = np.empty_like(e)
    identity = _padded(np.eye(n), 4, n)
    _forward_kernel(e, identity, _dense_blocks(specs, n), state4(state, n), out, 0)
    return out
