"""Validation of the arguments that extract, extract_block, measure and extract_labels
share: one ``ValueError`` per bad argument, naming it."""

import math
import numbers

import numpy as np

from mtiso.kernels import KERNEL_DTYPES
from mtiso.volume import Volume

# other numeric dtypes are converted (a copy) to the nearest kernel dtype that holds them
_WIDEN = {np.dtype(np.bool_): np.uint8, np.dtype(np.int8): np.int16, np.dtype(np.float16): np.float32}


def unpack_volume(volume, affine):
    """The array, affine and space of ``volume``, a :class:`Volume` or an array."""
    if not isinstance(volume, Volume):
        return volume, affine, None
    if affine is not None:
        raise ValueError("affine must not be given with a Volume: its own affine is used")
    return volume.data, volume.affine, volume.space


def check_volume(volume):
    """``volume`` as an array the kernels read in place: 3D, at least 2x2x2, numeric,
    contiguous, of a kernel dtype (others are converted, a copy)."""
    volume = np.asarray(volume)
    if volume.ndim != 3:
        raise ValueError(f"volume must be 3D, got {volume.ndim}D with shape {volume.shape}")
    if min(volume.shape) < 2:
        raise ValueError(f"volume must be at least 2x2x2, got shape {volume.shape}")
    if volume.dtype in _WIDEN:
        return volume.astype(_WIDEN[volume.dtype])
    if volume.dtype.kind not in "biuf":
        raise ValueError(f"volume must be numeric, got dtype {volume.dtype}")
    if volume.dtype.type not in KERNEL_DTYPES:
        return volume.astype(np.float64)  # wide integers: float64 holds their order
    if not (volume.flags.c_contiguous or volume.flags.f_contiguous):
        return np.ascontiguousarray(volume)
    return volume


def check_level(level):
    """``level`` as a finite float."""
    if isinstance(level, (bool, np.bool_)) or not isinstance(level, (numbers.Real, np.number)):
        raise ValueError(f"level must be a real number, got {level!r}")
    level = float(level)
    if not math.isfinite(level):
        raise ValueError(f"level must be finite, got {level}")
    return level


def spacing_affine(spacing):
    """The diagonal 4x4 affine of 3 positive voxel sizes."""
    try:
        values = [float(s) for s in spacing]
    except (TypeError, ValueError):
        raise ValueError(f"spacing must be 3 positive numbers, got {spacing!r}") from None
    if len(values) != 3 or not all(math.isfinite(s) and s > 0 for s in values):
        raise ValueError(f"spacing must be 3 positive numbers, got {spacing!r}")
    return np.diag(values + [1.0])


def check_affine(affine):
    """``affine`` as a finite, invertible 4x4 float64 matrix with last row [0, 0, 0, 1]."""
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"affine must be a 4x4 matrix, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("affine must be finite")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise ValueError(f"affine's last row must be [0, 0, 0, 1], got {a[3].tolist()}")
    scale = np.abs(a[:3, :3]).max(axis=0)  # per column, so that any voxel size passes
    if not (scale > 0).all() or not abs(np.linalg.det(a[:3, :3] / scale)) > 1e-9:
        raise ValueError("affine is singular (its 3x3 part has determinant 0)")
    return a


def translation(offset):
    """The 4x4 affine that adds ``offset`` to every coordinate."""
    t = np.eye(4)
    t[:3, 3] = offset
    return t


def check_mask(mask, shape):
    """``mask`` (an array-like or a Volume, nonzero inside) as a boolean array of the
    volume's ``shape``."""
    if isinstance(mask, Volume):
        mask = mask.data
    mask = np.asarray(mask)
    if mask.dtype.kind not in "biuf":
        raise ValueError(f"mask must be boolean or numeric, got dtype {mask.dtype}")
    if mask.shape != tuple(shape):
        raise ValueError(f"mask must have the volume's shape {tuple(shape)}, got {mask.shape}")
    return mask if mask.dtype == np.bool_ else mask != 0


def check_count(name, value, *, smallest=1, default=None):
    """``value`` as an int, at least ``smallest`` (``default`` for None); a ValueError
    naming ``name`` for anything else (a bool, a float, a smaller number)."""
    if value is None:
        return default
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or value < smallest:
        kind = "positive" if smallest == 1 else "non-negative" if smallest == 0 else \
            f"at least {smallest}"
        raise ValueError(f"{name} must be a {kind} integer, got {value!r}")
    return int(value)
