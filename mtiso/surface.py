"""Surface: a welded, indexed triangle mesh and its measures."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

_BLOCK = 4096  # faces summed apart before they join the total, to keep rounding pairwise-like


@dataclass(eq=False)
class Surface:
    """An isosurface extracted from a volume.

    Attributes
    ----------
    vertices : ndarray of float64, shape (n, 3)
        Vertex positions in world coordinates (index space mapped by the affine).
    faces : ndarray of int64, shape (m, 3)
        Triangles as vertex indices, counter-clockwise seen from outside
        (normals point from values >= level towards values < level).
    level : float
        The iso-level.
    scheme, aux : str
        Canonical scheme name and auxiliary-point rule used.
    affine : ndarray, shape (4, 4)
        The index-to-world matrix the vertices were mapped with.
    closed : bool
        Whether the surface was closed at the volume border (``close=True``).
    edge_ids : ndarray of int64, shape (n,), optional
        Global identity of the lattice edge each vertex lies on, when the surface was
        made block-wise (``extract`` does not make them).
    inside_points : int, optional
        How many values of the volume are at or above ``level`` (padding for
        ``closed`` excluded), counted by ``extract`` as it scans them.
    """

    vertices: np.ndarray
    faces: np.ndarray
    level: float
    scheme: str
    aux: str
    affine: np.ndarray = field(default_factory=lambda: np.eye(4))
    closed: bool = False
    edge_ids: np.ndarray | None = None
    inside_points: int | None = None

    def __len__(self) -> int:
        return len(self.faces)

    @property
    def is_empty(self) -> bool:
        return len(self.faces) == 0

    @property
    def spacing(self) -> tuple:
        return tuple(float(s) for s in np.linalg.norm(self.affine[:3, :3], axis=0))

    @property
    def area(self) -> float:
        """Total triangle area (world units squared)."""
        return _area_and_volume(self.vertices, self.faces)[0] if len(self.faces) else 0.0

    @property
    def volume(self) -> float:
        """Signed enclosed volume by the divergence theorem (world units cubed).

        Exact for a closed, outward-wound mesh; for an open one it depends on the origin.
        Computed relative to the vertex centroid to limit cancellation.
        """
        return _area_and_volume(self.vertices, self.faces)[1] if len(self.faces) else 0.0

    def to_trimesh(self):
        """The mesh as a :class:`trimesh.Trimesh` (no processing, vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)


@njit(cache=True, nogil=True)
def _area_and_volume(vertices, faces):
    """Area and signed volume of a mesh in one pass, with no temporaries of its size."""
    origin = np.zeros(3)
    for v in range(vertices.shape[0]):
        for x in range(3):
            origin[x] += vertices[v, x]
    origin /= max(vertices.shape[0], 1)
    p = np.empty((3, 3))  # the face's corners relative to the origin
    area = volume = 0.0
    for start in range(0, faces.shape[0], _BLOCK):
        block_area = block_volume = 0.0
        for f in range(start, min(start + _BLOCK, faces.shape[0])):
            for c in range(3):
                for x in range(3):
                    p[c, x] = vertices[faces[f, c], x] - origin[x]
            (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = p[0], p[1], p[2]
            u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
            w0, w1, w2 = c0 - a0, c1 - a1, c2 - a2
            n0, n1, n2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
            block_area += np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)  # |(b - a) x (c - a)|
            block_volume += (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2)
                             + a2 * (b0 * c1 - b1 * c0))  # a . (b x c)
        area += block_area
        volume += block_volume
    return 0.5 * area, volume / 6.0
