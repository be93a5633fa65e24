"""The formats of 3D Slicer and ITK: NRRD (``.nrrd``, ``.nhdr``, Slicer's ``.seg.nrrd``)
through pynrrd, and MetaImage (``.mha``, ``.mhd``) through SimpleITK (extra ``itk``).

Both state a physical space: NRRD's ``space`` field (Slicer writes
``left-posterior-superior``), MetaImage's is ITK's, LPS. The affine maps array index
(i, j, k) along the file's axes, fastest first, to that space in mm: its columns are
NRRD's ``space directions`` (MetaImage: direction x spacing), its last column the origin.
"""

from __future__ import annotations

import os

import numpy as np

from mtiso.errors import InputError, SeveralVolumesError
from mtiso.io.registry import Loader
from mtiso.volume import Volume

_NRRD_SPACES = {"left-posterior-superior": "LPS", "lps": "LPS",
                "right-anterior-superior": "RAS", "ras": "RAS"}


def _head(path, size):
    with open(path, "rb") as f:
        return f.read(size)


def sniff_nrrd(path) -> bool:
    """True for a NRRD file or detached header (magic ``NRRD000N``)."""
    head = _head(path, 8)
    return head[:4] == b"NRRD" and head[4:7].isdigit()


def sniff_metaimage(path) -> bool:
    """True for a MetaImage header (``ObjectType = Image`` or ``NDims = `` first)."""
    head = _head(path, 64).lstrip()
    return head.startswith((b"ObjectType", b"NDims"))


def _select(path, data, spatial, volume_index):
    """The 3D volume of ``data`` (axes: ``spatial`` flags); a 4D file's non-spatial axis
    (components, time, or Slicer's segment layers) is chosen by ``volume_index``."""
    if data.ndim == 3 and all(spatial):
        if volume_index not in (None, 0):
            raise InputError(path, f"3D image: --volume-index {volume_index} applies only to "
                                   f"4D images")
        return data, {}
    if data.ndim != 4 or sum(spatial) != 3:
        raise InputError(path, f"not a 3D volume (shape {data.shape}, {sum(spatial)} spatial "
                               f"axes)")
    axis = spatial.index(False)
    count = data.shape[axis]
    if volume_index is None and count > 1:
        raise SeveralVolumesError(path, count)
    index = int(volume_index or 0)
    if not 0 <= index < count:
        raise InputError(path, f"volume index {index} out of range 0..{count - 1}")
    return np.take(data, index, axis=axis), {"volume_index": index, "volumes": count}


def read_nrrd(path, *, volume_index=None):
    """Read a NRRD file (or detached header) into a :class:`Volume` in its space.

    Parameters
    ----------
    path : str
    volume_index : int, optional
        Which volume of a 4D image (one axis without a space direction).

    Returns
    -------
    Volume
        ``space`` ``"LPS"`` or ``"RAS"`` as the header says (``"physical"`` for other
        spaces, e.g. ``scanner-xyz``); ``meta["nrrd"]`` holds the header's string fields
        (Slicer's segment names and label values among them).

    Raises
    ------
    InputError
        An unreadable header or data, no space directions, or not 3D.
    """
    import nrrd

    path = os.fspath(path)
    try:
        data, header = nrrd.read(path)
    except Exception as err:  # pynrrd raises NRRDError, ValueError, OSError ...
        raise InputError(path, f"cannot read as NRRD: {_reason(err)}") from None
    directions = header.get("space directions")
    if directions is None:
        raise InputError(path, "the NRRD header has no 'space directions': its voxels have no "
                               "place in space (give a raw volume with --spacing instead)")
    directions = np.asarray(directions, dtype=np.float64)
    spatial = [bool(np.isfinite(row).all()) for row in directions]
    data, meta = _select(path, data, spatial, volume_index)
    columns = directions[spatial].T
    origin = np.asarray(header.get("space origin", np.zeros(3)), dtype=np.float64)
    if columns.shape != (3, 3) or origin.shape != (3,):
        raise InputError(path, f"the NRRD header's space has {columns.shape[0]} dimensions: "
                               f"only 3D spaces are read")
    affine = np.eye(4)
    affine[:3, :3], affine[:3, 3] = columns, origin
    space = _NRRD_SPACES.get(str(header.get("space", "")).lower(), "physical")
    meta["nrrd"] = {key: value for key, value in header.items() if isinstance(value, str)}
    return Volume(data=_native(data), affine=affine, space=space, source=path, format="nrrd",
                  meta=meta)


def read_metaimage(path, *, volume_index=None):
    """Read a MetaImage (``.mha``, or ``.mhd`` with its data file) into an LPS
    :class:`Volume`, through SimpleITK (``pip install mtiso[itk]``).

    Parameters and errors as :func:`read_nrrd`; a vector image's components are the
    4D volumes.
    """
    try:
        import SimpleITK as sitk
    except ImportError:
        raise InputError(path, "reading MetaImage needs SimpleITK (pip install "
                               "'mtiso[itk]' or pip install SimpleITK)") from None
    path = os.fspath(path)
    sitk.ProcessObject.SetGlobalWarningDisplay(False)  # ITK's warnings: one line is ours
    try:
        image = sitk.ReadImage(path)
        array = sitk.GetArrayViewFromImage(image)  # (k, j, i[, component]): C order
    except Exception as err:  # RuntimeError from ITK for anything wrong
        raise InputError(path, f"cannot read as MetaImage: {_reason(err)}") from None
    if image.GetDimension() != 3:
        raise InputError(path, f"not a 3D volume ({image.GetDimension()} dimensions)")
    components = image.GetNumberOfComponentsPerPixel()
    data = np.array(array).transpose(2, 1, 0, *(() if components == 1 else (3,)))
    data, meta = _select(path, data, [True] * 3 + [False] * (components > 1), volume_index)
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    affine = np.eye(4)
    affine[:3, :3] = direction * np.asarray(image.GetSpacing())
    affine[:3, 3] = image.GetOrigin()
    return Volume(data=_native(data), affine=affine, space="LPS", source=path,
                  format="metaimage", meta=meta)


def _native(data):
    data = data.astype(data.dtype.newbyteorder("="), copy=False)
    if not (data.flags.c_contiguous or data.flags.f_contiguous):
        data = np.ascontiguousarray(data)
    return data


def _reason(err):
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


LOADERS = [
    Loader("nrrd", (".nrrd", ".nhdr", ".seg.nrrd"), sniff_nrrd, read_nrrd, ("volume_index",)),
    Loader("metaimage", (".mha", ".mhd"), sniff_metaimage, read_metaimage, ("volume_index",)),
]
