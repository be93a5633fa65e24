"""NIfTI-1/2 (``.nii``, ``.nii.gz``) and MGH (``.mgz``) volumes via nibabel."""

from __future__ import annotations

import gzip
import os
import struct

import numpy as np

from mtiso.errors import InputError
from mtiso.volume import Volume

_NIFTI_MAGIC = (b"n+1\0", b"ni1\0", b"n+2\0", b"ni2\0")


def _head(path, size):
    with open(path, "rb") as f:
        start = f.read(2)
    opener = gzip.open if start == b"\x1f\x8b" else open
    try:
        with opener(path, "rb") as f:
            return f.read(size)
    except (OSError, EOFError):
        return b""


def sniff_nifti(path) -> bool:
    """True when the (possibly gzipped) file starts with a NIfTI-1 or NIfTI-2 header."""
    head = _head(path, 540)
    if len(head) >= 348 and head[344:348] in _NIFTI_MAGIC[:2]:
        return True
    return len(head) >= 540 and head[4:8] in _NIFTI_MAGIC[2:]


def sniff_mgh(path) -> bool:
    """True when the (possibly gzipped) file starts like an MGH header (version 1)."""
    head = _head(path, 4)
    return len(head) == 4 and struct.unpack(">i", head)[0] == 1


def read_nifti(path, *, volume_index=None):
    """Read a NIfTI or MGH file into a RAS :class:`Volume`.

    Parameters
    ----------
    path : str
    volume_index : int, optional
        Which volume of a 4D image (required when there are several).

    Returns
    -------
    Volume
        ``data`` (n0, n1, n2) with scl_slope/scl_inter applied (integer data without
        scaling stay integer), ``affine`` from the sform, else the qform (nibabel's
        choice), ``space="RAS"``; ``meta`` holds ``"affine_source"`` and the 4D
        ``"volume_index"`` / ``"volumes"``.
    """
    import nibabel as nib

    path = os.fspath(path)
    try:
        image = nib.load(path)
    except Exception as err:  # nibabel raises many types for corrupt headers
        raise InputError(path, f"cannot read as NIfTI/MGH: {_reason(err)}") from None
    shape = image.shape
    meta = {}
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) == 4:
        if volume_index is None:
            raise InputError(path, f"4D image with {shape[3]} volumes: choose one with "
                                   f"--volume-index 0..{shape[3] - 1}")
        if not 0 <= volume_index < shape[3]:
            raise InputError(path, f"volume index {volume_index} out of range "
                                   f"0..{shape[3] - 1}")
        meta.update(volume_index=int(volume_index), volumes=int(shape[3]))
    elif len(shape) != 3:
        raise InputError(path, f"not a 3D volume (shape {image.shape})")
    elif volume_index is not None and len(image.shape) == 3:
        raise InputError(path, f"3D image: --volume-index {volume_index} applies only to "
                               f"4D images")
    elif volume_index not in (None, 0):
        raise InputError(path, f"volume index {volume_index} out of range 0..0")
    try:
        if len(shape) == 4:
            data = np.asanyarray(image.dataobj[..., int(volume_index)])
        else:
            data = np.asanyarray(image.dataobj).reshape(shape)
        if _is_scaled(image) and image.get_data_dtype() != np.float64:
            data = data.astype(np.float32)  # like rescaled DICOM; float32 holds int16 * slope
    except Exception as err:  # truncated data, bad compression stream
        raise InputError(path, f"cannot read the voxel data (truncated or corrupt?): "
                               f"{_reason(err)}") from None
    if data.dtype.kind not in "biuf":
        raise InputError(path, f"voxel type {data.dtype} is not a scalar number")
    header = image.header
    if hasattr(header, "get_sform"):
        _, sform_code = header.get_sform(coded=True)
        _, qform_code = header.get_qform(coded=True)
        meta["affine_source"] = ("sform" if sform_code else "qform" if qform_code
                                 else "none (pixdim only)")
    data = data.astype(data.dtype.newbyteorder("="), copy=False)
    if not (data.flags.c_contiguous or data.flags.f_contiguous):
        data = np.ascontiguousarray(data)  # NIfTI is Fortran order: kept, extract reads it
    return Volume(data=data, affine=np.asarray(image.affine, float),
                  space="RAS", source=path, format="nifti" if "nifti" in
                  type(image).__name__.lower() else "mgh", meta=meta)


def _is_scaled(image):
    # nibabel moves scl_slope/scl_inter from the header into the array proxy on load
    slope = getattr(image.dataobj, "slope", 1.0)
    inter = getattr(image.dataobj, "inter", 0.0)
    return slope != 1.0 or inter != 0.0


def _reason(err):
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


from mtiso.io import Loader  # noqa: E402

LOADERS = [
    Loader("nifti", (".nii", ".nii.gz", ".hdr"), sniff_nifti, read_nifti, ("volume_index",)),
    Loader("mgh", (".mgz", ".mgh"), sniff_mgh, read_nifti, ("volume_index",)),
]
