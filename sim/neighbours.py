"""Neighbour search: cell grids, Verlet pair lists with a skin, reordering.

Bed particles
-------------
At a rebuild the particles are binned in a cell grid over their bounding box,
with cells at least ``2 r_max + skin`` wide (so any size ratio is correct), and
**reordered by cell** (a stable counting sort) for memory locality. The half
Verlet list holds every pair ``i < j`` (new order) with
``|x_i - x_j| < r_i + r_j + skin``, as a CSR by ``i`` with ``j`` ascending in
each row, plus its transpose (for each ``j``, the pair indices with ``i``
ascending). Both are built in O(N) and deterministically (two passes, count
then fill, parallel over particles).

Wall particles
--------------
A rough wall's particles never enter the bed list. A cell grid over them is
built once in the rotating frame; at each rebuild every bed particle close
enough to the wall (triangle inequality on distances from the origin) queries
the 27 cells around its rotating-frame position. The result is a CSR by bed
particle with wall indices ascending.

Tangential history is carried across rebuilds by matching pair keys in the old
and new lists (binary search in the sorted rows). A bed pair's history is the
displacement of its lower-index particle relative to the other, so it is negated
when the re-sort swaps the two; a (bed, wall) pair keeps its order (wall
indices never change after the wall grid is built).
"""

from __future__ import annotations

import numpy as np

from . import _kernels_threading  # noqa: F401  (must precede the first parallel launch)
from numba import njit, prange

__all__ = ["CellGrid", "cell_grid", "sort_by_cell", "build_pairs", "transpose_pairs",
           "carry_pair_history", "carry_wall_history", "WallGrid", "build_wall_grid",
           "build_wall_pairs", "brute_force_pairs"]

#: Upper bound on cells per particle of a bed grid (the grid grows coarser beyond it).
MAX_CELLS_PER_PARTICLE = 4


class CellGrid:
    """A uniform cell grid: origin [m], cell width [m] per axis and cell counts."""

    def __init__(self, origin_m, width_m, shape):
        self.origin_m = np.asarray(origin_m, dtype=np.float64)
        self.width_m = np.asarray(width_m, dtype=np.float64)
        self.shape = np.asarray(shape, dtype=np.int64)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape))


def cell_grid(lo_m, hi_m, min_width_m, max_cells):
    """A grid over the box ``[lo, hi]`` with cells at least ``min_width_m`` wide.

    Parameters
    ----------
    lo_m, hi_m : array_like of shape (3,)
        Corners of the box [m].
    min_width_m : float
        Smallest allowed cell width [m] (the largest interaction cutoff).
    max_cells : int
        The grid is coarsened until it has at most this many cells.
    """
    lo = np.asarray(lo_m, dtype=np.float64)
    hi = np.asarray(hi_m, dtype=np.float64)
    extent = np.maximum(hi - lo, 0.0)
    width = float(min_width_m)
    while True:
        shape = np.maximum(1, np.floor(extent / width)).astype(np.int64)
        if np.prod(shape.astype(np.float64)) <= max(max_cells, 1):
            break
        width *= 1.26
    cell_w = np.where(shape > 1, extent / shape, np.maximum(extent, width))
    cell_w = np.maximum(cell_w, min_width_m)
    return CellGrid(lo, cell_w, shape)


@njit(cache=True)
def _cell_of(x, y, z, ox, oy, oz, wx, wy, wz, nx, ny, nz):
    cx = int((x - ox) / wx)
    cy = int((y - oy) / wy)
    cz = int((z - oz) / wz)
    cx = min(max(cx, 0), nx - 1)
    cy = min(max(cy, 0), ny - 1)
    cz = min(max(cz, 0), nz - 1)
    return (cx * ny + cy) * nz + cz


@njit(cache=True)
def _cell_indices(pos, origin, width, shape, out):
    nx, ny, nz = shape[0], shape[1], shape[2]
    for i in range(pos.shape[0]):
        out[i] = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], origin[0], origin[1], origin[2],
                          width[0], width[1], width[2], nx, ny, nz)


@njit(cache=True)
def _counting_sort(cells, n_cells, order, cell_start):
    cell_start[:] = 0
    for i in range(cells.shape[0]):
        cell_start[cells[i] + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    for i in range(cells.shape[0]):
        c = cells[i]
        order[fill[c]] = i
        fill[c] += 1


def sort_by_cell(pos_m, grid):
    """Stable order of particles by cell index, and each cell's start in that order.

    Returns
    -------
    order : ndarray of shape (N,), int64
        ``order[k]`` is the index of the particle that goes to place ``k``.
    cell_start : ndarray of shape (n_cells + 1,), int64
        Particles of cell ``c`` are ``order[cell_start[c]:cell_start[c + 1]]``.
    """
    n = pos_m.shape[0]
    cells = np.empty(n, dtype=np.int64)
    _cell_indices(pos_m, grid.origin_m, grid.width_m, grid.shape, cells)
    order = np.empty(n, dtype=np.int64)
    cell_start = np.empty(grid.n_cells + 1, dtype=np.int64)
    _counting_sort(cells, grid.n_cells, order, cell_start)
    return order, cell_start


@njit(cache=True, parallel=True)
def _pairs_pass(pos, rad, skin, origin, width, shape, cell_start, counts, row_ptr, pair_j, fill):
    """Count (fill=False) or write (fill=True) the pairs i<j of each row.

    Particles must already be sorted by cell, so that cell ``c`` holds
    particles ``cell_start[c]:cell_start[c+1]``; visiting the neighbour cells
    in increasing linear index then yields ``j`` ascending.
    """
    n = pos.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    for i in prange(n):
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ri = rad[i]
        c = _cell_of(xi, yi, zi, origin[0], origin[1], origin[2], width[0], width[1], width[2],
                     nx, ny, nz)
        cz = c % nz
        cy = (c // nz) % ny
        cx = c // (ny * nz)
        k = 0
        if fill:
            k = row_ptr[i]
        for ax in range(max(cx - 1, 0), min(cx + 2, nx)):
            for ay in range(max(cy - 1, 0), min(cy + 2, ny)):
                for az in range(max(cz - 1, 0), min(cz + 2, nz)):
                    cc = (ax * ny + ay) * nz + az
                    start = max(cell_start[cc], i + 1)
                    for j in range(start, cell_start[cc + 1]):
                        dx = xi - pos[j, 0]
                        dy = yi - pos[j, 1]
                        dz = zi - pos[j, 2]
                        cut = ri + rad[j] + skin
                        if dx * dx + dy * dy + dz * dz < cut * cut:
                            if fill:
                                pair_j[k] = j
                            k += 1
        if not fill:
            counts[i] = k


def build_pairs(pos_m, radii_m, skin_m, grid, cell_start):
    """Half Verlet list of particles already sorted by cell.

    Parameters
    ----------
    pos_m : ndarray of shape (N, 3)
        Positions [m], sorted by cell of ``grid``.
    radii_m : ndarray of shape (N,)
        Radii [m].
    skin_m : float
        Verlet skin [m]: pairs closer than ``r_i + r_j + skin`` are listed.
    grid, cell_start
        The grid and the cell starts of :func:`sort_by_cell` (after reordering).

    Returns
    -------
    row_ptr : ndarray of shape (N + 1,), int64
    pair_j : ndarray of shape (P,), int32
        The pairs of row ``i`` are ``pair_j[row_ptr[i]:row_ptr[i + 1]]``, all ``> i``, ascending.
    """
    n = pos_m.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    row_ptr = np.zeros(n + 1, dtype=np.int64)
    dummy = np.empty(0, dtype=np.int32)
    _pairs_pass(pos_m, radii_m, skin_m, grid.origin_m, grid.width_m, grid.shape, cell_start,
                counts, row_ptr, dummy, False)
    np.cumsum(counts, out=row_ptr[1:])
    pair_j = np.empty(int(row_ptr[-1]), dtype=np.int32)
    _pairs_pass(pos_m, radii_m, skin_m, grid.origin_m, grid.width_m, grid.shape, cell_start,
                counts, row_ptr, pair_j, True)
    return row_ptr, pair_j


@njit(cache=True)
def _transpose(n, row_ptr, pair_j, col_ptr, col_pair):
    col_ptr[:] = 0
    for p in range(pair_j.shape[0]):
        col_ptr[pair_j[p] + 1] += 1
    for j in range(n):
        col_ptr[j + 1] += col_ptr[j]
    fill = col_ptr[:-1].copy()
    for i in range(n):
        for p in range(row_ptr[i], row_ptr[i + 1]):
            j = pair_j[p]
            col_pair[fill[j]] = p
            fill[j] += 1


def transpose_pairs(n, row_ptr, pair_j):
    """For each particle ``j``, the indices of the pairs ``(i, j)``, ``i`` ascending.

    Returns
    -------
    col_ptr : ndarray of shape (N + 1,), int64
    col_pair : ndarray of shape (P,), int64
    """
    col_ptr = np.empty(n + 1, dtype=np.int64)
    col_pair = np.empty(pair_j.shape[0], dtype=np.int64)
    _transpose(n, row_ptr, pair_j, col_ptr, col_pair)
    return col_ptr, col_pair


@njit(cache=True)
def _find_in_row(keys, lo, hi, key):
    """Index of ``key`` in the ascending ``keys[lo:hi]``, or -1."""
    while lo < hi:
        mid = (lo + hi) // 2
        k = keys[mid]
        if k < key:
            lo = mid + 1
        elif k > key:
            hi = mid
        else:
            return mid
    return -1


@njit(cache=True, parallel=True)
def carry_pair_history(old_row_ptr, old_pair_j, old_hist, new_index, new_row_ptr, new_pair_j,
                       new_hist):
    """Copy the tangential history of each old pair to the same pair in the new list.

    Parameters
    ----------
    old_row_ptr, old_pair_j, old_hist : ndarrays
        The old CSR and its history of shape (P_old, 3) [m].
    new_index : ndarray of shape (N,), int64
        New index of each particle by its old index.
    new_row_ptr, new_pair_j : ndarrays
        The new CSR.
    new_hist : ndarray of shape (P_new, 3)
        Zeroed on entry; receives the history of the pairs present in both lists.
        Each old pair maps to a distinct new slot, so the parallel writes never collide.

    Notes
    -----
    The history of pair ``(i, j)``, ``i < j``, is the tangential displacement of
    ``i``'s contact point relative to ``j``'s (the force kernel integrates
    ``v_i - v_j``; the force on ``i`` is ``-k_s zeta``). When the new indices
    swap the order, the pair is stored as ``(j, i)`` and its displacement is
    ``-zeta`` (as LAMMPS's ``fix neigh/history`` does).
    """
    n = old_row_ptr.shape[0] - 1
    for i in prange(n):
        for p in range(old_row_ptr[i], old_row_ptr[i + 1]):
            hx, hy, hz = old_hist[p, 0], old_hist[p, 1], old_hist[p, 2]
            if hx == 0.0 and hy == 0.0 and hz == 0.0:
                continue
            a = new_index[i]
            b = new_index[old_pair_j[p]]
            if a > b:
                a, b = b, a
                hx, hy, hz = -hx, -hy, -hz
            q = _find_in_row(new_pair_j, new_row_ptr[a], new_row_ptr[a + 1], b)
            if q >= 0:
                new_hist[q, 0] = hx
                new_hist[q, 1] = hy
                new_hist[q, 2] = hz


@njit(cache=True, parallel=True)
def carry_wall_history(old_row_ptr, old_wall, old_hist, new_index, new_row_ptr, new_wall,
                       new_hist):
    """Like :func:`carry_pair_history` for (bed particle, wall particle) pairs."""
    n = old_row_ptr.shape[0] - 1
    for i in prange(n):
        a = new_index[i]
        for p in range(old_row_ptr[i], old_row_ptr[i + 1]):
            hx, hy, hz = old_hist[p, 0], old_hist[p, 1], old_hist[p, 2]
            if hx == 0.0 and hy == 0.0 and hz == 0.0:
                continue
            q = _find_in_row(new_wall, new_row_ptr[a], new_row_ptr[a + 1], old_wall[p])
            if q >= 0:
                new_hist[q, 0] = hx
                new_hist[q, 1] = hy
                new_hist[q, 2] = hz


class WallGrid:
    """Cell grid over the fixed particles of rough walls, in the rotating frame.

    Attributes
    ----------
    centres_m : ndarray of shape (M, 3)
        Wall-particle centres sorted by cell [m] (rotating frame).
    radii_m : ndarray of shape (M,)
    grid : CellGrid
    cell_start : ndarray of shape (n_cells + 1,), int64
    min_centre_distance_m : float
        Smallest distance of a wall centre from the origin [m]; a bed particle
        with ``|x| < min_centre_distance_m - cutoff`` cannot touch the wall.
    cutoff_m : float
        Largest centre distance the grid answers for [m] (cell width).
    """

    def __init__(self, centres_m, radii_m, grid, cell_start, cutoff_m):
        self.centres_m = centres_m
        self.radii_m = radii_m
        self.grid = grid
        self.cell_start = cell_start
        self.cutoff_m = float(cutoff_m)
        self.min_centre_distance_m = float(np.sqrt(np.min(np.einsum("ij,ij->i", centres_m,
                                                                    centres_m))))


def build_wall_grid(centres_m, radii_m, cutoff_m, max_cells=8_000_000):
    """Sort wall particles into a grid whose cells are at least ``cutoff_m`` wide.

    Parameters
    ----------
    centres_m : ndarray of shape (M, 3)
        Centres in the rotating frame [m].
    radii_m : ndarray of shape (M,)
        Radii [m].
    cutoff_m : float
        ``r_bed_max + r_wall_max + skin`` [m]: the largest centre distance of a
        listed (bed, wall) pair.
    """
    lo = centres_m.min(axis=0) - 1e-9
    hi = centres_m.max(axis=0) + 1e-9
    grid = cell_grid(lo, hi, cutoff_m, max_cells)
    order, cell_start = sort_by_cell(centres_m, grid)
    return WallGrid(np.ascontiguousarray(centres_m[order]), np.ascontiguousarray(radii_m[order]),
                    grid, cell_start, cutoff_m)


@njit(cache=True, parallel=True)
def _wall_pairs_pass(pos, rad, skin, cos_t, sin_t, r_skip, wpos, wrad, origin, width, shape,
                     cell_start, counts, row_ptr, wall_idx, fill):
    n = pos.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    for i in prange(n):
        # rotating-frame position: rotate by -omega t about x
        xi = pos[i, 0]
        yi = cos_t * pos[i, 1] + sin_t * pos[i, 2]
        zi = -sin_t * pos[i, 1] + cos_t * pos[i, 2]
        k = 0
        if fill:
            k = row_ptr[i]
        if xi * xi + yi * yi + zi * zi >= r_skip * r_skip:
            ri = rad[i]
            fx = (xi - origin[0]) / width[0]
            fy = (yi - origin[1]) / width[1]
            fz = (zi - origin[2]) / width[2]
            if fx > -2.0 and fy > -2.0 and fz > -2.0 and fx < nx + 1.0 and fy < ny + 1.0 \
                    and fz < nz + 1.0:
                cx = int(np.floor(fx))
                cy = int(np.floor(fy))
                cz = int(np.floor(fz))
                for ax in range(max(cx - 1, 0), min(cx + 2, nx)):
                    for ay in range(max(cy - 1, 0), min(cy + 2, ny)):
                        for az in range(max(cz - 1, 0), min(cz + 2, nz)):
                            cc = (ax * ny + ay) * nz + az
                            for w in range(cell_start[cc], cell_start[cc + 1]):
                                dx = xi - wpos[w, 0]
                                dy = yi - wpos[w, 1]
                                dz = zi - wpos[w, 2]
                                cut = ri + wrad[w] + skin
                                if dx * dx + dy * dy + dz * dz < cut * cut:
                                    if fill:
                                        wall_idx[k] = w
                                    k += 1
        if not fill:
            counts[i] = k


def build_wall_pairs(pos_m, radii_m, skin_m, angle_rad, wall_grid):
    """List the (bed particle, wall particle) pairs closer than ``r_i + r_w + skin``.

    Parameters
    ----------
    pos_m : ndarray of shape (N, 3)
        Bed positions [m] in the tumbler (lab) frame at the current time.
    radii_m : ndarray of shape (N,)
    skin_m : float
    angle_rad : float
        Current wall angle ``omega t`` [rad].
    wall_grid : WallGrid

    Returns
    -------
    row_ptr : ndarray of shape (N + 1,), int64
    wall_idx : ndarray of shape (Q,), int32
        Wall particles (indices into ``wall_grid.centres_m``) of bed particle
        ``i``: ``wall_idx[row_ptr[i]:row_ptr[i + 1]]``, ascending.
    """
    n = pos_m.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    row_ptr = np.zeros(n + 1, dtype=np.int64)
    r_skip = max(wall_grid.min_centre_distance_m - wall_grid.cutoff_m, 0.0)
    g = wall_grid.grid
    args = (pos_m, radii_m, skin_m, np.cos(angle_rad), np.sin(angle_rad), r_skip,
            wall_grid.centres_m, wall_grid.radii_m, g.origin_m, g.width_m, g.shape,
            wall_grid.cell_start, counts, row_ptr)
    _wall_pairs_pass(*args, np.empty(0, dtype=np.int32), False)
    np.cumsum(counts, out=row_ptr[1:])
    wall_idx = np.empty(int(row_ptr[-1]), dtype=np.int32)
    _wall_pairs_pass(*args, wall_idx, True)
    return row_ptr, wall_idx


def brute_force_pairs(pos_m, radii_m, skin_m):
    """Reference O(N^2) list of pairs ``(i, j)``, ``i < j``, closer than ``r_i + r_j + skin``.

    Returns
    -------
    ndarray of shape (P, 2), int64, sorted lexicographically.
    """
    d = np.linalg.norm(pos_m[:, None, :] - pos_m[None, :, :], axis=-1)
    cut = radii_m[:, None] + radii_m[None, :] + skin_m
    i, j = np.nonzero(np.triu(d < cut, k=1))
    return np.stack([i, j], axis=1)
