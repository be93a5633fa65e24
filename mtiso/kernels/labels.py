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
def _corner_case(ring, sa, sb, j, k, e1, e2, corner):
    """Read the labels of the 8 corners of the owner cell (j, k) between ring slots
    ``sa`` and ``sb`` (virtual axes repeat the lower face) into ``corner``; return the
    cell's two-label case (negative for more labels) and its label other than corner
    0's. Called with the kernels' own work arrays only: an inlined function given an
    argument of the kernel takes a reference to it (atomic) at every call. No branch
    on the labels: the corners' pattern is not predictable."""
    first = ring[sa, j, k]
    case = 0
    low = np.int32(2 ** 31 - 1)  # the smallest and largest labels other than first
    high = np.int32(-1)
    for c in range(8):
        value = ring[sb if c >> 2 else sa, j + (c >> 1 & 1) * e1, k + (c & 1) * e2]
        corner[c] = value
        same = value == first
        case |= same << c
        low = min(low, low if same else value)
        high = max(high, high if same else value)
    if low != high:
        return -1, low
    return case | (first < low) << 8, low


@jit(inline="always")
def _tet_mask(tet_label):
    """Bit e set where the ends of tet edge e (mtiso.schemes.tables.TET_EDGES) agree."""
    return ((tet_label[0] == tet_label[1]) | (tet_label[0] == tet_label[2]) << 1
            | (tet_label[0] == tet_label[3]) << 2 | (tet_label[1] == tet_label[2]) << 3
            | (tet_label[1] == tet_label[3]) << 4 | (tet_label[2] == tet_label[3]) << 5)


@jit(**_JIT)
def _general_cell(corner, parity, virtual, tables, label, slot_list, triangles, h, base):
    """A cell whose corners carry 3 or more labels (rare): its points' labels into
    ``label``, the slots it owns that some surface passes through into ``slot_list``
    (slot, number of labels, the labels: for an edge midpoint, its first member's
    first) and, for a real cell, its triangles into ``triangles[h, base:]`` (per corner
    its owner offset, slot and 0 or 1: the side of label u among an edge midpoint's
    two, -1 for a centroid; then labels u and w: wound outward for u). Returns the
    numbers of slots and triangles. Inlined helpers are written out: each call of one
    with array arguments takes references to them (atomic), most of the time here."""
    members = tables.slot_members
    for n in range(tables.used_points.size):  # the points' labels: votes of corners
        u = tables.used_points[n]
        count = tables.point_corner_count[u]
        best = corner[tables.point_corners[u, 0]]
        best_count = 0
        for a in range(count if count > 1 else 0):  # the most frequent, ties to the smaller
            value = corner[tables.point_corners[u, a]]
            votes = 0
            for b in range(count):
                votes += corner[tables.point_corners[u, b]] == value
            if votes > best_count or (votes == best_count and value < best):
                best, best_count = value, votes
        label[u] = best
    n_slots = 0
    for s in range(tables.slot_count[parity]):
        if virtual & ~tables.slot_zero_axes[parity, s]:
            continue
        # the labels whose surfaces pass through the slot's vertex: an edge midpoint's
        # ends' when they differ, a face centroid's 3 corners' when they do, a tet
        # centroid's corners' when there are 3 or 4
        n = 0
        for q in range(4):
            if members[parity, s, q] < 0:
                break
            value = label[members[parity, s, q]]
            new = True
            for r in range(n):
                new &= slot_list[n_slots, 2 + r] != value
            if new:
                slot_list[n_slots, 2 + n] = value
                n += 1
        size = 2 if members[parity, s, 2] < 0 else 3 if members[parity, s, 3] < 0 else 4
        if n == size or (size == 4 and n == 3):
            slot_list[n_slots, 0] = s
            slot_list[n_slots, 1] = n
            n_slots += 1
    n_triangles = 0
    if virtual:
        return n_slots, n_triangles
    for t in range(tables.tet_points.shape[1]):
        a = label[tables.tet_points[parity, t, 0]]
        b = label[tables.tet_points[parity, t, 1]]
        c = label[tables.tet_points[parity, t, 2]]
        d = label[tables.tet_points[parity, t, 3]]
        mask = ((a == b) | (a == c) << 1 | (a == d) << 2 | (b == c) << 3 | (b == d) << 4
                | (c == d) << 5)
        for q in range(tables.triangle_count[parity, t, mask]):
            row = base + n_triangles
            u = label[tables.tet_points[parity, t, tables.triangles[parity, t, mask, q, 3]]]
            w = label[tables.tet_points[parity, t, tables.triangles[parity, t, mask, q, 4]]]
            for v in range(3):
                part = tables.triangles[parity, t, mask, q, v]
                triangles[h, row, 3 * v] = tables.part_owner[parity, t, part, 0]
                triangles[h, row, 3 * v + 1] = tables.part_owner[parity, t, part, 1]
                side = -1
                if part < 6:  # an edge midpoint: on the surfaces of its ends' labels
                    side = 0 if label[tables.part_owner[parity, t, part, 2]] == u else 1
                triangles[h, row, 3 * v + 2] = side
            triangles[h, row, 9] = u
            triangles[h, row, 10] = w
            n_triangles += 1
    return n_slots, n_triangles


@jit(**_JIT)
def count_labels(vol, pad, low, first, last, tables, counts, layer_counts):
    """Count owner layers ``first <= i < last`` of the map (the Lattice ``vol`` padded by
    ``pad``; label index = value - ``low``): ``counts[0, L]`` the vertices of label L's
    surface these layers own, ``counts[1, L]`` its triangles in them, ``counts[2, L]``
    its voxels in lattice layers first..last-1 of the map; ``layer_counts[i]`` the
    active cells of layer i, the vertices at centroids they own on all surfaces (with a
    label each) and the triangles of those with 3 or more labels. Returns those
    cells (``j * m2 + k``, m2 the padded lattice's axis-2 length) of all the layers, in
    order."""
    two_counts = tables.two_counts  # a local: see _corner_case
    n0, m1, m2 = vol.shape[0] + 2 * pad, vol.shape[1] + 2 * pad, vol.shape[2] + 2 * pad
    ring = np.empty((3, m1, m2), dtype=np.int32)
    held = np.full(3, -1, dtype=np.int64)
    corner = np.empty(8, dtype=np.int32)
    label = np.empty(27, dtype=np.int32)
    slot_list = np.empty((tables.slot_members.shape[1], 6), dtype=np.int64)
    triangle_list = np.empty((1, tables.tet_points.shape[1] * 12, 11), dtype=np.int64)
    layer_cells = np.empty(m1 * m2, dtype=np.int32)
    found = np.empty(1024, dtype=np.int32)
    n_found = 0
    for i in range(first, last):
        top = i + 1 if i < n0 - 1 else i
        sa = _ring_layer(vol, i, pad, low, ring, held)
        sb = _ring_layer(vol, top, pad, low, ring, held)
        if 0 <= i - pad < vol.shape[0]:  # a layer of the map's own: its voxels, by runs
            for j in range(vol.shape[1]):  # (one add per voxel waits for the last one)
                row = ring[sa, j + pad, pad:pad + vol.shape[2]]
                value = row[0]
                start = 0
                for k in range(1, row.size):
                    if row[k] != value:
                        counts[2, value] += k - start
                        value = row[k]
                        start = k
                counts[2, value] += row.size - start
        n = _active_cells(ring[sa], ring[sb], layer_cells)
        if n_found + n > found.size:
            grown = np.empty(max(2 * found.size, n_found + n), dtype=np.int32)
            for r in range(n_found):
                grown[r] = found[r]
            found = grown
        e0 = 1 if i < n0 - 1 else 0
        n_entries = 0
        n_general = 0
        for r in range(n):
            cell = layer_cells[r]
            found[n_found + r] = cell
            j = cell // m2
            k = cell % m2
            e1 = 1 if j < m1 - 1 else 0
            e2 = 1 if k < m2 - 1 else 0
            virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
            parity = (i + j + k) & 1
            case, second = _corner_case(ring, sa, sb, j, k, e1, e2, corner)
            if case >= 0:  # two labels: a lookup
                n_vertices = two_counts[parity, virtual, case, 0]
                n_faces = two_counts[parity, virtual, case, 1]
                counts[0, corner[0]] += n_vertices
                counts[0, second] += n_vertices
                counts[1, corner[0]] += n_faces
                counts[1, second] += n_faces
                continue
            n_slots, n_triangles = _general_cell(corner, parity, virtual, tables, label,
                                                 slot_list, triangle_list, 0, 0)
            n_general += n_triangles
            for q in range(n_slots):
                for u in range(slot_list[q, 1]):
                    counts[0, slot_list[q, 2 + u]] += 1
                if slot_list[q, 1] > 2:
                    n_entries += slot_list[q, 1]
            for q in range(n_triangles):
                counts[1, triangle_list[0, q, 9]] += 1
                counts[1, triangle_list[0, q, 10]] += 1
        layer_counts[i, 0] = n
        layer_counts[i, 1] = n_entries
        layer_counts[i, 2] = n_general
        n_found += n
    return found[:n_found].copy()


@jit(**_JIT)
def emit_labels(vol, pad, low, first, last, tables, cells, first_cell, max_active,
                max_entries, max_general, vertex_next, vertex_base, face_next, wanted, affine3,
                flip, vertices, faces):
    """Write the surfaces of the ``wanted`` labels in owner layers ``first <= i < last``
    (arguments as ``count_labels``; ``cells`` all layers' active cells, layer i's from
    ``first_cell[i]``, at most ``max_active`` cells, ``max_entries`` centroid vertices
    on all surfaces and ``max_general`` triangles of cells with more labels in a
    layer).

    Label L's next vertex of these layers goes to row ``vertex_next[L]`` of ``vertices``
    (mapped by ``affine3``, (3, 4)), numbered from ``vertex_base[L]`` in its faces; its
    next triangle goes to row ``face_next[L]`` of ``faces``, counter-clockwise seen from
    outside (reversed with ``flip``). These arrays are advanced. The chunk numbers the
    vertices of layer ``last`` too, for its triangles, without writing them: the numbers
    go on from its own, where the next chunk's start. Returns 0, or a problem of
    EMIT_PROBLEMS.
    """
    two_slots, two_triangles = tables.two_slots, tables.two_triangles  # locals: see
    two_counts, slot_position = tables.two_counts, tables.slot_position  # _corner_case
    n0, m1, m2 = vol.shape[0] + 2 * pad, vol.shape[1] + 2 * pad, vol.shape[2] + 2 * pad
    n_slots = tables.slot_members.shape[1]
    ring = np.empty((3, m1, m2), dtype=np.int32)
    held = np.full(3, -1, dtype=np.int64)
    corner = np.empty(8, dtype=np.int32)
    label = np.empty(27, dtype=np.int32)
    slot_list = np.empty((n_slots, 6), dtype=np.int64)
    # the triangles of the cells with more labels, by layer, as _general_cell makes them
    general = np.empty((2, max(max_general, 1), 11), dtype=np.int64)
    own = np.empty(3, dtype=np.int64)
    position = np.empty(3)  # a slot's vertex, the same on all its surfaces
    other = np.empty(3, dtype=np.int64)
    owners = np.empty(8, dtype=np.int64)
    # per owner layer (x & 1): each active cell's row, its two-label case (negative: more
    # labels), its two labels (with two) and per slot its vertex numbers: for an edge
    # midpoint on the surfaces of its first and second member's labels (-1 where not
    # wanted), for a centroid the first of its entries (label, number) and their count
    rows = max(max_active, 1)
    cell_row = np.empty((2, m1, m2), dtype=np.int32)
    cell_case = np.empty((2, rows), dtype=np.int32)
    cell_general = np.empty((2, rows, 2), dtype=np.int64)  # first and number in general
    cell_label = np.empty((2, rows, 2), dtype=np.int32)
    n_edges = 0  # the first slots are edge midpoints: their numbers apart, in one line
    for s in range(tables.slot_count[0]):  # of cache a cell
        n_edges += tables.slot_members[0, s, 2] < 0
    edge_ids = np.empty((2, rows, n_edges, 2), dtype=np.int32)
    centroid_entries = np.empty((2, rows, n_slots - n_edges, 2), dtype=np.int32)
    entry_label = np.empty((2, max(max_entries, 1)), dtype=np.int32)
    entry_id = np.empty((2, max(max_entries, 1)), dtype=np.int32)
    for x in range(first, min(last + 1, n0)):
        # number owner layer x (layer ``last``, the next chunk's, unwritten)
        h = x & 1
        write = x < last
        top = x + 1 if x < n0 - 1 else x
        sa = _ring_layer(vol, x, pad, low, ring, held)
        sb = _ring_layer(vol, top, pad, low, ring, held)
        e0 = 1 if x < n0 - 1 else 0
        start = first_cell[x]
        n_entries = 0
        n_general = 0
        for r in range(first_cell[x + 1] - start):
            cell = cells[start + r]
            j = cell // m2
            k = cell % m2
            cell_row[h, j, k] = r
            e1 = 1 if j < m1 - 1 else 0
            e2 = 1 if k < m2 - 1 else 0
            virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
            parity = (x + j + k) & 1
            case, second = _corner_case(ring, sa, sb, j, k, e1, e2, corner)
            cell_case[h, r] = case
            if case >= 0:  # two labels: the cut edges of its case
                cell_label[h, r, 0] = corner[0]
                cell_label[h, r, 1] = second
                n_list = 0
                for q in range(two_slots.shape[2]):
                    s = two_slots[parity, case, q, 0]
                    if s < 0:
                        break
                    if virtual & ~tables.slot_zero_axes[parity, s]:
                        continue
                    slot_list[n_list, 0] = s
                    slot_list[n_list, 1] = 2
                    first_is_a = two_slots[parity, case, q, 1]
                    slot_list[n_list, 2] = corner[0] if first_is_a else second
                    slot_list[n_list, 3] = second if first_is_a else corner[0]
                    n_list += 1
            else:
                n_list, n_triangles = _general_cell(corner, parity, virtual, tables, label,
                                                    slot_list, general, h, n_general)
                cell_general[h, r, 0] = n_general
                cell_general[h, r, 1] = n_triangles
                n_general += n_triangles
            for q in range(n_list):
                s = slot_list[q, 0]
                n_users = slot_list[q, 1]
                if n_users > 2:
                    centroid_entries[h, r, s - n_edges, 0] = n_entries
                    centroid_entries[h, r, s - n_edges, 1] = n_users
                if write:  # doubled coordinates, mapped as the kernels map them
                    d0 = (24 * x + slot_position[parity, s, 0]) / 12.0
                    d1 = (24 * j + slot_position[parity, s, 1]) / 12.0
                    d2 = (24 * k + slot_position[parity, s, 2]) / 12.0
                    for a in range(3):
                        position[a] = ((affine3[a, 0] * d0 + affine3[a, 1] * d1
                                        + affine3[a, 2] * d2) * 0.5 + affine3[a, 3])
                for u in range(n_users):
                    user = slot_list[q, 2 + u]
                    number = -1
                    if wanted[user]:
                        row = vertex_next[user]
                        vertex_next[user] = row + 1
                        number = row - vertex_base[user]
                        if write:
                            for a in range(3):
                                vertices[row, a] = position[a]
                    if n_users > 2:
                        entry_label[h, n_entries] = user
                        entry_id[h, n_entries] = number
                        n_entries += 1
                    else:
                        edge_ids[h, r, s, u] = number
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
            case = cell_case[h, r]
            for offset in range(8):  # the rows of the cells that own its vertices
                owners[offset] = cell_row[h ^ (offset >> 2), j + (offset >> 1 & 1),
                                          k + (offset & 1)]
            if case >= 0:  # two labels: a lookup, every corner an edge midpoint
                first_label, second_label = cell_label[h, r, 0], cell_label[h, r, 1]
                n_triangles = two_counts[parity, 0, case, 1]
            else:
                n_triangles = cell_general[h, r, 1]
            # no calls with array arguments from here on: each would take references
            # (atomic) to them, which took most of the time
            for q in range(n_triangles):
                if case >= 0:
                    outward = two_triangles[parity, case, q, 9]
                    u = first_label if outward else second_label
                    w = second_label if outward else first_label
                else:
                    row = cell_general[h, r, 0] + q
                    u, w = general[h, row, 9], general[h, row, 10]
                    if not (wanted[u] or wanted[w]):
                        continue
                for c in range(3):  # the corner's vertex numbers on both surfaces
                    if case >= 0:
                        offset = two_triangles[parity, case, q, 3 * c]
                        s = two_triangles[parity, case, q, 3 * c + 1]
                        side = two_triangles[parity, case, q, 3 * c + 2] ^ (1 - outward)
                    else:
                        offset = general[h, row, 3 * c]
                        s = general[h, row, 3 * c + 1]
                        side = general[h, row, 3 * c + 2]
                    g = h ^ (offset >> 2)
                    owner = owners[offset]
                    if side >= 0:  # an edge midpoint
                        own[c] = edge_ids[g, owner, s, side]
                        other[c] = edge_ids[g, owner, s, side ^ 1]
                        continue
                    own[c] = other[c] = -1
                    begin = centroid_entries[g, owner, s - n_edges, 0]
                    for e in range(begin, begin + centroid_entries[g, owner, s - n_edges, 1]):
                        if entry_label[g, e] == u:
                            own[c] = entry_id[g, e]
                        elif entry_label[g, e] == w:
                            other[c] = entry_id[g, e]
                second, third = (2, 1) if flip else (1, 2)
                if wanted[u]:
                    if min(own[0], min(own[1], own[2])) < 0:
                        return MISSING_VERTEX
                    f = face_next[u]
                    face_next[u] = f + 1
                    faces[f, 0] = own[0]
                    faces[f, 1] = own[second]
                    faces[f, 2] = own[third]
                if wanted[w]:
                    if min(other[0], min(other[1], other[2])) < 0:
                        return MISSING_VERTEX
                    f = face_next[w]
                    face_next[w] = f + 1
                    faces[f, 0] = other[0]
                    faces[f, 1] = other[third]
                    faces[f, 2] = other[second]
    return 0
