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
        from mtiso.kernels.sums import volume_and_area  # here: importing mtiso imports no numba

        return volume_and_area(self.vertices, self.faces)

    def to_trimesh(self):
        """The mesh as a :class:`trimesh.Trimesh` (no processing, vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)
