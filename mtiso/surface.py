"""Surface: a welded, indexed triangle mesh and its measures."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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

    def _corners(self):
        v = self.vertices
        f = self.faces
        return v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]

    @property
    def area(self) -> float:
        """Total triangle area (world units squared)."""
        if self.is_empty:
            return 0.0
        a, b, c = self._corners()
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    @property
    def volume(self) -> float:
        """Signed enclosed volume by the divergence theorem (world units cubed).

        Exact for a closed, outward-wound mesh; for an open one it depends on the origin.
        Computed relative to the vertex centroid to limit cancellation.
        """
        if self.is_empty:
            return 0.0
        origin = self.vertices.mean(axis=0)
        a, b, c = (x - origin for x in self._corners())
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    def to_trimesh(self):
        """The mesh as a :class:`trimesh.Trimesh` (no processing, vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)
