"""The label-map passes: separating surfaces of all labels, welded and split by label as
they are made (docs/SCHEMES.md, "Label maps").

The map is read a lattice layer at a time into label indices (``value - low``; with
``pad`` a layer of label 0 around it, for ``close``), so that one build serves every
dtype and order. Two passes over owner layers along axis 0, as ``march`` does for
isosurfaces:

1. ``count_labels``: per chunk of owner layers and per label, the vertices its cells
   own, the triangles of its cells on that label's surface (each triangle is on two)
   and the label's voxels; and the active cells (those whose corners do not all share
   one label), listed for the second pass. Prefix sums over labels and chunks give
   every label's surface, and every chunk within it, a fixed place in the output.
2. ``emit_labels``: per owner layer, each active cell makes the vertices of the slots
   it owns (a vertex's position has exactly one owner cell), in (j, k, slot) order, one
   per label whose surface passes through it: an edge midpoint is on the surfaces of
   its two ends' labels when they differ, a face centroid on those of its corners when
   they are 3, a tet centroid on those of its corners when they are 3 or 4. Then each
   cell's triangles are written into both their labels' faces, with those labels'
   vertex numbers. No sort, no merge: every label's vertices and faces come out
   numbered in cell order, the same for any split of the layers between threads.
"""

import numpy as np

from mtiso.kernels import jit
from mtiso.kernels.lattice import F32, F64, I16, U8, U16, read

_JIT = dict(cache=True, nogil=True)
_PARTS = 11  # parts of a tet: 6 edge midpoints, 4 face centroids, the centroid
# what emit_labels reports when it disagrees with count_labels (a bug, never the input's)
MISSING_VERTEX = 1
EMIT_PROBLEMS = {MISSING_VERTEX: "a triangle uses a vertex its owner cell did not make"}


@jit(**_JIT)
def _fill_layer_of(values, strides, shape, x, pad, low, out):
    """``out`` = the label indices of lattice layer x of the map padded by ``pad``."""
    n0, n1, n2 = shape
    s0, s1, s2 = strides
    m1, m2 = out.shape
    zero = -low  # label 0's index
    xs = x - pad
    if xs < 0 or xs >= n0 or pad:
        for j in range(m1):
            for k in range(m2):
                out[j, k] = zero
        if xs < 0 or xs >= n0:
            return
    for j in range(n1):
        row = out[j + pad, pad:pad + n2]
        p = xs * s0 + j * s1
        for k in range(n2):
            row[k] = int(read(values, p + k * s2)) - low


@jit(inline="always")
def _fill_layer(vol, x, pad, low, out):
    """``_fill_layer_of`` on the Lattice ``vol`` (a branch on its dtype)."""
    code = vol.code
    if code == F64:
        _fill_layer_of(vol.f64, vol.strides, vol.shape, x, pad, low, out)
    elif code == F32:
        _fill_layer_of(vol.f32, vol.strides, vol.shape, x, pad, low, out)
    elif code == I16:
        _fill_layer_of(vol.i16, vol.strides, vol.shape, x, pad, low, out)
    elif code == U16:
        _fill_layer_of(vol.u16, vol.strides, vol.shape, x, pad, low, out)
    elif code == U8:
        _fill_layer_of(vol.u8, vol.strides, vol.shape, x, pad, low, out)
    else:
        _fill_layer_of(vol.i32, vol.strides, vol.shape, x, pad, low, out)


@jit(inline="always")
def _ring_layer(vol, x, pad, low, ring, held):
    """The ring's slot holding lattice layer x (read into it if it is not there)."""
    slot = x % 3
    if held[slot] != x:
        _fill_layer(vol, x, pad, low, ring[slot])
        held[slot] = x
    return slot


@jit(**_JIT)
def _active_cells(below, above, cells):
    """List the owner cells (``j * m2 + k``) of a layer between lattice layers ``below``
    and ``above`` (the same for the virtual last layer) whose corners do not all share
    a label; returns their number."""
    m1, m2 = below.shape
    column = np.empty(m2, dtype=np.bool_)
    n = 0
    for j in range(m1):
        j1 = j + 1 if j < m1 - 1 else j
        a, b, c, d = below[j], above[j], below[j1], above[j1]
        for k in range(m2):  # whether the 4 points at k of the two rows agree
            column[k] = (a[k] == b[k]) & (a[k] == c[k]) & (a[k] == d[k])
        for k in range(m2 - 1):
            if not (column[k] & column[k + 1] & (a[k] == a[k + 1])):
                cells[n] = j * m2 + k
                n += 1
        if not column[m2 - 1]:
            cells[n] = j * m2 + m2 - 1
            n += 1
    return n


@jit(inline="always")
def _vote(corner, members, count):
    """The most frequent of ``corner[members[:count]]``, ties to the smaller."""
    best = corner[members[0]]
    best_count = 0
    for a in range(count):
        value = corner[members[a]]
        n = 0
        for b in range(count):
            n += corner[members[b]] == value
        if n > best_count or (n == best_count and value < best):
            best, best_count = value, n
    return best


@jit(inline="always")
def _cell_labels(ring, sa, sb, j, k, e1, e2, tables, corner, label):
    """``label[u]`` = the label index of each used local point u of the owner cell
    (j, k) between ring slots ``sa`` and ``sb`` (virtual axes repeat the lower face)."""
    for c in range(8):
        corner[c] = ring[sb if c >> 2 else sa, j + (c >> 1 & 1) * e1, k + (c & 1) * e2]
    for u in tables.used_points:
        count = tables.point_corner_count[u]
        if count == 1:
            label[u] = corner[tables.point_corners[u, 0]]
        else:
            label[u] = _vote(corner, tables.point_corners[u], count)


@jit(inline="always")
def _slot_users(label, members, users):
    """The labels whose surfaces pass through a slot's vertex, into ``users``: its
    number (0 if none)."""
    a = label[members[0]]
    b = label[members[1]]
    if members[2] < 0:  # an edge midpoint
        if a == b:
            return 0
        users[0], users[1] = a, b
        return 2
    c = label[members[2]]
    if a == b or a == c or b == c:
        if members[3] < 0:  # a face centroid: 3 labels, or none
            return 0
        d = label[members[3]]  # a tet centroid: 3 or 4 labels
        n = 0
        for value in (a, b, c, d):
            new = True
            for r in range(n):
                new &= users[r] != value
            if new:
                users[n] = value
                n += 1
        return n if n >= 3 else 0
    users[0], users[1], users[2] = a, b, c
    if members[3] < 0:
        return 3
    d = label[members[3]]
    if d != a and d != b and d != c:
        users[3] = d
        return 4
    return 3


@jit(inline="always")
def _tet_mask(tet_label):
    """Bit e set where the ends of tet edge e (mtiso.schemes.tables.TET_EDGES) agree."""
    return ((tet_label[0] == tet_label[1]) | (tet_label[0] == tet_label[2]) << 1
            | (tet_label[0] == tet_label[3]) << 2 | (tet_label[1] == tet_label[2]) << 3
            | (tet_label[1] == tet_label[3]) << 4 | (tet_label[2] == tet_label[3]) << 5)


@jit(**_JIT)
def count_labels(vol, pad, low, first, last, tables, counts, layer_active):
    """Count owner layers ``first <= i < last`` of the map (the Lattice ``vol`` padded by
    ``pad``; label index = value - ``low``): ``counts[0, L]`` the
    vertices of label L's surface these layers own, ``counts[1, L]`` its triangles in
    them, ``counts[2, L]`` its voxels in lattice layers first..last-1 of the map;
    ``layer_active[i]`` the active cells of layer i. Returns those cells (``j * m2 +
    k``, m2 the padded lattice's axis-2 length) of all the layers, in order."""
    n0, m1, m2 = vol.shape[0] + 2 * pad, vol.shape[1] + 2 * pad, vol.shape[2] + 2 * pad
    ring = np.empty((3, m1, m2), dtype=np.int32)
    held = np.full(3, -1, dtype=np.int64)
    corner = np.empty(8, dtype=np.int32)
    label = np.empty(27, dtype=np.int32)
    tet_label = np.empty(4, dtype=np.int32)
    users = np.empty(4, dtype=np.int32)
    layer_cells = np.empty(m1 * m2, dtype=np.int32)
    found = np.empty(1024, dtype=np.int32)
    n_found = 0
    for i in range(first, last):
        top = i + 1 if i < n0 - 1 else i
        sa = _ring_layer(vol, i, pad, low, ring, held)
        sb = _ring_layer(vol, top, pad, low, ring, held)
        if 0 <= i - pad < vol.shape[0]:  # a layer of the map's own
            for j in range(vol.shape[1]):
                for value in ring[sa, j + pad, pad:pad + vol.shape[2]]:
                    counts[2, value] += 1
        n = _active_cells(ring[sa], ring[sb], layer_cells)
        layer_active[i] = n
        if n_found + n > found.size:
            grown = np.empty(max(2 * found.size, n_found + n), dtype=np.int32)
            for r in range(n_found):
                grown[r] = found[r]
            found = grown
        e0 = 1 if i < n0 - 1 else 0
        for r in range(n):
            cell = layer_cells[r]
            found[n_found + r] = cell
            j = cell // m2
            k = cell % m2
            e1 = 1 if j < m1 - 1 else 0
            e2 = 1 if k < m2 - 1 else 0
            virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
            parity = (i + j + k) & 1
            _cell_labels(ring, sa, sb, j, k, e1, e2, tables, corner, label)
            for s in range(tables.slot_count[parity]):
                if virtual & ~tables.slot_zero_axes[parity, s]:
                    continue
                for q in range(_slot_users(label, tables.slot_members[parity, s], users)):
                    counts[0, users[q]] += 1
            if virtual:
                continue
            for t in range(tables.tet_points.shape[1]):
                for v in range(4):
                    tet_label[v] = label[tables.tet_points[parity, t, v]]
                mask = _tet_mask(tet_label)
                for q in range(tables.triangle_count[parity, t, mask]):
                    row = tables.triangles[parity, t, mask, q]
                    counts[1, tet_label[row[3]]] += 1
                    counts[1, tet_label[row[4]]] += 1
        n_found += n
    return found[:n_found].copy()


@jit(**_JIT)
def _grown(entry_label, entry_id):
    """The entry arrays with twice the room, both layers' entries kept."""
    size = entry_label.shape[1]
    labels = np.empty((2, 2 * size), dtype=np.int32)
    ids = np.empty((2, 2 * size), dtype=np.int64)
    for h in range(2):
        for e in range(size):
            labels[h, e] = entry_label[h, e]
            ids[h, e] = entry_id[h, e]
    return labels, ids


@jit(**_JIT)
def emit_labels(vol, pad, low, first, last, tables, cells, first_cell, max_active,
                vertex_next, next_vertex, vertex_base, face_next, wanted, affine3, flip,
                vertices, faces):
    """Write the surfaces of the ``wanted`` labels in owner layers ``first <= i < last``
    (arguments as ``count_labels``; ``cells`` all layers' active cells, layer i's from
    ``first_cell[i]``, at most ``max_active`` in a layer).

    Label L's next vertex of these layers goes to row ``vertex_next[L]`` of
    ``vertices`` (mapped by ``affine3``, (3, 4)), numbered from ``vertex_base[L]`` in its
    faces; ``next_vertex`` is the next chunk's ``vertex_next`` (for the vertices of
    layer ``last``, which this chunk numbers but does not write); its next triangle goes
    to row ``face_next[L]`` of ``faces``, counter-clockwise seen from outside (reversed
    with ``flip``). These arrays are advanced. Returns 0, or a problem of EMIT_PROBLEMS.
    """
    n0, m1, m2 = vol.shape[0] + 2 * pad, vol.shape[1] + 2 * pad, vol.shape[2] + 2 * pad
    n_slots = tables.slot_members.shape[1]
    ring = np.empty((3, m1, m2), dtype=np.int32)
    held = np.full(3, -1, dtype=np.int64)
    corner = np.empty(8, dtype=np.int32)
    users = np.empty(4, dtype=np.int32)
    tet_label = np.empty(4, dtype=np.int32)
    own = np.empty(3, dtype=np.int64)
    other = np.empty(3, dtype=np.int64)
    # per owner layer (i & 1): each active cell's row, its point labels, and per slot the
    # first of its entries (label, vertex number) times 8 plus their count
    cell_row = np.empty((2, m1, m2), dtype=np.int32)
    cell_label = np.empty((2, max(max_active, 1), 27), dtype=np.int32)
    slot_entry = np.zeros((2, max(max_active, 1), n_slots), dtype=np.int64)
    entry_label = np.empty((2, 4096), dtype=np.int32)
    entry_id = np.empty((2, 4096), dtype=np.int64)
    for x in range(first, min(last + 1, n0)):
        # number owner layer x (layer ``last`` with the next chunk's numbers, unwritten)
        h = x & 1
        write = x < last
        next_id = vertex_next if write else next_vertex
        top = x + 1 if x < n0 - 1 else x
        sa = _ring_layer(vol, x, pad, low, ring, held)
        sb = _ring_layer(vol, top, pad, low, ring, held)
        e0 = 1 if x < n0 - 1 else 0
        start = first_cell[x]
        n = first_cell[x + 1] - start
        n_entries = 0
        for r in range(n):
            if n_entries + 4 * n_slots > entry_label.shape[1]:
                entry_label, entry_id = _grown(entry_label, entry_id)
            cell = cells[start + r]
            j = cell // m2
            k = cell % m2
            cell_row[h, j, k] = r
            e1 = 1 if j < m1 - 1 else 0
            e2 = 1 if k < m2 - 1 else 0
            virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
            parity = (x + j + k) & 1
            label = cell_label[h, r]
            _cell_labels(ring, sa, sb, j, k, e1, e2, tables, corner, label)
            for s in range(tables.slot_count[parity]):
                slot_entry[h, r, s] = 0
                if virtual & ~tables.slot_zero_axes[parity, s]:
                    continue
                n_users = _slot_users(label, tables.slot_members[parity, s], users)
                slot_entry[h, r, s] = n_entries << 3 | n_users
                position = tables.slot_position[parity, s]
                for q in range(n_users):
                    user = users[q]
                    entry_label[h, n_entries] = user
                    if wanted[user]:
                        row = next_id[user]
                        next_id[user] = row + 1
                        entry_id[h, n_entries] = row - vertex_base[user]
                        if write:  # doubled coordinates, mapped as the kernels map them
                            d0 = (24 * x + position[0]) / 12.0
                            d1 = (24 * j + position[1]) / 12.0
                            d2 = (24 * k + position[2]) / 12.0
                            for a in range(3):
                                vertices[row, a] = ((affine3[a, 0] * d0 + affine3[a, 1] * d1
                                                     + affine3[a, 2] * d2) * 0.5
                                                    + affine3[a, 3])
                    n_entries += 1
        if x == first:
            continue
        # the triangles of cell layer i = x - 1, whose vertices owner layers i and x made
        i = x - 1
        h = i & 1
        start = first_cell[i]
        for r in range(first_cell[i + 1] - start):
            cell = cells[start + r]
            j = cell // m2
            k = cell % m2
            if j == m1 - 1 or k == m2 - 1:
                continue
            parity = (i + j + k) & 1
            label = cell_label[h, r]
            for t in range(tables.tet_points.shape[1]):
                for v in range(4):
                    tet_label[v] = label[tables.tet_points[parity, t, v]]
                mask = _tet_mask(tet_label)
                for q in range(tables.triangle_count[parity, t, mask]):
                    row = tables.triangles[parity, t, mask, q]
                    u, w = tet_label[row[3]], tet_label[row[4]]
                    if not (wanted[u] or wanted[w]):
                        continue
                    for c in range(3):
                        offset = tables.part_owner[parity, t, row[c], 0]
                        g = h ^ (offset >> 2)
                        entry = slot_entry[g, cell_row[g, j + (offset >> 1 & 1),
                                                       k + (offset & 1)],
                                           tables.part_owner[parity, t, row[c], 1]]
                        own[c] = -1
                        other[c] = -1
                        for e in range(entry >> 3, (entry >> 3) + (entry & 7)):
                            if entry_label[g, e] == u:
                                own[c] = entry_id[g, e]
                            elif entry_label[g, e] == w:
                                other[c] = entry_id[g, e]
                        if (wanted[u] and own[c] < 0) or (wanted[w] and other[c] < 0):
                            return MISSING_VERTEX
                    second, third = (2, 1) if flip else (1, 2)
                    if wanted[u]:
                        f = face_next[u]
                        face_next[u] = f + 1
                        faces[f, 0] = own[0]
                        faces[f, 1] = own[second]
                        faces[f, 2] = own[third]
                    if wanted[w]:
                        f = face_next[w]
                        face_next[w] = f + 1
                        faces[f, 0] = other[0]
                        faces[f, 1] = other[third]
                        faces[f, 2] = other[second]
    return 0
