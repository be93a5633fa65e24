"""The label-map pass: separating surfaces of all labels in one pass over the cells
(docs/SCHEMES.md, "Label maps").

Per cell: skip it when its 8 corners share one label (most of a segmentation); else
label the doubled-lattice points it uses (corners as read, auxiliary points by the
vote of ``point_corners``), and per tet look the triangles up by which of its 6 edges
join equal labels. Each triangle is written once, with the labels of the two corners
whose parts it separates (normal from the first's part towards the second's) and the
integer positions of its corners (24 times their index coordinates, as one number):
the caller turns these into one welded surface per label.
"""

import numpy as np

from mtiso.kernels import jit
from mtiso.kernels.lattice import read

_JIT = dict(cache=True, nogil=True)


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


@jit(**_JIT)
def label_pass(values, strides, shape, used_points, point_corners, point_corner_count,
               tet_points, tet_coords, triangle_count, triangles, part_members, part_weight,
               key_strides):
    """Every separating triangle of the label map ``values`` (flat, one dtype, read with
    ``strides``; see :mod:`mtiso.kernels.lattice`), in cell order.

    Tables (built by :mod:`mtiso.labels`): ``point_corners[p, :point_corner_count[p]]``
    the cell corners (numbered ``4x + 2y + z``) whose vote labels local point ``p``;
    ``tet_points`` (2, T, 4) and ``tet_coords`` (2, T, 4, 3) the tets' points;
    ``triangles[parity, t, mask, :triangle_count[parity, t, mask]]`` the triangles of
    tet t when bit e of ``mask`` says the ends of tet edge e share a label, each as
    (3 tet parts, corner u, corner w); part q is ``part_weight[q]`` times the sum of the
    doubled coordinates of the tet corners ``part_members[q]`` (-1 ends the list).

    Returns ``(sides, keys)``: (m, 2) float64 labels of u and w, (m, 3) int64 positions.
    """
    n0, n1, n2 = shape
    s0, s1, s2 = strides
    corner = np.empty(8)
    label = np.empty(27)
    tet_label = np.empty(4)
    doubled = np.empty((4, 3), dtype=np.int64)
    capacity = 1024
    sides = np.empty((capacity, 2))
    keys = np.empty((capacity, 3), dtype=np.int64)
    m = 0
    for i in range(n0 - 1):
        for j in range(n1 - 1):
            for k in range(n2 - 1):
                p = i * s0 + j * s1 + k * s2
                uniform = True
                for c in range(8):
                    corner[c] = read(values, p + (c >> 2) * s0 + (c >> 1 & 1) * s1 + (c & 1) * s2)
                    uniform &= corner[c] == corner[0]
                if uniform:
                    continue
                for u in used_points:
                    label[u] = _vote(corner, point_corners[u], point_corner_count[u])
                parity = (i + j + k) & 1
                for t in range(tet_points.shape[1]):
                    for v in range(4):
                        tet_label[v] = label[tet_points[parity, t, v]]
                    mask = ((tet_label[0] == tet_label[1]) | (tet_label[0] == tet_label[2]) << 1
                            | (tet_label[0] == tet_label[3]) << 2
                            | (tet_label[1] == tet_label[2]) << 3
                            | (tet_label[1] == tet_label[3]) << 4
                            | (tet_label[2] == tet_label[3]) << 5)
                    count = triangle_count[parity, t, mask]
                    if count == 0:
                        continue
                    if m + count > capacity:
                        capacity *= 2
                        grown_sides = np.empty((capacity, 2))
                        grown_sides[:m] = sides[:m]
                        grown_keys = np.empty((capacity, 3), dtype=np.int64)
                        grown_keys[:m] = keys[:m]
                        sides, keys = grown_sides, grown_keys
                    for v in range(4):
                        doubled[v, 0] = 2 * i + tet_coords[parity, t, v, 0]
                        doubled[v, 1] = 2 * j + tet_coords[parity, t, v, 1]
                        doubled[v, 2] = 2 * k + tet_coords[parity, t, v, 2]
                    for r in range(count):
                        row = triangles[parity, t, mask, r]
                        for c in range(3):
                            part = row[c]
                            x = y = z = 0
                            for a in range(4):
                                v = part_members[part, a]
                                if v < 0:
                                    break
                                x += doubled[v, 0]
                                y += doubled[v, 1]
                                z += doubled[v, 2]
                            w = part_weight[part]
                            keys[m, c] = (w * x * key_strides[0] + w * y * key_strides[1]
                                          + w * z)
                        sides[m, 0] = tet_label[row[3]]
                        sides[m, 1] = tet_label[row[4]]
                        m += 1
    return sides[:m].copy(), keys[:m].copy()
