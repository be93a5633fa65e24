"""Tables derived from a scheme's tetrahedra: what the generic kernels run on.

Edge ownership: a tet edge may be shared by up to 4 cells. Its *owner* is the cell
of highest index that contains it: shift the edge's local coordinates down by 2 (and
the cell up by 1) along every axis where both endpoints lie on the cell's upper face.
An owned edge ("slot") therefore never has both endpoints at coordinate 2 along an
axis. Every cut edge gets exactly one vertex, made by its owner, and every cell that
uses the edge finds it as (owner offset, slot): the mesh is welded by construction.

Points are owned the same way: a cell owns the points of local coordinates in
``{0, 1}^3`` (its "point slots"). A point whose value equals the level is a vertex of
its own, made by its owner, and every cut edge whose crossing lies on it (SCHEMES.md,
"Ties") uses that vertex instead of one of its own.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np

# tet-local edges, by vertex pairs
TET_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_REFERENCE_TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)


def point_index(p) -> int:
    """Index 0..26 of a local doubled-lattice point ``p`` in ``{0,1,2}^3``."""
    return int(p[0]) * 9 + int(p[1]) * 3 + int(p[2])


def _orient(tet):
    """The tet with two corners swapped if needed so that its determinant is positive."""
    p = np.asarray(tet, dtype=np.int64)
    det = np.linalg.det((p[1:] - p[0]).astype(float))
    if abs(det) < 1e-9:
        raise ValueError(f"degenerate tetrahedron {tet}")
    return p if det > 0 else p[[1, 0, 2, 3]]


def _owner(a, b):
    """(owner offset, local endpoints in the owner) of the edge (a, b)."""
    offset = [0, 0, 0]
    a, b = list(a), list(b)
    for axis in range(3):
        if a[axis] == 2 and b[axis] == 2:
            offset[axis] = 1
            a[axis] = b[axis] = 0
    return tuple(offset), tuple(sorted((tuple(a), tuple(b))))


def marching_table():
    """Per inside-mask (bit v set = tet vertex v inside) of a positively oriented tet.

    Returns ``kind`` (16,) with 0 none, 1 triangle, 2 quad, and ``edges`` (16, 4) of
    tet-local edge numbers in counter-clockwise order seen from outside.
    """
    kind = np.zeros(16, dtype=np.int64)
    edges = np.full((16, 4), -1, dtype=np.int64)
    edge_number = {frozenset(e): n for n, e in enumerate(TET_EDGES)}
    for mask in range(1, 15):
        inside = [v for v in range(4) if mask >> v & 1]
        outside = [v for v in range(4) if not mask >> v & 1]
        if len(inside) == 2:
            (a, b), (c, d) = inside, outside
            ring = [(a, c), (a, d), (b, d), (b, c)]
        else:
            lone = inside[0] if len(inside) == 1 else outside[0]
            ring = [(lone, o) for o in range(4) if o != lone]
        pts = np.array([_REFERENCE_TET[list(e)].mean(axis=0) for e in ring])
        normal = np.cross(pts[1] - pts[0], pts[2] - pts[0])
        towards_outside = _REFERENCE_TET[outside].mean(axis=0) - _REFERENCE_TET[inside].mean(axis=0)
        if normal @ towards_outside < 0:
            ring = ring[::-1]
        kind[mask] = 1 if len(ring) == 3 else 2
        edges[mask, : len(ring)] = [edge_number[frozenset(e)] for e in ring]
    return kind, edges


class SchemeTables(NamedTuple):
    """Integer tables of one scheme, indexed by cell parity first where it matters: the
    one object the kernels take (numba types a NamedTuple of arrays field by field, so
    ``tables.slot_points`` in a kernel costs what a separate argument did, and a table
    cannot be passed in another's place). All int64, C-contiguous.

    tets : (2, T, 4, 3) local tet corners, positively oriented
    tet_points : (2, T, 4) local point index (0..26) of each tet corner
    tet_cell_edge : (2, T, 6) cell-edge number of each tet edge
    edge_points : (2, E, 2) local point indices of each cell edge (sorted)
    edge_owner : (2, E) owner offset as a 3-bit number (dx << 2 | dy << 1 | dz)
    edge_slot : (2, E) slot of the edge in its owner
    slot_points : (S, 2) local point indices of each slot in its owner (sorted)
    slot_zero_axes : (S,) 3-bit mask of axes where both endpoints have coordinate 0
    slot_valid : (2, S) 1 where a cell of that parity owns the slot
    used_points : (P,) local point indices the scheme reads (sorted)
    ring_edges : (2, T, 16, 4) for tet t and inside-mask m, the cell edges of the
        marching table's triangle or quad, counter-clockwise from outside (-1 unused)
    kind : (16,) the marching table's triangles per inside-mask of a tet: 0, 1 or 2
    owned_points : (Q,) local point index of each point slot the scheme uses, by slot
        number ``4x + 2y + z`` for the owned point ``(x, y, z)`` in ``{0, 1}^3``
    owned_point_slot : (Q,) that slot number (0..7); its bits are the axes along which
        the point is not on the cell's lower face (a virtual cell owns it iff none of
        its virtual axes is among them)
    tie_triangles : (4096,) triangles a tet emits once crossings that lie on a point at
        the level are merged into that point (degenerate ones dropped), indexed by
        ``inside | at_level << 4 | nan << 8`` (4-bit masks over the tet's corners)

    For schemes that read only the cell corners, per parity and corner case (bit
    x + 2y + 4z set where corner (x, y, z) is inside), and virtual-axes mask where it
    matters; these have a leading axis of length 0 for the other schemes:

    corner_counts : (2, 8, 256, 2) the cut slots the cell owns and the triangles it
        emits (none on a virtual cell)
    corner_slots : (2, 8, 256) bit s set where the cell owns slot s and it is cut
    corner_pieces : (2, 256, T, 4) the ``ring_edges`` of the cell's cut tets, in tet
        order (a triangle's fourth edge and the rows past its last cut tet -1)
    corner_edges : (2, 256, E) the distinct cell edges those use, in order of first use
        (-1 after the last)
    corner_sizes : (2, 256, 2) how many pieces and distinct edges those hold
    """

    tets: np.ndarray
    tet_points: np.ndarray
    tet_cell_edge: np.ndarray
    edge_points: np.ndarray
    edge_owner: np.ndarray
    edge_slot: np.ndarray
    slot_points: np.ndarray
    slot_zero_axes: np.ndarray
    slot_valid: np.ndarray
    used_points: np.ndarray
    ring_edges: np.ndarray
    kind: np.ndarray
    corner_counts: np.ndarray
    corner_slots: np.ndarray
    corner_pieces: np.ndarray
    corner_edges: np.ndarray
    corner_sizes: np.ndarray
    owned_points: np.ndarray
    owned_point_slot: np.ndarray
    tie_triangles: np.ndarray


def build_tables(by_parity) -> SchemeTables:
    """Derive the kernel tables from the scheme's tets for parity 0 and 1.

    Checks that the scheme fills the cube (volumes add to 1) and is conforming
    (every edge a cell assigns to a neighbour is one that neighbour owns).
    """
    tets = np.array([[_orient(t) for t in tets] for tets in by_parity])  # (2, T, 4, 3)
    for parity in range(2):
        vols = [np.linalg.det((t[1:] - t[0]).astype(float)) / 6 for t in tets[parity]]
        if not np.isclose(sum(vols), 8.0):  # a cell is 2^3 in doubled units
            raise ValueError(f"scheme tets fill {sum(vols) / 8:.3f} of the cell, not 1")

    cell_edges = []
    for parity in range(2):
        pairs = set()
        for t in tets[parity]:
            for u, v in TET_EDGES:
                pairs.add(tuple(sorted((tuple(t[u]), tuple(t[v])))))
        cell_edges.append(sorted(pairs))
    n_edges = len(cell_edges[0])
    if len(cell_edges[1]) != n_edges:
        raise ValueError("both cell parities must have the same number of edges")

    slots = sorted({_owner(a, b)[1] for edges in cell_edges for a, b in edges})
    if len(slots) > 62:  # the kernels keep a cell's cut slots as bits of an int64
        raise ValueError(f"a cell may own at most 62 edges, this scheme's own {len(slots)}")
    slot_number = {s: n for n, s in enumerate(slots)}
    slot_valid = np.zeros((2, len(slots)), dtype=np.int64)
    for parity in range(2):
        for a, b in cell_edges[parity]:
            offset, local = _owner(a, b)
            if offset == (0, 0, 0):
                slot_valid[parity, slot_number[local]] = 1

    edge_points = np.zeros((2, n_edges, 2), dtype=np.int64)
    edge_owner = np.zeros((2, n_edges), dtype=np.int64)
    edge_slot = np.zeros((2, n_edges), dtype=np.int64)
    tet_cell_edge = np.zeros((2, tets.shape[1], 6), dtype=np.int64)
    for parity in range(2):
        number = {e: n for n, e in enumerate(cell_edges[parity])}
        for n, (a, b) in enumerate(cell_edges[parity]):
            offset, local = _owner(a, b)
            owner_parity = (parity + sum(offset)) % 2
            if not slot_valid[owner_parity, slot_number[local]]:
                raise ValueError(f"scheme is not conforming: edge {a}-{b} is not in its owner cell")
            edge_points[parity, n] = point_index(a), point_index(b)
            edge_owner[parity, n] = offset[0] << 2 | offset[1] << 1 | offset[2]
            edge_slot[parity, n] = slot_number[local]
        for t, tet in enumerate(tets[parity]):
            for e, (u, v) in enumerate(TET_EDGES):
                tet_cell_edge[parity, t, e] = number[tuple(sorted((tuple(tet[u]), tuple(tet[v]))))]

    slot_points = np.array([[point_index(a), point_index(b)] for a, b in slots], dtype=np.int64)
    slot_zero_axes = np.array(
        [sum(1 << (2 - axis) for axis in range(3) if a[axis] == 0 and b[axis] == 0) for a, b in slots],
        dtype=np.int64)
    tet_points = np.array([[[point_index(p) for p in t] for t in tets[parity]] for parity in range(2)],
                          dtype=np.int64)
    used = sorted({int(i) for i in tet_points.ravel()})
    kind, case_edges = marching_table()
    ring_edges = np.where(case_edges >= 0, tet_cell_edge[:, :, np.maximum(case_edges, 0)], -1)
    corner_tables = _corner_tables(tet_points, slot_points, slot_zero_axes, slot_valid, kind,
                                   ring_edges, corners_only=len(used) == 8)
    owned_slot = [q for q in range(8) if point_index(_slot_point(q)) in used]
    return SchemeTables(tets=tets, tet_points=tet_points, tet_cell_edge=tet_cell_edge,
                        edge_points=edge_points, edge_owner=edge_owner, edge_slot=edge_slot,
                        slot_points=slot_points, slot_zero_axes=slot_zero_axes, slot_valid=slot_valid,
                        used_points=np.array(used, dtype=np.int64),
                        ring_edges=np.ascontiguousarray(ring_edges, dtype=np.int64), kind=kind,
                        owned_points=np.array([point_index(_slot_point(q)) for q in owned_slot],
                                              dtype=np.int64),
                        owned_point_slot=np.array(owned_slot, dtype=np.int64),
                        tie_triangles=tie_triangle_table(), **corner_tables)


def _slot_point(q):
    """The owned point ``(x, y, z)`` of point slot ``q = 4x + 2y + z``."""
    return (q >> 2 & 1, q >> 1 & 1, q & 1)


def collapse_target(edge, inside, at_level, nan):
    """The tet corner a crossing on tet edge ``edge`` (a pair of corners) lies on, or None.

    The crossing is computed from the inside endpoint a; it lies on a (t = 0) when a's
    value equals the level and the outside endpoint's is a number (a NaN endpoint puts
    the crossing at the edge's midpoint).
    """
    a, b = edge if inside >> edge[0] & 1 else edge[::-1]
    return a if at_level >> a & 1 and not nan >> b & 1 else None


def tie_triangle_table():
    """``tie_triangles`` (see :class:`SchemeTables`): per tet masks, the triangles left
    when each crossing is identified with the point it lies on, if any, and triangles
    without three distinct vertices are dropped. A quad is split along either diagonal:
    with one pair of its corners merged both splits leave the same triangle."""
    kind, case_edges = marching_table()
    table = np.zeros(4096, dtype=np.int64)
    for index in range(4096):
        inside, at_level, nan = index & 15, index >> 4 & 15, index >> 8
        if at_level & ~inside or nan & inside or kind[inside] == 0:
            continue  # not a possible combination (a point at the level is inside), or no cut
        ring = [TET_EDGES[e] for e in case_edges[inside, :3 if kind[inside] == 1 else 4]]
        ids = [collapse_target(e, inside, at_level, nan) for e in ring]
        ids = [n if target is None else f"point {target}" for n, target in enumerate(ids)]
        triangles = [(0, 1, 2)] if len(ring) == 3 else [(0, 1, 2), (0, 2, 3)]
        table[index] = sum(len({ids[c] for c in tri}) == 3 for tri in triangles)
    return table


def _corner_tables(tet_points, slot_points, slot_zero_axes, slot_valid, kind, ring_edges, *,
                   corners_only):
    """The ``corner_*`` tables: what a cell holds, from its corner case alone."""
    size = 2 if corners_only else 0
    n_tets, n_edges = tet_points.shape[1], 1 + int(ring_edges.max())
    counts = np.zeros((size, 8, 256, 2), dtype=np.int64)
    slots = np.zeros((size, 8, 256), dtype=np.int64)
    pieces = np.full((size, 256, n_tets, 4), -1, dtype=np.int64)
    edges = np.full((size, 256, n_edges), -1, dtype=np.int64)
    sizes = np.zeros((size, 256, 2), dtype=np.int64)
    corner_point = [point_index(2 * c) for c in CORNER_OFFSETS]
    corner_bit = [c[0] + 2 * c[1] + 4 * c[2] for c in CORNER_OFFSETS]
    for case in range(256 if corners_only else 0):
        inside = np.zeros(27, dtype=bool)
        for point, bit in zip(corner_point, corner_bit):
            inside[point] = case >> bit & 1
        cut = inside[slot_points[:, 0]] != inside[slot_points[:, 1]]
        for parity in range(2):
            for virtual in range(8):
                owned = cut & (slot_valid[parity] == 1) & ((virtual & ~slot_zero_axes) == 0)
                counts[parity, virtual, case, 0] = np.count_nonzero(owned)
                slots[parity, virtual, case] = sum(1 << int(s) for s in np.flatnonzero(owned))
            masks = (inside[tet_points[parity]] << np.arange(4)).sum(axis=1)
            counts[parity, 0, case, 1] = kind[masks].sum()
            rings = [ring_edges[parity, t, mask] for t, mask in enumerate(masks) if kind[mask]]
            used = list(dict.fromkeys(int(e) for ring in rings for e in ring if e >= 0))
            pieces[parity, case, :len(rings)] = np.reshape(rings, (-1, 4))
            edges[parity, case, :len(used)] = used
            sizes[parity, case] = len(rings), len(used)
    return dict(corner_counts=counts, corner_slots=slots, corner_pieces=pieces,
                corner_edges=edges, corner_sizes=sizes)


CORNER_OFFSETS = np.array(list(itertools.product((0, 1), repeat=3)), dtype=np.int64)
