"""Headerless raw volumes (``.raw``, ``.bin``) and NumPy ``.npy`` arrays."""

from __future__ import annotations

import math
import os

import numpy as np

from mtiso.errors import InputError
from mtiso.io.registry import Loader
from mtiso.io.sizes import check_memory, describe_claim, format_bytes
from mtiso.volume import Volume


def physical_affine(spacing, origin):
    """Index-to-world matrix ``world = spacing * index + origin`` (4, 4)."""
    affine = np.diag([*map(float, spacing), 1.0])
    affine[:3, 3] = origin
    return affine


def _triple(path, name, value, default):
    if value is None:
        return default
    values = tuple(float(v) for v in np.broadcast_to(np.asarray(value, float), (3,)))
    if name == "spacing" and min(values) <= 0:
        raise InputError(path, f"spacing must be positive, got {values}")
    return values


def read_raw(path, *, shape=None, dtype=None, spacing=None, origin=None, byte_order=None,
             header_bytes=None, order=None):
    """Read a headerless raw volume.

    Parameters
    ----------
    path : str
    shape : 3 ints
        Size along the index axes (i, j, k) of ``data[i, j, k]``. Required.
    dtype : str or numpy dtype
        Voxel type, e.g. ``"int16"``. Required.
    spacing : float or 3 floats, default 1
        Voxel size in mm.
    origin : 3 floats, default 0
        World position of voxel (0, 0, 0) in mm.
    byte_order : {"little", "big"}, default "little"
    header_bytes : int, default 0
        Bytes to skip before the voxels.
    order : {"C", "F"}, default "C"
        C: the last index varies fastest on disk; F: the first.

    Returns
    -------
    Volume
        ``space="physical"``, ``affine`` = diag(spacing) + origin.

    Raises
    ------
    InputError
        Missing shape or dtype, bad values, or a file size different from
        ``header_bytes + prod(shape) * itemsize`` ("expected N bytes, got M").
    """
    path = os.fspath(path)
    if shape is None or dtype is None:
        raise InputError(path, "raw input needs --shape and --dtype "
                               "(e.g. --shape 256x256x128 --dtype int16)")
    try:
        shape = tuple(int(n) for n in shape)
    except (TypeError, ValueError):
        raise InputError(path, f"shape must be 3 integers, got {shape!r}") from None
    if len(shape) != 3 or min(shape) < 1:
        raise InputError(path, f"shape must be 3 positive integers, got {shape}")
    try:
        voxel_type = np.dtype(dtype)
    except TypeError:
        raise InputError(path, f"unknown dtype {dtype!r}") from None
    if voxel_type.kind not in "biuf":
        raise InputError(path, f"dtype {voxel_type} is not a scalar number type")
    byte_order = byte_order or "little"
    if byte_order not in ("little", "big"):
        raise InputError(path, f"byte order must be little or big, got {byte_order!r}")
    order = order or "C"
    if order not in ("C", "F"):
        raise InputError(path, f"order must be C or F, got {order!r}")
    header_bytes = int(header_bytes or 0)
    if header_bytes < 0:
        raise InputError(path, f"header bytes must be >= 0, got {header_bytes}")
    voxel_type = voxel_type.newbyteorder("<" if byte_order == "little" else ">")
    voxels = math.prod(shape)  # a Python int: no wrap-around for absurd shapes
    expected = header_bytes + voxels * voxel_type.itemsize
    actual = os.path.getsize(path)
    if actual != expected:
        raise InputError(path, f"expected {expected} bytes ({header_bytes} header + "
                               f"{'x'.join(map(str, shape))} {voxel_type.name}), got {actual}")
    copies = 1 + (order == "F" or not voxel_type.isnative)  # read, then made C and native
    check_memory(path, copies * voxels * voxel_type.itemsize,
                 f"{'x'.join(map(str, shape))} {voxel_type.name} voxels")
    data = np.fromfile(path, dtype=voxel_type, offset=header_bytes).reshape(shape, order=order)
    data = np.ascontiguousarray(data, dtype=voxel_type.newbyteorder("="))
    spacing = _triple(path, "spacing", spacing, (1.0, 1.0, 1.0))
    origin = _triple(path, "origin", origin, (0.0, 0.0, 0.0))
    return Volume(data=data, affine=physical_affine(spacing, origin), space="physical",
                  source=path, format="raw",
                  meta={"byte_order": byte_order, "order": order, "header_bytes": header_bytes})


def sniff_npy(path) -> bool:
    with open(path, "rb") as f:
        return f.read(6) == b"\x93NUMPY"


def read_npy(path, *, spacing=None, origin=None):
    """Read a 3D ``.npy`` array (no pickles) into a physical-space :class:`Volume`.

    Parameters
    ----------
    path : str
    spacing : float or 3 floats, default 1
    origin : 3 floats, default 0
    """
    path = os.fspath(path)
    _check_npy_claim(path)
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as err:  # truncated file, bad header, object arrays
        raise InputError(path, f"cannot read as .npy: {err}") from None
    if data.ndim != 3:
        raise InputError(path, f"not a 3D volume (shape {data.shape})")
    if data.dtype.kind not in "biuf":
        raise InputError(path, f"dtype {data.dtype} is not a scalar number type")
    spacing = _triple(path, "spacing", spacing, (1.0, 1.0, 1.0))
    origin = _triple(path, "origin", origin, (0.0, 0.0, 0.0))
    data = np.ascontiguousarray(data, dtype=data.dtype.newbyteorder("="))
    return Volume(data=data, affine=physical_affine(spacing, origin), space="physical",
                  source=path, format="npy")


def _check_npy_claim(path):
    """Refuse a header whose array the file cannot hold, or this machine cannot."""
    from numpy.lib import format as npy

    readers = {(1, 0): npy.read_array_header_1_0, (2, 0): npy.read_array_header_2_0}
    try:
        with open(path, "rb") as f:
            shape, _, dtype = readers[npy.read_magic(f)](f)
            offset = f.tell()
    except Exception:  # other versions, bad headers: np.load names the problem
        return
    if dtype.hasobject:
        return
    if any(n < 1 for n in shape):
        raise InputError(path, f"the header gives shape {shape}: sizes must be at least 1")
    held = os.path.getsize(path) - offset
    if held < math.prod(shape) * dtype.itemsize:
        raise InputError(path, f"the header claims {describe_claim(shape, dtype)} but the "
                               f"file holds {format_bytes(held)} of data (truncated, or a "
                               f"corrupt header)")
    check_memory(path, math.prod(shape) * dtype.itemsize,
                 f"{'x'.join(map(str, shape))} {dtype.name} voxels")


LOADERS = [
    Loader("raw", (".raw", ".bin"), None, read_raw,
           ("shape", "dtype", "spacing", "origin", "byte_order", "header_bytes", "order")),
    Loader("npy", (".npy",), sniff_npy, read_npy, ("spacing", "origin")),
]
