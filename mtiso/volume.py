"""Volume: voxel data with its index-to-world mapping."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SPACES = ("RAS", "LPS", "voxel", "physical")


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
        Loader-specific extras (DICOM series UID, phantom truth, ...).
    """

    data: np.ndarray
    affine: np.ndarray = field(default_factory=lambda: np.eye(4))
    space: str = "voxel"
    source: str = "<array>"
    format: str = "array"
    meta: dict = field(default_factory=dict)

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
