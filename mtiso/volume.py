"""Volume: voxel data with its index-to-world mapping, and its change of world space
(RAS for NIfTI, LPS for DICOM, physical for raw, voxel for index space)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

SPACES = ("RAS", "LPS", "voxel", "physical")


@dataclass(frozen=True)
class GroundTruth:
    """What is known exactly about the surface in a volume (phantoms know it).

    Parameters
    ----------
    level : float
        The level of the true surface (0 for a phantom's signed distance); the default
        level of a command run on the volume.
    volume, area : float, optional
        The true enclosed volume and area (world units), against which a report
        measures a surface's errors.
    normal : callable, optional
        World points (n, 3) -> outward unit normals (n, 3); a report compares the
        surface's normals with it (else with the volume's gradient).
    """

    level: float
    volume: float | None = None
    area: float | None = None
    normal: Callable | None = None


@dataclass
class Volume:
    """A 3D scalar volume and where it lies in the world.

    Parameters
    ----------
    data : ndarray, shape (n0, n1, n2)
        Voxel values; ``data[i, j, k]`` is the value at lattice point ``(i, j, k)``.
    affine : ndarray, shape (4, 4)
        Index-to-world matrix: ``world = affine @ [i, j, k, 1]``, in millimetres.
    space : str
        The world space of ``affine``: ``"RAS"`` (NIfTI), ``"LPS"`` (DICOM),
        ``"physical"`` (raw data with spacing and origin) or ``"voxel"`` (index space).
    source : str
        Where the data came from (a path or a phantom description), for messages.
    format : str
        Name of the loader that produced it (``"nifti"``, ``"dicom"``, ...).
    meta : dict
        Loader-specific extras (DICOM series UID, phantom name, ...).
    truth : GroundTruth, optional
        The exact surface, when it is known (phantoms).
    """

    data: np.ndarray
    affine: np.ndarray = field(default_factory=lambda: np.eye(4))
    space: str = "voxel"
    source: str = "<array>"
    format: str = "array"
    meta: dict = field(default_factory=dict)
    truth: GroundTruth | None = None

    def __post_init__(self):
        self.affine = np.asarray(self.affine, dtype=np.float64)
        if self.affine.shape != (4, 4):
            raise ValueError(f"affine must be 4x4, got shape {self.affine.shape}")
        if self.space not in SPACES:
            raise ValueError(f"space must be one of {SPACES}, got {self.space!r}")

    @property
    def shape(self) -> tuple:
        return tuple(self.data.shape)

    @property
    def spacing(self) -> tuple:
        """Voxel size along each index axis (length of the affine's columns)."""
        return tuple(float(s) for s in np.linalg.norm(self.affine[:3, :3], axis=0))

    @property
    def voxel_volume(self) -> float:
        return float(abs(np.linalg.det(self.affine[:3, :3])))

# RAS <-> LPS: negate x and y
_FLIP_XY = np.diag([-1.0, -1.0, 1.0, 1.0])


def to_space(volume, space):
    """The same volume with its affine expressed in another world space.

    Parameters
    ----------
    volume : Volume
    space : {"ras", "lps", "voxel", None}
        Case-insensitive. ``None`` keeps the volume's own space. RAS and LPS convert
        into each other; ``voxel`` maps index to index (identity affine). A
        ``physical`` volume (raw/npy: spacing and origin, no orientation) asked for in
        RAS or LPS keeps its coordinates, which are taken to be in that space.

    Returns
    -------
    Volume
        A shallow copy (the data are shared). The normal function of ``truth``
        (world points (n, 3) -> unit normals (n, 3)) is rewritten for the new space.

    Raises
    ------
    ValueError
        An unknown space, or ``voxel`` for a singular affine.
    """
    if space is None:
        return volume
    change, target = space_change(volume.affine, volume.space, space)
    if change is None:
        return volume
    truth = volume.truth
    if truth is not None and truth.normal is not None:
        truth = dataclasses.replace(truth, normal=_normal_in(truth.normal, change))
    return dataclasses.replace(volume, affine=change @ volume.affine, space=target, truth=truth)


def space_change(affine, current, space):
    """(the 4x4 world-to-world matrix, the new space's name) that takes ``affine``,
    whose world space is ``current``, to ``space`` (as :func:`to_space`); the matrix is
    None when nothing changes.

    Raises
    ------
    ValueError
        An unknown space, or ``voxel`` for a singular affine.
    """
    target = {"ras": "RAS", "lps": "LPS", "voxel": "voxel"}.get(str(space).lower())
    if target is None:
        raise ValueError(f"space must be ras, lps or voxel, got {space!r}")
    if target == current:
        return None, target
    if target == "voxel":
        try:
            return np.linalg.inv(affine), target
        except np.linalg.LinAlgError:
            raise ValueError("the affine is singular: there is no voxel space") from None
    if current in ("RAS", "LPS"):
        return _FLIP_XY, target
    return np.eye(4), target  # physical or voxel coordinates, labelled with the space asked


def _normal_in(normal, change):
    """``normal`` (old world) as a function of new-world points: normals are covectors."""
    linear, shift = change[:3, :3], change[:3, 3]
    back = np.linalg.inv(linear)

    def normal_new(points):
        points = np.asarray(points, dtype=np.float64)
        old = (points - shift) @ back.T
        n = np.asarray(normal(old)) @ back
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    return normal_new
