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
    space : str, optional
        The world space of the vertices (``"RAS"``, ``"LPS"``, ``"physical"``,
        ``"voxel"``), that of the :class:`~mtiso.Volume` extracted; None for an array.
    inside : {"above", "below"}
        Which side of ``level`` the surface encloses (see :func:`mtiso.extract`).
    edge_ids : ndarray of int64, shape (n,), optional
        Global identity of the lattice edge each vertex lies on, when the surface was
        made block-wise (``extract`` does not make them).
    inside_points : int, optional
        How many values of the volume are at or above ``level`` (padding for
        ``closed`` excluded), counted by ``extract`` as it scans them.
    normals : ndarray of float64, shape (n, 3), optional
        Outward unit normal at each vertex from the data gradient (``extract(...,
        normals=True)``); zero where the gradient vanishes. Mesh operations that move or
        drop vertices drop them.
    refined : bool
        Whether the vertices were moved to the tricubic reconstruction's crossings
        (``extract(..., refine=True)``, :mod:`mtiso.refine`).
    """

    vertices: np.ndarray
    faces: np.ndarray
    level: float
    scheme: str
    aux: str
    affine: np.ndarray = field(default_factory=lambda: np.eye(4))
    closed: bool = False
    space: str | None = None
    edge_ids: np.ndarray | None = None
    inside_points: int | None = None
    inside: str = "above"
    normals: np.ndarray | None = None
    refined: bool = False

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
        return self.measures()[1]

    @property
    def volume(self) -> float:
        """Signed enclosed volume by the divergence theorem (world units cubed).

        Exact for a closed, outward-wound mesh; for an open one it depends on the origin.
        Computed relative to the vertex centroid to limit cancellation.
        """
        return self.measures()[0]

    def measures(self) -> tuple[float, float]:
        """``(volume, area)`` in one pass over the faces, with no temporaries of their size."""
        if self.is_empty:
            return 0.0, 0.0
        return _volume_and_area(self.vertices, self.faces)

    def to_trimesh(self):
        """The mesh as a :class:`trimesh.Trimesh` (no processing, vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)


@njit(cache=True, nogil=True)
def _volume_and_area(vertices, faces):
    o0 = o1 = o2 = 0.0  # the vertex centroid, the origin of the volume's cones
    for v in range(vertices.shape[0]):
        o0 += vertices[v, 0]
        o1 += vertices[v, 1]
        o2 += vertices[v, 2]
    n = max(vertices.shape[0], 1)
    return volume_and_area_about(vertices, faces, np.array([o0 / n, o1 / n, o2 / n]))


@njit(cache=True, nogil=True)
def volume_and_area_about(vertices, faces, origin):
    """(signed volume of the cones from ``origin`` to the triangles ``faces``, their
    area): the enclosed volume for a closed mesh; for a piece of one, what adds up with
    the other pieces' about the same origin."""
    o0, o1, o2 = origin[0], origin[1], origin[2]
    six_volume = twice_area = 0.0
    for start in range(0, faces.shape[0], _BLOCK):
        block_volume = block_area = 0.0
        for f in range(start, min(start + _BLOCK, faces.shape[0])):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            a0, a1, a2 = vertices[a, 0] - o0, vertices[a, 1] - o1, vertices[a, 2] - o2
            b0, b1, b2 = vertices[b, 0] - o0, vertices[b, 1] - o1, vertices[b, 2] - o2
            c0, c1, c2 = vertices[c, 0] - o0, vertices[c, 1] - o1, vertices[c, 2] - o2
            block_volume += (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2)
                             + a2 * (b0 * c1 - b1 * c0))  # a . (b x c)
            u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
            w0, w1, w2 = c0 - a0, c1 - a1, c2 - a2
            n0, n1, n2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
            block_area += np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)  # |(b - a) x (c - a)|
        six_volume += block_volume
        twice_area += block_area
    return six_volume / 6.0, 0.5 * twice_area
