"""Refined vertices: each crossing moved along its tet edge to where the tricubic
reconstruction of the samples crosses the level (``extract(..., refine=True)``).

The reconstruction is the tensor-product Catmull-Rom interpolant: on each axis, in a
cell with a lattice point on both sides, the cubic through the four nearest samples;
in the first and last cell of an axis, where a sample is missing, the line through
the two (the kernels' cubic aux rule, SCHEMES.md, at the midpoints: the interpolant's
values at auxiliary points are the ``aux="cubic"`` values). Only positions change: a
vertex stays on its edge, between the two points whose values bracket the level, so
the mesh keeps its topology, welding and winding, and its bytes stay deterministic.
A vertex whose edge the reconstruction does not bracket (its endpoints' interpolated
values on one side, as with ``aux="linear"`` values where the two rules disagree), and
every vertex at a point at the level, stays where it is.
"""

from __future__ import annotations

import numpy as np

from mtiso.schemes import scheme_tables

# local point u = 9 p0 + 3 p1 + p2 of a cell -> its doubled coordinates
_COORDS = np.array([[u // 9, u // 3 % 3, u % 3] for u in range(27)], dtype=np.float64)


def interpolate(volume, points):
    """The reconstruction of ``volume`` (3D) at index-space ``points`` (P, 3), float64."""
    from mtiso.kernels.refine import interpolate_points

    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(points))
    interpolate_points(_readable(volume), points, out)
    return out


def edge_endpoints(edge_ids, scheme, shape):
    """Index-space endpoints (two (V, 3) arrays) of the edges named by ``edge_ids >= 0``
    (``extract_block``'s identities: owner cell and slot) of a volume of ``shape``."""
    slot_points = scheme_tables(scheme).slot_points
    n_slots = len(slot_points)
    cell, slot = np.divmod(edge_ids, n_slots)
    cell, k = np.divmod(cell, shape[2])
    i, j = np.divmod(cell, shape[1])
    origin = np.stack([i, j, k], axis=1).astype(np.float64)
    return (origin + 0.5 * _COORDS[slot_points[slot, 0]],
            origin + 0.5 * _COORDS[slot_points[slot, 1]])


def refined_positions(volume, level, edge_ids, scheme, index_vertices):
    """The vertices the reconstruction moves (see the module's docstring) and where to:
    ``(rows, positions)``, rows into ``edge_ids`` and ``index_vertices`` (an extraction's
    identities and index-space vertices, on those edges) and index-space positions
    (len(rows), 3) on their edges."""
    moved = np.array(index_vertices, dtype=np.float64, order="C")
    rows = np.flatnonzero(refine_vertices(volume, level, edge_ids, scheme, moved))
    return rows, moved[rows]


def refine_vertices(volume, level, edge_ids, scheme, vertices, affine=None):
    """Move an extraction's ``vertices`` ((V, 3) float64, C order: world coordinates
    under ``affine``, index space without) in place to the reconstruction's crossings on
    their edges (``edge_ids``, see the module's docstring); returns the mask of those
    moved. Chunks of vertices run on threads."""
    from concurrent.futures import ThreadPoolExecutor

    from numba import get_num_threads

    from mtiso.kernels.refine import edge_roots

    to_world = np.eye(4)[:3] if affine is None else np.asarray(affine, np.float64)[:3]
    to_index = np.linalg.inv(np.vstack([to_world, [0.0, 0.0, 0.0, 1.0]]))[:3]
    slot_coords = np.ascontiguousarray(_COORDS[scheme_tables(scheme).slot_points])
    edge_ids = np.ascontiguousarray(edge_ids, dtype=np.int64)
    n = len(edge_ids)
    done = np.zeros(n, dtype=bool)
    readable = _readable(volume)
    threads = get_num_threads()
    bounds = np.linspace(0, n, (4 * threads if n > 10_000 else 1) + 1).astype(int)
    with ThreadPoolExecutor(max_workers=threads) as pool:  # the kernel releases the GIL
        for job in [pool.submit(edge_roots, readable, float(level), edge_ids, slot_coords,
                                np.ascontiguousarray(to_index), np.ascontiguousarray(to_world),
                                vertices, lo, hi, done)
                    for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]:
            job.result()
    return done


def _readable(volume):
    """The volume as the kernel reads it: C or F contiguous, native byte order."""
    volume = np.asarray(volume)
    if not (volume.flags.c_contiguous or volume.flags.f_contiguous):
        volume = np.ascontiguousarray(volume)
    return volume if volume.dtype.isnative else volume.astype(volume.dtype.newbyteorder("="))
