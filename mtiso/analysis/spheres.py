"""Sphere scenes: the test objects of the paper's experiments and of the calibration."""

from __future__ import annotations

import math

import numpy as np

VALUE_TYPES = ("real", "int")


def sphere_volume(radius, *, offset=(0.0, 0.0, 0.0), values="real", int_scale=1.0):
    """A volume holding ``r - distance`` to a sphere's centre, with room around it.

    Parameters
    ----------
    radius : float
        Sphere radius in voxels (>= 0).
    offset : sequence of 3 float
        Sub-voxel position of the centre relative to an even lattice point, each in [0, 1).
    values : {"real", "int"}
        ``"real"``: float32 ``r - d``; ``"int"``: int16 ``round(int_scale * (r - d))``.
    int_scale : float
        Scale of the integer values (> 0).

    Returns
    -------
    data : ndarray, shape (n, n, n)
        float32 or int16; the iso-level is 0 and the border is outside.
    centre : ndarray, shape (3,)
        The sphere centre in index coordinates.
    """
    if not radius >= 0:
        raise ValueError(f"radius must be >= 0, got {radius!r}")
    if values not in VALUE_TYPES:
        raise ValueError(f"values must be one of {VALUE_TYPES}, got {values!r}")
    if not int_scale > 0:
        raise ValueError(f"int_scale must be > 0, got {int_scale!r}")
    offset = np.asarray(offset, dtype=np.float64)
    # even middle index; 2+ voxels of margin beyond the sphere keep the border outside
    half = 2 * (math.ceil(radius / 2) + 2)
    n = 2 * half + 1
    centre = half + offset
    axis = np.arange(n, dtype=np.float64)
    d2 = ((axis - centre[0])[:, None, None] ** 2 + (axis - centre[1])[None, :, None] ** 2
          + (axis - centre[2])[None, None, :] ** 2)
    signed = radius - np.sqrt(d2)
    if values == "real":
        return signed.astype(np.float32), centre
    scaled = np.clip(np.rint(int_scale * signed), -32768, 32767)
    return scaled.astype(np.int16), centre


def sphere_truth(radius):
    """True volume and area of a sphere: ``(4/3 pi r^3, 4 pi r^2)``."""
    return 4.0 / 3.0 * math.pi * radius ** 3, 4.0 * math.pi * radius ** 2
