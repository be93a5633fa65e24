"""A small marching-triangles contourer: the 2D analogue of the schemes (SCHEMES.md).

Square cells of an image are split into triangles (``2e``, ``2o``: by the diagonal
joining the cell's two even / odd corners; ``4``: four triangles around the centre,
valued as the mean of the 4 corners). Inside is ``value >= level``; a crossing on an
edge is interpolated from its inside endpoint; segments are oriented with the inside
on their left, so the contour's shoelace sum is the enclosed area.
"""

from __future__ import annotations

import numpy as np

SCHEMES_2D = ("2e", "2o", "4")

# corners of a cell by local offset, in counter-clockwise order from (0, 0)
_C00, _C10, _C11, _C01 = (0, 0), (1, 0), (1, 1), (0, 1)


def _triangles(scheme, cell_parity):
    """Counter-clockwise triangles of a cell as lists of local points (x, y); 'C' = centre."""
    if scheme == "4":
        return [(_C00, _C10, "C"), (_C10, _C11, "C"), (_C11, _C01, "C"), (_C01, _C00, "C")]
    # cell (i, j) with i + j even has even corners (0,0), (1,1); odd cells the other two
    use_main_diagonal = (cell_parity == 0) == (scheme == "2e")
    if use_main_diagonal:
        return [(_C00, _C10, _C11), (_C00, _C11, _C01)]
    return [(_C00, _C10, _C01), (_C10, _C11, _C01)]


def contour_segments(image, level, scheme):
    """The oriented contour segments of ``image == level``.

    Parameters
    ----------
    image : ndarray, shape (n0, n1)
        Value ``image[i, j]`` at point ``(i, j)``.
    level : float
    scheme : {"2e", "2o", "4"}

    Returns
    -------
    ndarray, shape (s, 2, 2)
        Segment start and end points; the inside is on the left of each segment.
    """
    if scheme not in SCHEMES_2D:
        raise ValueError(f"scheme must be one of {SCHEMES_2D}, got {scheme!r}")
    image = np.asarray(image, dtype=np.float64)
    segments = []
    for i in range(image.shape[0] - 1):
        for j in range(image.shape[1] - 1):
            corners = image[i:i + 2, j:j + 2]
            if (corners >= level).all() or (corners < level).all():
                continue
            for tri in _triangles(scheme, (i + j) % 2):
                points, values = [], []
                for p in tri:
                    if p == "C":
                        points.append((i + 0.5, j + 0.5))
                        values.append(corners.mean())
                    else:
                        points.append((i + p[0], j + p[1]))
                        values.append(corners[p[0], p[1]])
                segment = _triangle_segment(np.array(points), np.array(values), level)
                if segment is not None:
                    segments.append(segment)
    return np.array(segments).reshape(-1, 2, 2)


def _crossing(points, values, a, b, level):
    """Where edge (a inside, b outside) meets the level, from the inside endpoint."""
    t = (level - values[a]) / (values[b] - values[a])
    return points[a] + t * (points[b] - points[a])


def _triangle_segment(points, values, level):
    inside = values >= level
    n_in = int(inside.sum())
    if n_in in (0, 3):
        return None
    # rotate so the lone vertex (inside for 1, outside for 2) comes first: a, b, c CCW
    lone = int(np.flatnonzero(inside if n_in == 1 else ~inside)[0])
    a, b, c = lone, (lone + 1) % 3, (lone + 2) % 3
    if n_in == 1:  # inside region a, P_ab, P_ac: its contour runs P_ab -> P_ac
        return _crossing(points, values, a, b, level), _crossing(points, values, a, c, level)
    # a outside: inside region b, c, P_ca, P_ab: its contour runs P_ca -> P_ab
    return _crossing(points, values, c, a, level), _crossing(points, values, b, a, level)


def contour_measures(image, level, scheme):
    """Enclosed area and length of the contour (shoelace over the oriented segments)."""
    seg = contour_segments(image, level, scheme)
    start, end = seg[:, 0], seg[:, 1]
    area = 0.5 * float(np.sum(start[:, 0] * end[:, 1] - end[:, 0] * start[:, 1]))
    return area, float(np.linalg.norm(end - start, axis=1).sum())
