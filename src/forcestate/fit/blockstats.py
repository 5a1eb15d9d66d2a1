"""Mergeable per-block sufficient statistics of a candidate library (for the selection).

Every score the term selection needs (least-squares fits of candidate subsets, their
batch-means intervals, the block cross-validation, the fits on each half, the force
a mass error puts along a term) is a function of the per-block cross products
X_b^T X_b, X_b^T y_b and y_b^T y_b of the library columns and the target.  They are
computed once, in one pass over the rows, for the columns that do not depend on a
shape parameter; a column at a new shape value (k_db at some x_db) costs one pass
over the rows for its products with the others (with a builder that takes a row range,
the columns of a candidate's whole start grid share one pass, cell by cell, and no
full-length column is kept), and is cached by value.  A subset
fit is then a solve on a (k x k) sub-Gram matrix, whatever the number of rows.

Blocks
------
The rows are taken in record order (record by record in a joint fit) and cut into
``2 B`` equal "fine" batches (B = 30, fewer when there are under 8 rows per batch);
a fine batch that straddles the middle of a record (the halves) is split there.
The B batches of the batch-means interval are the pairs of fine batches, the 5
cross-validation folds are runs of 2B / 5 fine batches, and each half's own
interval uses the fine batches inside it as its batches.

Numerics
--------
Columns are scaled to unit RMS before a solve; a column whose part orthogonal to the
columns before it has an RMS below ``COLLINEAR`` (relative) is dropped from that fit
(pivoted in column order, like a QR that drops tiny |R_ii|).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

N_BATCHES = 30
N_FOLDS = 5
COLLINEAR = 1e-6  # relative RMS of a column's new direction below which it is dropped
CACHE_BYTES = 64 * 2**20  # row buffers of shape-dependent columns (cross products)


class Blocks:
    """The cell structure of ``n`` rows in record order (see the module docstring).

    Parameters
    ----------
    half : ndarray of int, shape (n,)
        0 or 1: the half of its record each row lies in (rows in record order).
    """

    def __init__(self, half: np.ndarray):
        half = np.asarray(half, int)
        n = half.size
        count = int(max(2, min(N_BATCHES, n // 8)))
        fine = np.minimum((np.arange(n) * 2 * count) // max(n, 1), 2 * count - 1)
        key = 2 * fine + half
        self.starts = np.flatnonzero(np.r_[True, np.diff(key) != 0])
        self.stops = np.r_[self.starts[1:], n]
        self.fine = fine[self.starts]
        self.half = half[self.starts]
        self.batch = self.fine // 2
        self.fold = (self.fine * N_FOLDS) // (2 * count)
        self.count = (self.stops - self.starts).astype(float)
        self.n_rows = n

    @classmethod
    def split(cls, n: int, n_first: int) -> Blocks:
        """The cells of ``n`` rows whose first ``n_first`` lie in half 0, without a
        per-row array (the streamed selection): the same cells as ``Blocks(half)``."""
        self = cls.__new__(cls)
        count = int(max(2, min(N_BATCHES, n // 8)))
        span = 2 * count
        # fine(i) = i 2c // n steps up at i = ceil(j n / 2c); the half at n_first
        steps = [(j * n + span - 1) // span for j in range(1, span)]
        starts = np.unique(np.array([0, *steps, n_first], dtype=np.int64))
        starts = starts[(starts < n) | (starts == 0)]
        self.starts = starts
        self.stops = np.r_[starts[1:], n].astype(starts.dtype)
        self.fine = np.minimum((starts * span) // max(n, 1), span - 1)
        self.half = (starts >= n_first).astype(int)
        self.batch = self.fine // 2
        self.fold = (self.fine * N_FOLDS) // span
        self.count = (self.stops - self.starts).astype(float)
        self.n_rows = n
        return self

    @property
    def n_cells(self) -> int:
        return self.starts.size

    def sums(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per-cell sums of a * b, shape (n_cells,) (a, b in record order)."""
        return np.array(
            [np.dot(a[s:e], b[s:e]) for s, e in zip(self.starts, self.stops, strict=True)]
        )

    def cross(self, parts, column: np.ndarray) -> np.ndarray:
        """Per-cell [parts]^T column, shape (n_cells, total columns of ``parts``)."""
        out = np.empty((self.n_cells, sum(p.shape[1] for p in parts)))
        for i, (s, e) in enumerate(zip(self.starts, self.stops, strict=True)):
            out[i] = _cell_cross(parts, column[s:e], s, e)
        return out

    def gram(self, parts) -> np.ndarray:
        """Per-cell [parts]^T [parts], shape (n_cells, k, k), k the total columns.

        ``parts`` are 2-D arrays of the same rows (side by side); each cell's rows are
        copied into one reused buffer, so no full-size matrix is formed.
        """
        k = sum(p.shape[1] for p in parts)
        out = np.empty((self.n_cells, k, k))
        longest = int(np.max(self.stops - self.starts, initial=0))
        buffer = np.empty((longest, k))
        for i, (s, e) in enumerate(zip(self.starts, self.stops, strict=True)):
            chunk = buffer[: e - s]
            j = 0
            for p in parts:
                chunk[:, j : j + p.shape[1]] = p[s:e]
                j += p.shape[1]
            out[i] = chunk.T @ chunk
        return out


def _cell_cross(parts, rows: np.ndarray, start: int, stop: int) -> np.ndarray:
    """[parts]^T rows on the rows start:stop of the parts, shape (total columns,)."""
    out = []
    for p in parts:  # a one-column part as a 1-D dot (matmul with (L, 1) is slow)
        if p.shape[1] == 1:
            out.append([np.dot(rows, p[start:stop, 0])])
        else:
            out.append(rows @ p[start:stop])
    return np.concatenate(out)


class ColumnStats:
    """Per-cell cross products of named columns, computed once per column.

    Parameters
    ----------
    blocks : Blocks
        Cell structure of the rows.
    keys : sequence of hashable
        Names of the columns known up front (the target among them).
    base : sequence of ndarray, shape (n, k_i) each
        Those columns, side by side, rows in record order; their products are
        formed in one pass.
    builder : callable, optional
        ``builder(key) -> ndarray (n,)`` in record order: a further column (a term
        at a shape value), built when first asked for (the rows' buffers, at most
        ``CACHE_BYTES``, are reused); with ``chunked``, ``builder(key, start, stop)``
        gives rows start:stop only, and is called cell by cell by :meth:`prepare`,
        which forms every product a fit needs at once and keeps no full-length rows.
    chunked : bool
        The builder takes a row range.
    """

    def __init__(self, blocks: Blocks, keys, base, builder=None, chunked=False):
        parts = [np.asarray(p, float) for p in base]
        self._start(blocks, keys, parts, blocks.gram(parts), builder, chunked)

    @classmethod
    def of_cells(cls, blocks: Blocks, keys, cell_gram: np.ndarray) -> ColumnStats:
        """Statistics from per-cell products merged elsewhere (the streamed selection).

        ``cell_gram`` (n_cells, k, k) holds the products of the ``keys`` columns in
        each cell of ``blocks``; there is no builder, so every key a fit asks for must
        be one of ``keys``.
        """
        self = cls.__new__(cls)
        self._start(blocks, keys, [], np.asarray(cell_gram, float), None, False)
        return self

    def _start(self, blocks, keys, parts, base_gram, builder, chunked) -> None:
        self.blocks = blocks
        self.builder = builder
        self.chunked = chunked
        self.base_keys = list(keys)
        self._index = {key: j for j, key in enumerate(self.base_keys)}
        self._parts = parts
        self._where = []  # (part, column) of each base key
        for index, part in enumerate(self._parts):
            self._where += [(index, j) for j in range(part.shape[1])]
        self._base_gram = base_gram
        self._with_base = {}  # key -> (n_cells, n_base) products with the base columns
        self._pairs = {}  # frozenset of two non-base keys -> (n_cells,)
        self._totals = {}  # (key, key) -> sum over the cells
        self._rows = OrderedDict()  # non-base key -> row values (LRU)
        self.passes = 0

    def _column(self, key):
        if key in self._index:
            part, j = self._where[self._index[key]]
            return self._parts[part][:, j]
        if key in self._rows:
            self._rows.move_to_end(key)
            return self._rows[key]
        n = self.blocks.n_rows
        slots = max(2, CACHE_BYTES // max(8 * n, 1))
        if len(self._rows) >= slots:  # the least recently used row buffer is reused
            column = self._rows.popitem(last=False)[1]
        else:
            column = np.empty(n)
        column[:] = self.builder(key)  # (chunked builders never come here: prepare)
        self.passes += 1
        self._rows[key] = column
        if key not in self._with_base:
            self._with_base[key] = self.blocks.cross(self._parts, column)
        return column

    def prepare(self, groups) -> None:
        """Products of the new columns of ``groups`` in one pass over the cells.

        ``groups`` is a sequence of key lists (the keys of the fits about to be scored,
        such as one candidate at every start-grid value of its shape parameter).  Every
        key not yet known gets its products with the base columns, and every two keys
        of a group their products, as :meth:`_column` and :meth:`_pair` would give them
        one key at a time (the same dot products, so the same values), but cell by cell
        for all the keys at once: each cell's base rows are read from memory once, not
        once per key.  A no-op unless the builder takes a row range (``chunked``).
        """
        if not self.chunked:
            return
        new, pairs = self._unknown(groups)
        if not new and not pairs:
            return
        built = list(dict.fromkeys([*new, *(k for pair in pairs for k in pair)]))
        blocks, widths = self.blocks, [p.shape[1] for p in self._parts]
        crossed = {key: np.empty((blocks.n_cells, sum(widths))) for key in new}
        summed = {pair: np.empty(blocks.n_cells) for pair in pairs}
        for i, (s, e) in enumerate(zip(blocks.starts, blocks.stops, strict=True)):
            rows = {key: self.builder(key, s, e) for key in built}
            for key in new:
                crossed[key][i] = _cell_cross(self._parts, rows[key], s, e)
            for a, b in pairs:
                summed[(a, b)][i] = np.dot(rows[a], rows[b])
        self.passes += len(built)
        self._with_base.update(crossed)
        self._pairs.update({frozenset(pair): value for pair, value in summed.items()})

    def _unknown(self, groups) -> tuple:
        """(new keys, new key pairs) that ``groups`` of keys need and are not yet known:
        the keys without a cross-product with the base columns and the pairs of new keys
        without their cell products, each in first-seen order."""
        new, pairs = {}, {}  # dicts as ordered sets
        for keys in groups:
            extra = [k for k in keys if k not in self._index]
            new.update({k: None for k in extra if k not in self._with_base})
            for i, a in enumerate(extra):
                for b in extra[i:]:
                    if frozenset((a, b)) not in self._pairs:
                        pairs.setdefault(frozenset((a, b)), (a, b))
        return list(new), list(pairs.values())

    def _pair(self, a, b) -> np.ndarray:
        ia, ib = self._index.get(a), self._index.get(b)
        if ia is not None and ib is not None:
            return self._base_gram[:, ia, ib]
        if ia is not None or ib is not None:
            other, j = (b, ia) if ia is not None else (a, ib)
            if other not in self._with_base:
                self._learn([other])
            return self._with_base[other][:, j]
        key = frozenset((a, b))
        if key not in self._pairs:
            if self.chunked:
                self.prepare([[a, b]])
            else:
                self._pairs[key] = self.blocks.sums(self._column(a), self._column(b))
        return self._pairs[key]

    def _learn(self, keys) -> None:
        """The products of ``keys`` with the base (cell by cell without full-length rows
        when the builder takes a row range; else from the cached rows)."""
        if self.chunked:
            self.prepare([keys])
            return
        for key in keys:
            if key not in self._index and key not in self._with_base:
                self._column(key)

    def total(self, keys, target) -> tuple:
        """Summed over all cells: (G (k, k), g (k,), yy) (cached per pair)."""
        keys = list(keys)
        if self.chunked:  # every missing product of the set in one pass over the cells
            self.prepare([[*keys, target]])
        k = len(keys)
        G = np.empty((k, k))
        for i, a in enumerate(keys):
            for j in range(i, k):
                G[i, j] = G[j, i] = self._total(a, keys[j])
        g = np.array([self._total(a, target) for a in keys])
        return G, g, self._total(target, target)

    def _total(self, a, b) -> float:
        key = (a, b)
        if key not in self._totals:
            self._totals[key] = self._totals[(b, a)] = float(self._pair(a, b).sum())
        return self._totals[key]

    def gram(self, keys, target) -> tuple:
        """Per-cell (G, g, yy): X^T X (n_cells, k, k), X^T y (n_cells, k), y^T y (n_cells,)."""
        keys = list(keys)
        k, cells = len(keys), self.blocks.n_cells
        self._learn(keys)  # products with the base: one pass per new column, or one in all
        G = np.empty((cells, k, k))
        for i, a in enumerate(keys):
            for j in range(i, k):
                G[:, i, j] = G[:, j, i] = self._pair(a, keys[j])
        g = np.column_stack([self._pair(a, target) for a in keys]) if k else np.zeros((cells, 0))
        return G, g, self._pair(target, target)


def solve(G: np.ndarray, g: np.ndarray, n_rows: float) -> tuple:
    """Least-squares coefficients and kept-column mask from summed G, g.

    Columns are scaled to unit RMS; a column whose new direction has an RMS below
    ``COLLINEAR`` is dropped (coefficient 0), pivoting in column order.
    """
    k = g.size
    if k == 0:
        return np.zeros(0), np.zeros(0, bool)
    diag = np.diag(G).copy()
    scale = np.sqrt(np.maximum(diag, 0.0) / max(n_rows, 1.0))
    scale = np.where(scale > 0, scale, 1.0)
    Gs = G / np.outer(scale, scale)
    gs = g / scale
    tol = COLLINEAR**2 * max(n_rows, 1.0)
    try:  # the common case: no column collinear, one Cholesky
        L = np.linalg.cholesky(Gs)
    except np.linalg.LinAlgError:
        L = None
    if L is not None and np.all(np.diag(L) ** 2 > tol):
        # the two triangular solves by numpy's LU (k is a few tens at most: the O(k^3) is
        # nothing beside the import of scipy.linalg, 0.2-0.5 s of a fresh --terms auto run)
        z = np.linalg.solve(L, gs)
        return np.linalg.solve(L.T, z) / scale, np.ones(k, bool)
    keep = np.zeros(k, bool)
    L = np.zeros((k, k))
    kept = []
    for j in range(k):
        if kept:
            Lk = L[np.ix_(kept, kept)]
            row = np.linalg.solve(Lk, Gs[kept, j]) if kept else np.zeros(0)
            pivot = Gs[j, j] - row @ row
        else:
            row, pivot = np.zeros(0), Gs[j, j]
        if pivot > tol:
            L[j, kept] = row
            L[j, j] = np.sqrt(pivot)
            kept.append(j)
            keep[j] = True
    coefficients = np.zeros(k)
    if kept:
        Lk = L[np.ix_(kept, kept)]
        z = np.linalg.solve(Lk, gs[kept])
        coefficients[kept] = np.linalg.solve(Lk.T, z)
    return coefficients / scale, keep


def rss(G: np.ndarray, g: np.ndarray, yy: float, coefficients: np.ndarray) -> float:
    """Residual sum of squares y'y - 2 c'g + c'Gc (>= 0)."""
    return float(max(yy - 2.0 * coefficients @ g + coefficients @ G @ coefficients, 0.0))
