"""extract_labels(): one surface per label of a label map, all labels in one pass
(docs/SCHEMES.md, "Label maps")."""

from __future__ import annotations

import functools
import itertools
import numbers
import warnings

import numpy as np

from mtiso.arguments import check_affine, check_volume, spacing_affine, translation, unpack_volume
from mtiso.schemes import canonical_scheme, scheme_tables
from mtiso.schemes.tables import TET_EDGES, marching_table
from mtiso.surface import Surface

CENTROID = 10  # tet parts: 0-5 the midpoints of TET_EDGES, 6 + o the centroid of the face
FACE = 6       # opposite corner o, 10 the tet's centroid
_PART_MEMBERS = np.array([list(e) + [-1, -1] for e in TET_EDGES]
                         + [[v for v in range(4) if v != o] + [-1] for o in range(4)]
                         + [[0, 1, 2, 3]], dtype=np.int64)
_PART_WEIGHT = np.array([6] * 6 + [4] * 4 + [3], dtype=np.int64)  # 12 / number of members
_KEY_SCALE = 24  # vertex keys are 24 times index coordinates (12 times doubled ones)
_MAX_TRIANGLES = 12  # a tet with 4 labels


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
        closed (the map is padded with a copy).

    Returns
    -------
    dict of int to Surface
        Per label, in increasing order: a welded mesh (one vertex per position),
        counter-clockwise seen from outside its region, with ``level`` 0.5 (the level
        of the label's indicator it is, where a tet holds only 2 labels), ``aux``
        ``"labels"`` and ``inside_points`` the label's voxel count.

    Raises
    ------
    ValueError
        For a volume that is not 3D, smaller than 2x2x2, not integer-valued or too big
        to number its vertices, bad labels, an unknown scheme, bad spacing, a bad
        affine, or an affine given with a Volume.
    """
    volume, affine, space = unpack_volume(volume, affine)
    volume = _check_label_map(volume)
    name = canonical_scheme(scheme)
    affine = check_affine(affine) if affine is not None else spacing_affine(spacing)
    present, voxels = _label_counts(volume)
    wanted = _check_labels(labels, present)
    if close:  # the padded map's index 0 is index -1 of the user's
        volume = np.pad(volume, 1)
        affine = affine @ translation(-1.0)
    key_strides = _key_strides(volume.shape)

    a3 = np.ascontiguousarray(affine[:3, :3])
    sides, keys = _label_triangles(volume, name, a3.T @ a3, key_strides)
    if np.linalg.det(a3) < 0:
        keys = keys[:, [0, 2, 1]]
    absent = [label for label in wanted if label not in voxels and not (close and label == 0)]
    if absent:
        warnings.warn(f"labels not in the volume (empty surfaces): "
                      f"{', '.join(str(label) for label in absent)}", UserWarning, stacklevel=2)

    # one vertex per position, numbered in order of position, for all labels at once
    unique, inverse = np.unique(keys.ravel(), return_inverse=True)
    positions = _positions(unique, key_strides, affine)
    corners = inverse.reshape(-1, 3).astype(np.int64)
    # each triangle is label u's as it is and label w's reversed
    side_labels = np.concatenate([sides[:, 0], sides[:, 1]]).astype(np.int64)
    side_corners = np.concatenate([corners, corners[:, [0, 2, 1]]])
    # sorted by label as 16-bit offsets where the labels span fewer than 2^16 values (any
    # real map): numpy's stable sort of 16-bit integers is a radix sort, 9x quicker
    low = int(side_labels.min()) if side_labels.size else 0
    span = int(side_labels.max()) - low if side_labels.size else 0
    order = np.argsort((side_labels - low).astype(np.uint16) if span < 2 ** 16 else side_labels,
                       kind="stable")
    sorted_labels = side_labels[order]
    surfaces = {}
    for label in wanted:
        rows = order[np.searchsorted(sorted_labels, label):
                     np.searchsorted(sorted_labels, label, side="right")]
        vertices, faces = _compacted(positions, side_corners[rows])
        surfaces[label] = Surface(vertices=vertices, faces=faces, level=0.5, scheme=name,
                                  aux="labels", affine=affine, closed=bool(close), space=space,
                                  inside_points=voxels.get(label, 0))
    return surfaces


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


def _label_counts(volume):
    """The labels present (sorted int64) and their voxel counts as a dict."""
    values, counts = np.unique(volume, return_counts=True)
    present = values.astype(np.int64)
    return present, dict(zip(present.tolist(), counts.tolist()))


def _check_labels(labels, present):
    if labels is None:
        return [int(label) for label in present if label != 0]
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


def _key_strides(shape):
    """Strides that number the vertex positions (24 times index coordinates) of a map
    of ``shape`` as single int64 keys."""
    size = [_KEY_SCALE * (n - 1) + 1 for n in shape]
    if size[0] * size[1] * size[2] >= 2 ** 62:
        raise ValueError(f"volume of shape {tuple(shape)} is too big to number its label "
                         "surfaces' vertices")
    return np.array([size[1] * size[2], size[2]], dtype=np.int64)


def _label_triangles(volume, scheme, metric, key_strides):
    from mtiso.kernels import labels as kernel
    from mtiso.kernels.lattice import Lattice, lattice

    tables = _tables(scheme, tuple(metric.ravel().tolist()))
    vol = lattice(volume)
    flat = vol[Lattice._fields.index("u8") + vol.code]  # the field holding the volume's dtype
    return kernel.label_pass(flat, np.array(vol.strides, dtype=np.int64),
                             np.array(vol.shape, dtype=np.int64), *tables, _PART_MEMBERS,
                             _PART_WEIGHT, key_strides)


def _positions(keys, key_strides, affine):
    """World positions of vertex keys (24 times index coordinates as one number)."""
    doubled = np.stack([keys // key_strides[0], keys % key_strides[0] // key_strides[1],
                        keys % key_strides[1]], axis=1) / (_KEY_SCALE / 2)
    vertices = np.empty((len(keys), 3))
    for r in range(3):  # as the kernels map vertices, so that equal points are equal bits
        vertices[:, r] = (affine[r, 0] * doubled[:, 0] + affine[r, 1] * doubled[:, 1]
                          + affine[r, 2] * doubled[:, 2]) * 0.5 + affine[r, 3]
    return vertices


def _compacted(positions, faces):
    """The vertices ``faces`` use (in their order in ``positions``) and the faces
    renumbered to them, in time of the faces alone: a pass over all positions per
    label made maps of many labels slow (500 labels: see benchmarks/bench_labels.py)."""
    used, renumbered = np.unique(faces, return_inverse=True)
    return positions[used], renumbered.reshape(faces.shape)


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
    return (t.used_points, point_corners, point_corner_count, t.tet_points,
            np.ascontiguousarray(t.tets), count, triangles)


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
        kind, ring_edges = marching_table()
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
    points = [corners[_PART_MEMBERS[q][_PART_MEMBERS[q] >= 0]].mean(axis=0)
              for q in range(len(_PART_MEMBERS))]
    for row in rows:
        a, b, c = (points[q] for q in row[:3])
        if np.cross(b - a, c - a) @ (corners[row[4]] - corners[row[3]]) < 0:
            row[1], row[2] = row[2], row[1]
    return rows
