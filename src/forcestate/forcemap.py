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
    """RMS of ``values[mask]`` (NaN when the mask is empty), in one blocked pass: no copies."""
    from forcestate.map_kernels import masked_squares

    values = _samples(values)
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    if mask.size != values.size:
        raise InputError(f"{values.size} values but a mask of {mask.size}")
    total, count = masked_squares(values, mask)
    return float(np.sqrt(total / count)) if count else float("nan")


def _even(edges: np.ndarray) -> bool:
    """Whether the edges are increasing and evenly spaced (the cell from arithmetic)."""
    n = edges.size - 1
    width = (edges[-1] - edges[0]) / n if n >= 1 else 0.0
    return bool(n >= 1 and width > 0 and np.allclose(np.diff(edges), width, rtol=1e-9, atol=0))


def _grid(displacement_edges, velocity_edges) -> tuple:
    """The edges as float arrays, each with its evenness (the arguments of the kernels)."""
    x_edges = np.ascontiguousarray(displacement_edges, dtype=float)
    v_edges = np.ascontiguousarray(velocity_edges, dtype=float)
    return x_edges, _even(x_edges), v_edges, _even(v_edges)


def _samples(values) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=float).reshape(-1)


def cell_index(displacement, velocity, displacement_edges, velocity_edges) -> np.ndarray:
    """Flat cell index of each sample, -1 outside the grid, shape (n_samples,).

    Sample k is in cell ix * n_v + iv with ix = ``searchsorted(displacement_edges, x_k,
    side="right") - 1`` (likewise iv): on evenly spaced edges found from arithmetic and
    corrected by one where rounding put it beside an edge (blocked numpy passes,
    :mod:`forcestate.map_kernels`), so a value on an edge lands where the search puts it.
    """
    from forcestate.map_kernels import cells

    x, v = _samples(displacement), _samples(velocity)
    out = np.empty(x.size, dtype=np.int64)
    cells(x, v, *_grid(displacement_edges, velocity_edges), out)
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
        copies: one pass for the range, one blocked pass for the cell sums).

    Returns
    -------
    ForceStateMap
    """
    from forcestate.map_kernels import cell_sums, masked_range

    if min_count < 1:
        raise InputError("min_count must be at least 1")
    x, v, force = _samples(displacement), _samples(velocity), _samples(transmitted)
    keep = np.zeros(0, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).reshape(-1)
    sizes = {x.size, v.size, force.size} | ({keep.size} if mask is not None else set())
    if len(sizes) != 1:
        raise InputError(
            f"displacement, velocity, force (and mask) differ in length: {sorted(sizes)}"
        )
    if edges is None:
        lo_x, hi_x, lo_v, hi_v, count = masked_range(x, v, keep)
        if not count:
            raise InputError("no samples to map")
        edges = grid_edges(np.array([lo_x, hi_x]), np.array([lo_v, hi_v]), bins)
    x_edges, v_edges = edges
    nx, nv = np.size(x_edges) - 1, np.size(v_edges) - 1
    size = nx * nv
    count, total, squares = np.zeros(size, np.int64), np.zeros(size), np.zeros(size)
    cell_sums(x, v, force, keep, *_grid(x_edges, v_edges), count, total, squares)
    shape = (nx, nv)
    return ForceStateMap(
        x_edges,
        v_edges,
        count.reshape(shape),
        total.reshape(shape),
        squares.reshape(shape),
        min_count,
    )
