"""Transmitted force and the force-state map.

F_T = F - M x'' at every sample; the map bins F_T over a grid of (x, x') and
keeps per-cell count, mean and standard deviation.  Cells with fewer than
``min_count`` samples are holes: their mean is NaN, never filled.  The map is
built from per-cell sums (count, sum, sum of squares), so records can be
accumulated chunk by chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.errors import InputError


def transmitted_force(force: np.ndarray, acceleration: np.ndarray, mass: float) -> np.ndarray:
    """F_T = F - M x'' [N], shape (n_samples,).

    Parameters
    ----------
    force : ndarray, shape (n_samples,)
        Applied force F [N].
    acceleration : ndarray, shape (n_samples,)
        Acceleration x'' [m/s^2].
    mass : float
        Effective mass M [kg].
    """
    out = np.multiply(float(mass), np.asarray(acceleration, dtype=float))  # one new array
    return np.subtract(np.asarray(force, dtype=float), out, out=out)


@dataclass(frozen=True)
class ForceStateMap:
    """The transmitted force binned over the state plane.

    Attributes
    ----------
    displacement_edges : ndarray, shape (n_x + 1,)
        Bin edges in displacement [m].
    velocity_edges : ndarray, shape (n_v + 1,)
        Bin edges in velocity [m/s].
    count : ndarray, shape (n_x, n_v)
        Samples per cell.
    total : ndarray, shape (n_x, n_v)
        Sum of F_T per cell [N].
    total_squares : ndarray, shape (n_x, n_v)
        Sum of F_T^2 per cell [N^2].
    min_count : int
        Cells with fewer samples are holes.
    """

    displacement_edges: np.ndarray
    velocity_edges: np.ndarray
    count: np.ndarray
    total: np.ndarray
    total_squares: np.ndarray
    min_count: int = 3

    @property
    def holes(self) -> np.ndarray:
        """Boolean mask of cells with too few samples, shape (n_x, n_v)."""
        return self.count < self.min_count

    @property
    def mean(self) -> np.ndarray:
        """Mean F_T per cell [N]; NaN in holes."""
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.total / self.count
        return np.where(self.holes, np.nan, mean)

    @property
    def std(self) -> np.ndarray:
        """Sample standard deviation of F_T per cell [N]; NaN in holes and 1-sample cells."""
        with np.errstate(invalid="ignore", divide="ignore"):
            var = (self.total_squares - self.total**2 / self.count) / (self.count - 1)
        return np.where(self.holes | (self.count < 2), np.nan, np.sqrt(np.maximum(var, 0.0)))

    @property
    def displacement_centres(self) -> np.ndarray:
        return 0.5 * (self.displacement_edges[1:] + self.displacement_edges[:-1])

    @property
    def velocity_centres(self) -> np.ndarray:
        return 0.5 * (self.velocity_edges[1:] + self.velocity_edges[:-1])

    @property
    def hole_fraction(self) -> float:
        return float(self.holes.mean())

    def merged(self, other: ForceStateMap) -> ForceStateMap:
        """The map of two records on the same grid (sums add)."""
        if not (
            np.array_equal(self.displacement_edges, other.displacement_edges)
            and np.array_equal(self.velocity_edges, other.velocity_edges)
        ):
            raise InputError("force-state maps on different grids cannot be merged")
        return ForceStateMap(
            self.displacement_edges,
            self.velocity_edges,
            self.count + other.count,
            self.total + other.total,
            self.total_squares + other.total_squares,
            self.min_count,
        )

    def to_rows(self) -> list:
        """One row per cell: x centre, v centre, count, mean, std, hole."""
        rows = []
        mean, std, holes = self.mean, self.std, self.holes
        for i, xc in enumerate(self.displacement_centres):
            for j, vc in enumerate(self.velocity_centres):
                rows.append(
                    (
                        float(xc),
                        float(vc),
                        int(self.count[i, j]),
                        float(mean[i, j]),
                        float(std[i, j]),
                        bool(holes[i, j]),
                    )
                )
        return rows

    def to_dict(self) -> dict:
        return {
            "shape": list(self.count.shape),
            "displacement_range": {
                "value": [float(self.displacement_edges[0]), float(self.displacement_edges[-1])],
                "unit": "m",
            },
            "velocity_range": {
                "value": [float(self.velocity_edges[0]), float(self.velocity_edges[-1])],
                "unit": "m/s",
            },
            "min_count": self.min_count,
            "hole_fraction": self.hole_fraction,
        }

    def summary(self) -> str:
        nx, nv = self.count.shape
        return (
            f"force-state map {nx} x {nv} cells, {int(self.count.sum())} samples, "
            f"{100 * self.hole_fraction:.1f} % holes (cells with < {self.min_count} samples)"
        )


def grid_edges(displacement, velocity, bins=(25, 25), margin: float = 1e-9) -> tuple:
    """Uniform grid edges spanning the data, shapes (n_x + 1,) and (n_v + 1,)."""
    nx, nv = (bins, bins) if np.isscalar(bins) else bins
    edges = []
    for values, n in ((displacement, nx), (velocity, nv)):
        lo, hi = float(np.min(values)), float(np.max(values))
        pad = margin * max(hi - lo, abs(hi), 1e-300)
        edges.append(np.linspace(lo - pad, hi + pad, int(n) + 1))
    return edges[0], edges[1]


def masked_rms(values: np.ndarray, mask: np.ndarray) -> float:
    """RMS of ``values[mask]`` (NaN when the mask is empty), walked in chunks: no copies."""
    total, count = 0.0, 0
    for lo in range(0, values.size, 1 << 16):
        piece = values[lo : lo + (1 << 16)][mask[lo : lo + (1 << 16)]]
        total += float(piece @ piece)
        count += piece.size
    return float(np.sqrt(total / count)) if count else float("nan")


def _bin_of(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """``searchsorted(edges, values, side="right") - 1`` for increasing, evenly spaced edges.

    The bin from arithmetic, then corrected by one where rounding put it beside the edge
    (so a value on an edge lands exactly where ``searchsorted`` puts it); about 10x faster
    than the binary search on long records.  Edges that are not even use the search.
    """
    n = edges.size - 1
    width = (edges[-1] - edges[0]) / n
    if n < 1 or not width > 0 or not np.allclose(np.diff(edges), width, rtol=1e-9, atol=0):
        return np.searchsorted(edges, values, side="right") - 1
    guess = np.floor((values - edges[0]) / width)
    np.clip(guess, -1, n, out=guess)
    index = guess.astype(np.int64)
    padded = np.concatenate([[-np.inf], edges, [np.inf]])  # padded[i + 1] = edges[i]
    index -= values < padded[index + 1]  # below its lower edge: one down
    index += values >= padded[index + 2]  # at or above its upper edge: one up
    return index


def cell_index(displacement, velocity, displacement_edges, velocity_edges) -> np.ndarray:
    """Flat cell index of each sample, -1 outside the grid, shape (n_samples,)."""
    nx, nv = displacement_edges.size - 1, velocity_edges.size - 1
    displacement, velocity = np.asarray(displacement, float), np.asarray(velocity, float)
    out = np.empty(displacement.size, dtype=np.int64)
    for lo in range(0, displacement.size, 1 << 16):
        hi = lo + (1 << 16)
        ix = _bin_of(displacement[lo:hi], displacement_edges)
        iv = _bin_of(velocity[lo:hi], velocity_edges)
        inside = (ix >= 0) & (ix < nx) & (iv >= 0) & (iv < nv)
        out[lo:hi] = np.where(inside, ix * nv + iv, -1)
    return out


def force_state_map(
    displacement: np.ndarray,
    velocity: np.ndarray,
    transmitted: np.ndarray,
    *,
    bins=(25, 25),
    edges: tuple | None = None,
    min_count: int = 3,
    mask: np.ndarray | None = None,
) -> ForceStateMap:
    """Bin the transmitted force over a (x, x') grid.

    Parameters
    ----------
    displacement : ndarray, shape (n_samples,)
        Displacement x [m].
    velocity : ndarray, shape (n_samples,)
        Velocity x' [m/s].
    transmitted : ndarray, shape (n_samples,)
        Transmitted force F_T [N].
    bins : int or (int, int)
        Number of cells in x and x' when ``edges`` is not given.
    edges : (ndarray, ndarray), optional
        Explicit displacement and velocity edges.
    min_count : int
        Cells with fewer samples are holes.
    mask : ndarray of bool, shape (n_samples,), optional
        Only these samples are binned (as if the arrays were indexed by it, without the
        copies: the record is walked in chunks of 2^16 samples, summing per cell).

    Returns
    -------
    ForceStateMap
    """
    if min_count < 1:
        raise InputError("min_count must be at least 1")
    n = np.size(displacement)
    step = 1 << 16

    def pieces():
        for lo in range(0, n, step):
            keep = slice(None) if mask is None else mask[lo : lo + step]
            yield (
                np.asarray(displacement[lo : lo + step], float)[keep],
                np.asarray(velocity[lo : lo + step], float)[keep],
                np.asarray(transmitted[lo : lo + step], float)[keep],
            )

    if edges is None:
        ranges = [(x.min(), x.max(), v.min(), v.max()) for x, v, _ in pieces() if x.size]
        if not ranges:
            raise InputError("no samples to map")
        lows, highs = np.min(ranges, axis=0), np.max(ranges, axis=0)
        edges = grid_edges(np.array([lows[0], highs[1]]), np.array([lows[2], highs[3]]), bins)
    x_edges, v_edges = edges
    nx, nv = x_edges.size - 1, v_edges.size - 1
    size = nx * nv
    count, total, squares = np.zeros(size, np.int64), np.zeros(size), np.zeros(size)
    for x, v, force in pieces():
        index = cell_index(x, v, x_edges, v_edges)
        keep = index >= 0
        index, force = index[keep], force[keep]
        cells = None
        if size > 4 * index.size:  # a fine grid: count over the cells this chunk visits
            cells, index = np.unique(index, return_inverse=True)
        n_cells = size if cells is None else cells.size
        where = slice(None) if cells is None else cells
        count[where] += np.bincount(index, minlength=n_cells)
        total[where] += np.bincount(index, weights=force, minlength=n_cells)
        squares[where] += np.bincount(index, weights=force**2, minlength=n_cells)
    shape = (nx, nv)
    return ForceStateMap(
        x_edges,
        v_edges,
        count.reshape(shape),
        total.reshape(shape),
        squares.reshape(shape),
        min_count,
    )
