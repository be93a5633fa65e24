"""Generic marching-tetrahedra kernels driven by a scheme's tables.

Two passes over layers of cells along axis 0 (as in VTK's flying edges):

1. ``count``: per layer, the cut edges it owns, the triangles its cells emit and
   its active cells. Prefix sums give every layer a fixed place in the output.
2. ``emit``: chunks of layers in parallel. A chunk keeps the vertex ids of two
   owner layers; each layer's cut edges are numbered in (j, k, slot) order, so ids
   (and bytes) do not depend on the number of threads.

Kernels assume validated input: a 3D array of a numeric dtype, any layout, and a
cell range ``lo <= cells < hi`` inside it (owner cells run to ``hi`` inclusive; the
ones at ``hi`` only own edges on the range's upper faces).
"""

import numpy as np
from numba import njit, prange

from mtiso.kernels.values import CUBIC, point_value


@njit(cache=True)
def _cubic_may_cross(vol, i, j, k, e0, e1, e2, level, inside):
    """Could a cubic value in this cell fall on the other side of ``level``?

    Each Catmull-Rom pass maps taps in ``[lo, hi]`` into ``[lo - w/8, hi + w/8]``
    (``w = hi - lo``); three passes widen by less than ``w/2`` on either side.
    """
    n0, n1, n2 = vol.shape
    a0, b0 = (max(i - 1, 0), min(i + 2, n0 - 1)) if e0 else (i, i)
    a1, b1 = (max(j - 1, 0), min(j + 2, n1 - 1)) if e1 else (j, j)
    a2, b2 = (max(k - 1, 0), min(k + 2, n2 - 1)) if e2 else (k, k)
    lo = np.inf
    hi = -np.inf
    for x in range(a0, b0 + 1):
        for y in range(a1, b1 + 1):
            for z in range(a2, b2 + 1):
                v = float(vol[x, y, z])
                if v != v:
                    return True  # NaN taps make NaN (outside) values
                lo = min(lo, v)
                hi = max(hi, v)
    margin = 0.5 * (hi - lo) + 1e-12 * (abs(lo) + abs(hi))
    if inside:
        return lo - margin < level
    return hi + margin >= level


@njit(cache=True)
def _cell_active(vol, i, j, k, e0, e1, e2, level, aux):
    """Whether owner cell (i, j, k) may hold cut edges; ``e*`` = 0 on a virtual axis."""
    n_in = 0
    n = 0
    for x in range(e0 + 1):
        for y in range(e1 + 1):
            for z in range(e2 + 1):
                n += 1
                if vol[i + x, j + y, k + z] >= level:
                    n_in += 1
    if 0 < n_in < n:
        return True
    if aux == CUBIC:
        return _cubic_may_cross(vol, i, j, k, e0, e1, e2, level, n_in > 0)
    return False


@njit(cache=True)
def _fill_values(vol, i, j, k, e0, e1, e2, aux, used, vals):
    for u in used:
        p0 = u // 9
        p1 = (u // 3) % 3
        p2 = u % 3
        if p0 > 2 * e0 or p1 > 2 * e1 or p2 > 2 * e2:
            continue
        vals[u] = point_value(vol, 2 * i + p0, 2 * j + p1, 2 * k + p2, aux)


@njit(inline="always")
def _crossing(fa, fb, level):
    """Parameter from the inside endpoint a (fa >= level > fb, or fb NaN) towards b."""
    t = (level - fa) / (fb - fa)
    if not (t >= 0.0 and t <= 1.0):  # NaN or infinite values: cut at the midpoint
        t = 0.5
    return t


@njit(inline="always")
def _edge_point(u, v, fu, fv, level, out, base0, base1, base2):
    """Crossing on the edge between local points u and v, doubled coordinates + base."""
    if fu >= level:
        a, b, t = u, v, _crossing(fu, fv, level)
    else:
        a, b, t = v, u, _crossing(fv, fu, level)
    a0, a1, a2 = a // 9, (a // 3) % 3, a % 3
    b0, b1, b2 = b // 9, (b // 3) % 3, b % 3
    out[0] = (base0 + a0) + t * (b0 - a0)
    out[1] = (base1 + a1) + t * (b1 - a1)
    out[2] = (base2 + a2) + t * (b2 - a2)


@njit(cache=True)
def _count_layer(vol, level, aux, i, lo, hi, slot_points, slot_zero, slot_valid,
                 tet_points, used, tri_count, vals):
    n_vert = 0
    n_face = 0
    n_active = 0
    e0 = 1 if i < hi[0] else 0
    for j in range(lo[1], hi[1] + 1):
        e1 = 1 if j < hi[1] else 0
        for k in range(lo[2], hi[2] + 1):
            e2 = 1 if k < hi[2] else 0
            if not _cell_active(vol, i, j, k, e0, e1, e2, level, aux):
                continue
            n_active += 1
            _fill_values(vol, i, j, k, e0, e1, e2, aux, used, vals)
            parity = (i + j + k) & 1
            virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
            for s in range(slot_points.shape[0]):
                if slot_valid[parity, s] and (virtual & ~slot_zero[s]) == 0:
                    if (vals[slot_points[s, 0]] >= level) != (vals[slot_points[s, 1]] >= level):
                        n_vert += 1
            if virtual == 0:
                for t in range(tet_points.shape[1]):
                    mask = 0
                    for c in range(4):
                        if vals[tet_points[parity, t, c]] >= level:
                            mask |= 1 << c
                    n_face += tri_count[mask]
    return n_vert, n_face, n_active


@njit(parallel=True, cache=True)
def count(vol, level, aux, lo, hi, slot_points, slot_zero, slot_valid, tet_points, used, tri_count):
    """Per owner layer ``lo[0]..hi[0]``: (cut owned edges, triangles, active owner cells)."""
    n_layers = hi[0] - lo[0] + 1
    out = np.zeros((n_layers, 3), dtype=np.int64)
    for layer in prange(n_layers):
        vals = np.empty(27)
        nv, nf, na = _count_layer(vol, level, aux, lo[0] + layer, lo, hi, slot_points, slot_zero,
                                  slot_valid, tet_points, used, tri_count, vals)
        out[layer, 0] = nv
        out[layer, 1] = nf
        out[layer, 2] = na
    return out


@njit(cache=True)
def _vertex_layer(vol, level, aux, i, lo, hi, slot_points, slot_zero, slot_valid, used,
                  cell_map, cell_ids, first_id, write, vertices, edge_ids, affine, vals, point):
    """Number the cut edges owned by layer i; write their vertices if ``write``."""
    n0, n1, n2 = vol.shape
    n_slots = slot_points.shape[0]
    local = 0
    active = 0
    e0 = 1 if i < hi[0] else 0
    for j in range(lo[1], hi[1] + 1):
        e1 = 1 if j < hi[1] else 0
        for k in range(lo[2], hi[2] + 1):
            e2 = 1 if k < hi[2] else 0
            if not _cell_active(vol, i, j, k, e0, e1, e2, level, aux):
                cell_map[j - lo[1], k - lo[2]] = -1
                continue
            cell_map[j - lo[1], k - lo[2]] = active
            _fill_values(vol, i, j, k, e0, e1, e2, aux, used, vals)
            parity = (i + j + k) & 1
            virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
            for s in range(n_slots):
                if not (slot_valid[parity, s] and (virtual & ~slot_zero[s]) == 0):
                    continue
                u = slot_points[s, 0]
                v = slot_points[s, 1]
                if (vals[u] >= level) == (vals[v] >= level):
                    continue
                cell_ids[active, s] = local
                if write:
                    vid = first_id + local
                    _edge_point(u, v, vals[u], vals[v], level, point, 2 * i, 2 * j, 2 * k)
                    for r in range(3):
                        vertices[vid, r] = (affine[r, 0] * point[0] + affine[r, 1] * point[1]
                                            + affine[r, 2] * point[2]) * 0.5 + affine[r, 3]
                    edge_ids[vid] = ((i * n1 + j) * n2 + k) * n_slots + s
                local += 1
            active += 1


@njit(inline="always")
def _dist2(p, q, metric):
    d0 = p[0] - q[0]
    d1 = p[1] - q[1]
    d2 = p[2] - q[2]
    return (metric[0, 0] * d0 * d0 + metric[1, 1] * d1 * d1 + metric[2, 2] * d2 * d2
            + 2.0 * (metric[0, 1] * d0 * d1 + metric[0, 2] * d0 * d2 + metric[1, 2] * d1 * d2))


@njit(cache=True)
def _cell_layer(vol, level, aux, i, lo, hi, tet_points, tet_cell_edge, edge_points, edge_owner,
                edge_slot, used, kind, case_edges, maps, ids, first_ids, first_face, faces,
                metric, flip, vals, quad):
    """Emit the triangles of cell layer i; ``maps/ids[0]`` hold layer i, ``[1]`` layer i+1."""
    f = first_face
    ring = np.empty(4, dtype=np.int64)
    for j in range(lo[1], hi[1]):
        for k in range(lo[2], hi[2]):
            if maps[0][j - lo[1], k - lo[2]] < 0:
                continue
            _fill_values(vol, i, j, k, 1, 1, 1, aux, used, vals)
            parity = (i + j + k) & 1
            for t in range(tet_points.shape[1]):
                mask = 0
                for c in range(4):
                    if vals[tet_points[parity, t, c]] >= level:
                        mask |= 1 << c
                if kind[mask] == 0:
                    continue
                n_ring = kind[mask] + 2
                for q in range(n_ring):
                    edge = tet_cell_edge[parity, t, case_edges[mask, q]]
                    owner = edge_owner[parity, edge]
                    dx = owner >> 2
                    row = maps[dx][j - lo[1] + (owner >> 1 & 1), k - lo[2] + (owner & 1)]
                    ring[q] = first_ids[dx] + ids[dx][row, edge_slot[parity, edge]]
                    if n_ring == 4:
                        u = edge_points[parity, edge, 0]
                        v = edge_points[parity, edge, 1]
                        _edge_point(u, v, vals[u], vals[v], level, quad[q], 0, 0, 0)
                if n_ring == 3:
                    faces[f, 0] = ring[0]
                    faces[f, 1 + flip] = ring[1]
                    faces[f, 2 - flip] = ring[2]
                    f += 1
                    continue
                # split the planar quad along its shorter diagonal (in world metric)
                if _dist2(quad[0], quad[2], metric) <= _dist2(quad[1], quad[3], metric):
                    a0, a1, a2, b0, b1, b2 = 0, 1, 2, 0, 2, 3
                else:
                    a0, a1, a2, b0, b1, b2 = 0, 1, 3, 1, 2, 3
                faces[f, 0] = ring[a0]
                faces[f, 1 + flip] = ring[a1]
                faces[f, 2 - flip] = ring[a2]
                faces[f + 1, 0] = ring[b0]
                faces[f + 1, 1 + flip] = ring[b1]
                faces[f + 1, 2 - flip] = ring[b2]
                f += 2


@njit(parallel=True, cache=True)
def emit(vol, level, aux, lo, hi, slot_points, slot_zero, slot_valid, tet_points, tet_cell_edge,
         edge_points, edge_owner, edge_slot, used, kind, case_edges, first_vertex, first_face,
         max_active, chunk_starts, vertices, edge_ids, faces, affine, metric, flip):
    """Write vertices, their edge ids and faces at the places ``count`` assigned."""
    n1 = hi[1] - lo[1] + 1
    n2 = hi[2] - lo[2] + 1
    n_slots = slot_points.shape[0]
    for c in prange(chunk_starts.shape[0] - 1):
        start = chunk_starts[c]
        stop = chunk_starts[c + 1]
        cell_maps = np.empty((2, n1, n2), dtype=np.int32)
        cell_ids = np.empty((2, max(max_active, 1), n_slots), dtype=np.int32)
        vals = np.empty(27)
        point = np.empty(3)
        quad = np.empty((4, 3))
        _vertex_layer(vol, level, aux, start, lo, hi, slot_points, slot_zero, slot_valid, used,
                      cell_maps[start & 1], cell_ids[start & 1], first_vertex[start - lo[0]], True,
                      vertices, edge_ids, affine, vals, point)
        for i in range(start, stop):
            nxt = i + 1
            _vertex_layer(vol, level, aux, nxt, lo, hi, slot_points, slot_zero, slot_valid, used,
                          cell_maps[nxt & 1], cell_ids[nxt & 1], first_vertex[nxt - lo[0]],
                          nxt < stop or nxt == hi[0], vertices, edge_ids, affine, vals, point)
            maps = (cell_maps[i & 1], cell_maps[nxt & 1])
            ids = (cell_ids[i & 1], cell_ids[nxt & 1])
            first_ids = (first_vertex[i - lo[0]], first_vertex[nxt - lo[0]])
            _cell_layer(vol, level, aux, i, lo, hi, tet_points, tet_cell_edge, edge_points,
                        edge_owner, edge_slot, used, kind, case_edges, maps, ids, first_ids,
                        first_face[i - lo[0]], faces, metric, flip, vals, quad)
