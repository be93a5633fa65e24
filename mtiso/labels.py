"""extract_labels(): one surface per label of a label map, all labels in one pass
(docs/SCHEMES.md, "Label maps")."""

from __future__ import annotations

import functools
import itertools
import numbers
import warnings
from typing import NamedTuple

import numpy as np

from mtiso.arguments import check_affine, check_volume, spacing_affine, translation, unpack_volume
from mtiso.schemes import canonical_scheme, scheme_tables
from mtiso.schemes.tables import TET_EDGES, marching_table, point_index
from mtiso.surface import Surface

CENTROID = 10  # tet parts: 0-5 the midpoints of TET_EDGES, 6 + o the centroid of the face
FACE = 6       # opposite corner o, 10 the tet's centroid
_PART_MEMBERS = np.array([list(e) + [-1, -1] for e in TET_EDGES]
                         + [[v for v in range(4) if v != o] + [-1] for o in range(4)]
                         + [[0, 1, 2, 3]], dtype=np.int64)
_PART_MEMBER_LISTS = [[v for v in members if v >= 0] for members in _PART_MEMBERS.tolist()]
_PART_WEIGHT = np.array([6] * 6 + [4] * 4 + [3], dtype=np.int64)  # 12 / number of members
_KEY_SCALE = 24  # 24 times index coordinates are integers at every vertex
_MAX_TRIANGLES = 12  # a tet with 4 labels
# labels spanning more values than this are renumbered first (the kernels count per label
# index, a row of this many per chunk of layers)
_MAX_SPAN = 2 ** 16


def extract_labels(volume, labels=None, *, scheme="6", spacing=(1.0, 1.0, 1.0), affine=None,
                   close=False) -> dict:
    """Extract the surface of every label of a label map, all in one pass.

    Within each tet the regions of its corners' labels are separated by the surface
    through edge midpoints, face centroids and the tet's centroid (docs/SCHEMES.md,
    "Label maps"): each label's surface bounds its region, and two labels' surfaces
    share their interface, the same vertex triples with opposite orientation.

    Parameters
    ----------
    volume : Volume or ndarray, shape (n0, n1, n2)
        A :class:`~mtiso.Volume` (its affine and space are used), or the labels on the
        lattice, each axis at least 2 long: integers, or floats holding integers.
    labels : iterable of int, optional
        The labels to return surfaces for; by default every label present except 0
        (background). A label that is not present gives an empty surface (and a warning).
    scheme : str, optional
        Tetrahedronization, as for :func:`~mtiso.extract`. Auxiliary points get the
        most frequent label of the corners they are the mean of, ties to the smaller.
    spacing : sequence of 3 float, optional
        Voxel size along each axis; ignored when ``affine`` is given or ``volume`` is a
        Volume.
    affine : ndarray, shape (4, 4), optional
        Index-to-world matrix (not with a Volume, which has its own). With a negative
        determinant the winding is flipped so that normals still point outward.
    close : bool, optional
        Treat outside the volume as label 0, so that every other label's surface is
        closed (the padding is added as the map is read: no copy).

    Returns
    -------
    dict of int to Surface
        Per label, in increasing order: a welded mesh (one vertex per position),
        counter-clockwise seen from outside its region, with ``level`` 0.5 (the level
        of the label's indicator it is, where a tet holds only 2 labels), ``aux``
        ``"labels"`` and ``inside_points`` the label's voxel count. The labels'
        vertices and faces are consecutive rows of one array each (views).

    Raises
    ------
    ValueError
        For a volume that is not 3D, smaller than 2x2x2, not integer-valued or so big
        that a label's surface would have 2**31 vertices, bad labels, an unknown
        scheme, bad spacing, a bad affine, or an affine given with a Volume.
    """
    wanted = None if labels is None else _check_labels(labels)

    def choose(present):
        return [label for label in present if label != 0] if wanted is None else wanted

    surfaces = _extract(volume, choose, scheme=scheme, spacing=spacing, affine=affine,
                        close=close)
    absent = [label for label, surface in surfaces.items()
              if not surface.inside_points and not (close and label == 0)]
    if absent:
        warnings.warn(f"labels not in the volume (empty surfaces): "
                      f"{', '.join(str(label) for label in absent)}", UserWarning, stacklevel=2)
    return surfaces


def _extract(volume, choose, *, scheme="6", spacing=(1.0, 1.0, 1.0), affine=None,
             close=False):
    """``extract_labels`` of the labels ``choose(present)`` gives (sorted, unique ints),
    ``present`` the labels of the map's voxels, sorted: known after the count pass, so
    that the caller needs no pass of its own to find them."""
    volume, affine, space = unpack_volume(volume, affine)
    volume = _check_label_map(volume)
    name = canonical_scheme(scheme)
    affine = check_affine(affine) if affine is not None else spacing_affine(spacing)
    pad = 1 if close else 0
    if close:  # the padded map's index 0 is index -1 of the user's
        affine = affine @ translation(-1.0)
    volume, label_values = _label_indices(volume, close)
    a3 = np.ascontiguousarray(affine[:3, :3])
    tables = _tables(name, tuple((a3.T @ a3).ravel().tolist()))
    counts, cells, layer_counts = _count(volume, pad, int(label_values[0]), tables,
                                         len(label_values))
    voxels = {int(label): int(n) for label, n in zip(label_values, counts[:, 2].sum(axis=0))
              if n}
    wanted = choose(sorted(voxels))
    index = {int(label): n for n, label in enumerate(label_values)}
    chosen = np.zeros(len(label_values), dtype=np.bool_)
    chosen[[index[label] for label in wanted if label in index]] = True
    vertices, faces, vertex_base, face_base = _emit(
        volume, pad, int(label_values[0]), tables, counts, cells, layer_counts, chosen, affine,
        int(np.linalg.det(a3) < 0))
    surfaces = {}
    for label in wanted:
        n = index.get(label)
        rows = slice(0, 0) if n is None else slice(vertex_base[n], vertex_base[n + 1])
        triangles = slice(0, 0) if n is None else slice(face_base[n], face_base[n + 1])
        surfaces[label] = Surface(vertices=vertices[rows], faces=faces[triangles], level=0.5,
                                  scheme=name, aux="labels", affine=affine,
                                  closed=bool(close), space=space,
                                  inside_points=voxels.get(label, 0))
    return surfaces


def _label_indices(volume, close):
    """(the map the kernels read, the label of each index): the kernels take index
    ``value - low`` over the labels' range (with 0 for ``close``); a map whose labels
    span more than ``_MAX_SPAN`` values is renumbered first (a copy, int32)."""
    low, high = int(volume.min()), int(volume.max())
    if close:
        low, high = min(low, 0), max(high, 0)
    if high - low < _MAX_SPAN:
        return volume, np.arange(low, high + 1, dtype=np.int64)
    values = np.unique(volume)
    if close:
        values = np.union1d(values, [0])
    order = "F" if volume.flags.f_contiguous and not volume.flags.c_contiguous else "C"
    renumbered = np.searchsorted(values, volume).astype(np.int32, order=order)
    return renumbered, values.astype(np.int64)


def _chunks(n_layers, layer_cells):
    """Owner layers split for the threads (the output does not depend on it)."""
    from numba import get_num_threads

    n_chunks = 1 if n_layers * layer_cells < 100_000 else 4 * max(get_num_threads(), 2)
    bounds = np.linspace(0, n_layers, min(n_chunks, n_layers) + 1).round().astype(int)
    return list(zip(bounds[:-1], bounds[1:]))


def _count(volume, pad, low, tables, n_labels):
    """``count_labels`` over all owner layers on threads: (per chunk the counts (chunks,
    3, labels), the active cells of all layers, per layer ``count_labels``'s three
    counts)."""
    from mtiso.extract import _run
    from mtiso.kernels import labels as kernel
    from mtiso.kernels.lattice import lattice

    vol = lattice(volume)
    n_layers = volume.shape[0] + 2 * pad  # the last one virtual: it owns vertices only
    chunks = _chunks(n_layers, (volume.shape[1] + 2 * pad) * (volume.shape[2] + 2 * pad))
    counts = np.zeros((len(chunks), 3, n_labels), dtype=np.int64)
    layer_counts = np.zeros((n_layers, 3), dtype=np.int64)
    found = _run(chunks, lambda a, b: kernel.count_labels(
        vol, pad, low, a, b, tables, counts[chunks.index((a, b))], layer_counts))
    return counts, np.concatenate(found), layer_counts


def _emit(volume, pad, low, tables, counts, cells, layer_counts, chosen, affine, flip):
    """``emit_labels`` over the chunks of ``_count`` on threads: (vertices, faces, and
    each chosen label's first vertex and face in them, by label index, one past the
    end last)."""
    from mtiso.extract import _run
    from mtiso.kernels import labels as kernel
    from mtiso.kernels.lattice import lattice

    vol = lattice(volume)
    n_layers = len(layer_counts)
    chunks = _chunks(n_layers, (volume.shape[1] + 2 * pad) * (volume.shape[2] + 2 * pad))
    per_chunk = counts[:, :2] * chosen  # (chunks, 2, labels): vertices, faces
    totals = per_chunk.sum(axis=0)
    if totals.size and totals[0].max() >= 2 ** 31:  # the kernels number them in int32
        raise ValueError("volume is too big: a label's surface would have 2**31 vertices "
                         "or more")
    vertex_base = np.concatenate(([0], np.cumsum(totals[0])))
    face_base = np.concatenate(([0], np.cumsum(totals[1])))
    # each chunk's first vertex and face of each label
    vertex_start = vertex_base[:-1] + np.cumsum(per_chunk[:, 0], axis=0) - per_chunk[:, 0]
    face_start = face_base[:-1] + np.cumsum(per_chunk[:, 1], axis=0) - per_chunk[:, 1]
    vertices = np.empty((vertex_base[-1], 3))
    faces = np.empty((face_base[-1], 3), dtype=np.int64)
    if len(faces):
        first_cell = np.concatenate(([0], np.cumsum(layer_counts[:, 0])))
        affine3 = np.ascontiguousarray(affine[:3])

        def emit(a, b):
            c = chunks.index((a, b))
            return kernel.emit_labels(vol, pad, low, a, b, tables, cells, first_cell,
                                      *(int(n) for n in layer_counts.max(axis=0)),
                                      vertex_start[c].copy(),
                                      vertex_base[:-1], face_start[c].copy(), chosen, affine3,
                                      flip, vertices, faces)

        for problem in _run(chunks, emit):
            if problem:
                raise RuntimeError(f"internal error in the label kernels: "
                                   f"{kernel.EMIT_PROBLEMS[problem]}; please report it")
    return vertices, faces, vertex_base, face_base


def _check_label_map(volume):
    array = np.asarray(volume)
    if array.dtype.kind in "iu" and array.dtype.itemsize == 8 and array.size and (
            int(array.max()) > 2 ** 53 or int(array.min()) < -2 ** 53):
        raise ValueError("label map values must lie within +-2**53 (they are read as float64)")
    volume = check_volume(array)
    if volume.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            integral = bool(np.all(volume == np.round(volume)))  # False for NaN and inf
        if not integral:
            raise ValueError("label map must hold integer labels (got non-integer or "
                             "non-finite values)")
    return volume


def _check_labels(labels):
    if isinstance(labels, (str, bytes)) or not hasattr(labels, "__iter__"):
        raise ValueError(f"labels must be an iterable of integers, got {labels!r}")
    labels = list(labels)
    if not labels or not all(isinstance(label, (numbers.Integral, np.integer))
                             and not isinstance(label, (bool, np.bool_)) for label in labels):
        raise ValueError(f"labels must be a non-empty iterable of integers, got {labels!r}")
    wanted = sorted(int(label) for label in labels)
    if len(set(wanted)) != len(wanted):
        raise ValueError(f"labels must not repeat, got {labels!r}")
    return wanted


class LabelTables(NamedTuple):
    """The label kernels' tables for one scheme (all int64, C-contiguous), indexed by
    cell parity first where it matters. A vertex is a "part" of a tet (0-5 the midpoints
    of TET_EDGES, 6 + o the centroid of the face opposite corner o, 10 the centroid); it
    is made by the cell that owns its position, the one whose closed cube holds it with
    no coordinate at the cube's upper end, as the cell's "slot" s.

    used_points : (P,) local points (0..26) the scheme reads
    point_corners, point_corner_count : (27, 8), (27,) the corners (``4x + 2y + z``)
        whose vote labels local point p
    tet_points : (2, T, 4) local point of each tet corner
    triangle_count, triangles : (2, T, 64), (2, T, 64, 12, 5) a tet's triangles when bit
        e of the mask says the ends of tet edge e share a label: (3 parts, u, w), wound
        with the normal from corner u's part towards w's
    slot_count : (2,) slots of a cell of each parity
    slot_members : (2, S, 4) local points the slot's vertex is the centroid of (-1 ends)
    slot_position : (2, S, 3) 24 times its index coordinates from the cell's corner
    slot_zero_axes : (2, S) 3-bit mask (axis 0 first) of the axes where that is 0 (a
        virtual cell, past the lattice's end along some axes, owns only slots at 0 there)
    part_owner : (2, T, 11, 3) per tet part: its owner's offset as a 3-bit number
        (dx << 2 | dy << 1 | dz), the slot there and the local point (in the tet's
        cell) of the slot's first member

    A cell whose corners carry two labels A (corner 0's) and B (most active cells) is
    looked up by its case, bit c set where corner c is A, bit 8 where A < B (for the
    votes' ties): it has no face or tet centroids and puts everything on both surfaces.

    two_counts : (2, 8, 512, 2) per parity, virtual axes (bit 2 axis 0) and case: the
        slots the cell owns, the triangles it makes (none in a virtual cell)
    two_slots : (2, 512, S2, 2) those slots (for a real cell; -1 ends), and 1 where
        their first member is A
    two_triangles : (2, 512, T2, 10) its triangles: (owner offset, slot, 0 if the
        slot's first member is A else 1) of each corner, then 1 where they are wound
        outward for A as they are (else for B)
    """

    used_points: np.ndarray
    point_corners: np.ndarray
    point_corner_count: np.ndarray
    tet_points: np.ndarray
    triangle_count: np.ndarray
    triangles: np.ndarray
    slot_count: np.ndarray
    slot_members: np.ndarray
    slot_position: np.ndarray
    slot_zero_axes: np.ndarray
    part_owner: np.ndarray
    two_counts: np.ndarray
    two_slots: np.ndarray
    two_triangles: np.ndarray


def _slot_tables(tets):
    """(slot_count, slot_members, slot_position, slot_zero_axes, part_owner) of
    :class:`LabelTables` from a scheme's tets (2, T, 4, 3), doubled local coordinates."""
    def part(parity, t, q):  # (position in 24ths, members) of part q of tet t
        members = [tuple(int(c) for c in tets[parity, t, v]) for v in _PART_MEMBERS[q] if v >= 0]
        weight = _PART_WEIGHT[q]
        return tuple(weight * sum(p[a] for p in members) for a in range(3)), members

    n_tets = tets.shape[1]
    slots = []  # per parity: position -> members, of the parts a cell owns itself
    for parity in range(2):
        owned = {}
        for t, q in itertools.product(range(n_tets), range(len(_PART_MEMBERS))):
            position, members = part(parity, t, q)
            if max(position) < _KEY_SCALE:
                if owned.setdefault(position, sorted(members)) != sorted(members):
                    raise ValueError(f"two vertices of a cell at one position {position}")
        # edge midpoints first: the kernels keep their vertex numbers apart (most lookups)
        slots.append(sorted(owned.items(), key=lambda item: (len(item[1]), item[0])))
    n_slots = max(len(s) for s in slots)
    slot_members = np.full((2, n_slots, 4), -1, dtype=np.int64)
    slot_position = np.zeros((2, n_slots, 3), dtype=np.int64)
    slot_zero_axes = np.zeros((2, n_slots), dtype=np.int64)
    number = []
    for parity in range(2):
        number.append({})
        for s, (position, members) in enumerate(slots[parity]):
            slot_members[parity, s, :len(members)] = [point_index(p) for p in members]
            slot_position[parity, s] = position
            slot_zero_axes[parity, s] = sum(1 << (2 - a) for a in range(3) if position[a] == 0)
            number[parity][position] = (s, members)
    part_owner = np.zeros((2, n_tets, len(_PART_MEMBERS), 3), dtype=np.int64)
    for parity, t, q in itertools.product(range(2), range(n_tets), range(len(_PART_MEMBERS))):
        position, members = part(parity, t, q)
        offset = [int(c == _KEY_SCALE) for c in position]
        local = tuple(c - _KEY_SCALE * d for c, d in zip(position, offset))
        shifted = sorted(tuple(p[a] - 2 * offset[a] for a in range(3)) for p in members)
        s, owner_members = number[(parity + sum(offset)) % 2].get(local, (-1, None))
        if owner_members != shifted:  # a scheme that is not conforming
            raise ValueError(f"vertex at {position} is not one its owner cell makes")
        first = point_index([c + 2 * d for c, d in zip(owner_members[0], offset)])
        part_owner[parity, t, q] = offset[0] << 2 | offset[1] << 1 | offset[2], s, first
    return (np.array([len(s) for s in slots], dtype=np.int64), slot_members, slot_position,
            slot_zero_axes, part_owner)


@functools.lru_cache(maxsize=32)
def _tables(scheme, metric):
    """The kernel's tables for ``scheme`` (quads split in the Gram matrix ``metric``)."""
    t = scheme_tables(scheme)
    metric = np.array(metric).reshape(3, 3)
    point_corners = np.full((27, 8), -1, dtype=np.int64)
    point_corner_count = np.zeros(27, dtype=np.int64)
    for p in itertools.product(range(3), repeat=3):
        choices = [(0,) if c == 0 else (1,) if c == 2 else (0, 1) for c in p]
        members = [4 * x + 2 * y + z for x, y, z in itertools.product(*choices)]
        index = 9 * p[0] + 3 * p[1] + p[2]
        point_corners[index, :len(members)] = members
        point_corner_count[index] = len(members)
    n_tets = t.tets.shape[1]
    count = np.zeros((2, n_tets, 64), dtype=np.int64)
    triangles = np.zeros((2, n_tets, 64, _MAX_TRIANGLES, 5), dtype=np.int64)
    for parity, tet, mask in itertools.product(range(2), range(n_tets), range(64)):
        rows = tet_triangles(t.tets[parity, tet].astype(float), mask, metric)
        count[parity, tet, mask] = len(rows)
        if rows:
            triangles[parity, tet, mask, :len(rows)] = rows
    slots = _slot_tables(t.tets)
    return LabelTables(t.used_points, point_corners, point_corner_count, t.tet_points, count,
                       triangles, *slots,
                       *_two_label_tables(t, point_corners, point_corner_count, count,
                                          triangles, slots))


def _two_label_tables(t, point_corners, point_corner_count, count, triangles, slots):
    """(two_counts, two_slots, two_triangles) of :class:`LabelTables`: what a cell whose
    corners carry two labels makes, by its case. In plain Python lists: indexing numpy
    scalars one at a time made this most of a scheme's first extraction."""
    slot_count, slot_members, _, slot_zero_axes, part_owner = slots
    n_tets = t.tets.shape[1]
    two_counts = np.zeros((2, 8, 512, 2), dtype=np.int64)
    # the labels 0 and 1 (the smaller first) of the 27 points by case: votes of corners
    case = np.arange(512)[:, None]
    first = 1 - (case >> 8)  # the label of the corners whose bit is set
    corner = np.where(case >> np.arange(8) & 1, first, 1 - first)  # (512, 8)
    members = np.arange(8) < point_corner_count[:, None]  # (27, 8)
    zeros = ((corner[:, point_corners] == 0) & members).sum(axis=2)  # (512, 27)
    labels = (2 * zeros < point_corner_count).astype(np.int64).tolist()
    first = first.ravel().tolist()
    slot_ends = slot_members[:, :, :2].tolist()
    is_edge = (slot_members[:, :, 2] < 0).tolist()
    zero_axes = slot_zero_axes.tolist()
    tet_points = t.tet_points.tolist()
    # the tet edges whose ends agree, by the 4 corners' labels (bit v: corner v's)
    tet_mask = [sum(1 << e for e, (u, w) in enumerate(TET_EDGES)
                    if (key >> u & 1) == (key >> w & 1)) for key in range(16)]
    count, triangles, part_owner = count.tolist(), triangles.tolist(), part_owner.tolist()
    cases = []
    for parity, case in itertools.product(range(2), range(512)):
        label, a = labels[case], first[case]
        cut = [(s, int(label[ends[0]] == a)) for s, ends in
               enumerate(slot_ends[parity][:slot_count[parity]])
               if label[ends[0]] != label[ends[1]] and is_edge[parity][s]]
        rows = []
        for tet in range(n_tets):
            tet_label = [label[p] for p in tet_points[parity][tet]]
            mask = tet_mask[tet_label[0] | tet_label[1] << 1 | tet_label[2] << 2
                            | tet_label[3] << 3]
            for row in triangles[parity][tet][mask][:count[parity][tet][mask]]:
                corners = []
                for part in row[:3]:  # owner offset, slot, 0 if its first member is A
                    offset, slot, first_member = part_owner[parity][tet][part]
                    corners += [offset, slot, int(label[first_member] != a)]
                rows.append(corners + [int(tet_label[row[3]] == a)])
        for virtual in range(8):
            two_counts[parity, virtual, case] = (
                sum(1 for s, _ in cut if not virtual & ~zero_axes[parity][s]),
                0 if virtual else len(rows))
        cases.append((cut, rows))
    width = max(len(cut) for cut, _ in cases) + 1
    height = max(len(rows) for _, rows in cases) + 1
    two_slots = np.full((2, 512, width, 2), -1, dtype=np.int64)
    two_triangles = np.zeros((2, 512, height, 10), dtype=np.int64)
    for n, (cut, rows) in enumerate(cases):
        if cut:
            two_slots[n // 512, n % 512, :len(cut)] = cut
        if rows:
            two_triangles[n // 512, n % 512, :len(rows)] = rows
    return two_counts, two_slots, two_triangles


@functools.lru_cache(maxsize=1)
def _marching_table():
    return marching_table()


def _classes(mask):
    """Labels 0..k-1 of the 4 tet corners whose 6 edges join equal labels where ``mask``
    has their bit, or None if no labelling does that."""
    classes = list(range(4))
    for e, (u, v) in enumerate(TET_EDGES):
        if mask >> e & 1:
            old, new = max(classes[u], classes[v]), min(classes[u], classes[v])
            classes = [new if c == old else c for c in classes]
    for e, (u, v) in enumerate(TET_EDGES):
        if (classes[u] == classes[v]) != bool(mask >> e & 1):
            return None
    return classes


def _edge_part(u, v):
    return TET_EDGES.index((min(u, v), max(u, v)))


def _dist2(p, q, metric):
    """march.py's ``_dist2``, the same operations in the same order (the same bits)."""
    d0, d1, d2 = p[0] - q[0], p[1] - q[1], p[2] - q[2]
    return (metric[0, 0] * d0 * d0 + metric[1, 1] * d1 * d1 + metric[2, 2] * d2 * d2
            + 2.0 * (metric[0, 1] * d0 * d1 + metric[0, 2] * d0 * d2 + metric[1, 2] * d1 * d2))


def tet_triangles(corners, mask, metric):
    """The separating triangles of a tet with corners ``corners`` (4, 3), doubled
    coordinates) whose corners' labels are equal along the edges in ``mask``: rows
    (part, part, part, u, w), wound with the normal from corner u's part towards w's."""
    classes = _classes(mask)
    if classes is None or len(set(classes)) == 1:
        return []
    rows = []
    if len(set(classes)) == 2:
        inside = sum(1 << v for v in range(4) if classes[v] == classes[0])
        kind, ring_edges = _marching_table()
        ring = list(ring_edges[inside, :3 if kind[inside] == 1 else 4])
        if len(ring) == 3:
            tris = [ring]
        else:  # split as extract splits the quad (the same diagonal for either side)
            mid = [corners[list(TET_EDGES[e])].mean(axis=0) for e in ring]
            if _dist2(mid[0], mid[2], metric) <= _dist2(mid[1], mid[3], metric):
                tris = [[ring[0], ring[1], ring[2]], [ring[0], ring[2], ring[3]]]
            else:
                tris = [[ring[0], ring[1], ring[3]], [ring[1], ring[2], ring[3]]]
        u = 0
        w = next(v for v in range(4) if classes[v] != classes[0])
        rows = [tri + [u, w] for tri in tris]
    else:
        for o in range(4):
            face = [v for v in range(4) if v != o]
            face_classes = [classes[v] for v in face]
            if len(set(face_classes)) == 2:
                u = next(v for v in face if face_classes.count(classes[v]) == 1)
                w, x = [v for v in face if v != u]
                rows.append([CENTROID, _edge_part(u, w), _edge_part(u, x), u, w])
            elif len(set(face_classes)) == 3:
                for u, w in itertools.combinations(face, 2):
                    rows.append([CENTROID, _edge_part(u, w), FACE + o, u, w])
    corners = corners.tolist()  # plain floats: numpy's per-call overhead was most of it
    for row in rows:  # wound with the normal from u's corner towards w's
        a, b, c = ([sum(corners[v][i] for v in members) / len(members) for i in range(3)]
                   for members in (_PART_MEMBER_LISTS[q] for q in row[:3]))
        ab = [b[i] - a[i] for i in range(3)]
        ac = [c[i] - a[i] for i in range(3)]
        normal = (ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2],
                  ab[0] * ac[1] - ab[1] * ac[0])
        if sum(n * (corners[row[4]][i] - corners[row[3]][i]) for i, n in enumerate(normal)) < 0:
            row[1], row[2] = row[2], row[1]
    return rows
