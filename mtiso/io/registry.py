"""The loader registry and :func:`load`: which format reads a path, and the checks every
volume passes whatever its format.

Formats (``nifti``, ``dicom``, ``raw``, ``phantom``) import :class:`Loader` from here
and list theirs in ``LOADERS``; :mod:`mtiso.io` registers them. This module imports no
format, so there is no import cycle.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mtiso.errors import InputError

LOAD_OPTIONS = ("volume_index", "resolution", "series", "resample", "shape", "dtype", "spacing",
                "origin", "byte_order", "header_bytes", "order")


@dataclass(frozen=True)
class Loader:
    """A registered format: its name, suffixes, sniffer and reader.

    ``options`` names the keyword options of :func:`load` it understands;
    ``sniff(path) -> bool`` looks at the file's first bytes;
    ``read(path, **options) -> Volume``.
    """

    name: str
    suffixes: tuple
    sniff: Callable
    read: Callable
    options: tuple = ()


REGISTRY: list[Loader] = []


def register(loader: Loader) -> Loader:
    """Add a loader (later registrations of the same name replace earlier ones)."""
    REGISTRY[:] = [entry for entry in REGISTRY if entry.name != loader.name]
    REGISTRY.append(loader)
    return loader


def _suffix_loader(path: str):
    name = os.path.basename(path).lower()
    matches = [(len(s), entry) for entry in REGISTRY for s in entry.suffixes if name.endswith(s)]
    return max(matches, key=lambda m: m[0])[1] if matches else None


def _loader_named(name):
    return next(entry for entry in REGISTRY if entry.name == name)


def find_loader(path) -> Loader:
    """The loader for ``path``: by suffix when its sniffer agrees, else by sniffing.

    Raises
    ------
    InputError
        When the path does not exist or no loader recognises it.
    """
    if isinstance(path, (list, tuple)):
        return _loader_named("dicom")
    path = os.fspath(path)
    if path.startswith("phantom:"):
        return _loader_named("phantom")
    if not os.path.exists(path):
        if split_dataset(path)[1] is not None:
            return _loader_named("hdf5")
        raise InputError(path, "no such file or directory")
    mode = os.stat(path).st_mode
    if stat.S_ISDIR(mode):
        zarr = next((entry for entry in REGISTRY if entry.name == "zarr"), None)
        return zarr if zarr is not None and zarr.sniff(path) else _loader_named("dicom")
    if not stat.S_ISREG(mode):  # reading a FIFO or a device blocks or never ends
        raise InputError(path, f"not a regular file (a {_file_kind(mode)})")
    if not os.access(path, os.R_OK):
        raise InputError(path, "permission denied")
    by_suffix = _suffix_loader(path)
    if by_suffix is not None and (by_suffix.sniff is None or by_suffix.sniff(path)):
        return by_suffix
    for entry in REGISTRY:
        if entry is not by_suffix and entry.sniff is not None and entry.sniff(path):
            return entry
    if by_suffix is not None:
        raise InputError(path, f"not a {by_suffix.name} file (its first bytes do not match)")
    known = ", ".join(s for entry in REGISTRY for s in entry.suffixes)
    raise InputError(path, f"not a volume mtiso can read (known: {known}, a DICOM folder, "
                           f"phantom:NAME)")


def split_dataset(path):
    """``"scan.h5:/data/volume"`` as ``("scan.h5", "/data/volume")`` when ``scan.h5`` is a
    file, else ``(path, None)``."""
    at = path.find(":/")
    while at > 0:
        if os.path.isfile(path[:at]):
            return path[:at], path[at + 1:]
        at = path.find(":/", at + 1)
    return path, None


def _file_kind(mode):
    kinds = ((stat.S_ISFIFO, "FIFO"), (stat.S_ISCHR, "character device"),
             (stat.S_ISBLK, "block device"), (stat.S_ISSOCK, "socket"))
    return next((kind for test, kind in kinds if test(mode)), "special file")


def load(path, **options):
    """Load a volume.

    Parameters
    ----------
    path : str, path-like, or list of str
        A NIfTI (``.nii``, ``.nii.gz``), MGH (``.mgz``), raw (``.raw``, ``.bin``) or
        ``.npy`` file, a DICOM file or folder (or a list of DICOM files), a zarr store
        or OME-Zarr image, an HDF5 dataset (``scan.h5:/path``, or a file's
        only 3D dataset), or ``phantom:NAME[:key=value,...]`` (see
        :mod:`mtiso.io.phantom`); zarr and HDF5 need the extra ``mtiso[scale]``.
    volume_index : int, optional
        Which volume of a 4D input (NIfTI, NRRD, a series of Siemens MOSAIC files, the
        time axis of an OME-Zarr image, the first axis of a 4D zarr or HDF5 array).
    resolution : int, optional
        OME-Zarr: which resolution level (default 0, the finest).
    series : str, optional
        SeriesInstanceUID to pick when a DICOM folder holds several series.
    resample : bool, optional
        DICOM: accept a gantry-tilted stack (under its sheared affine) and resample
        uneven slice steps (see :func:`mtiso.io.dicom.read_dicom`).
    shape, dtype, spacing, origin, byte_order, header_bytes, order : optional
        Raw input: ``shape`` (3 ints) and ``dtype`` are required; ``spacing`` (mm,
        default 1), ``origin`` (mm, default 0), ``byte_order`` ``"little"`` (default) or
        ``"big"``, ``header_bytes`` to skip (default 0), ``order`` ``"C"`` (default) or
        ``"F"``. ``spacing`` and ``origin`` also apply to ``.npy``.

    Returns
    -------
    Volume
        ``data`` of shape (n0, n1, n2), native byte order, C- or F-contiguous (NIfTI
        stays in its Fortran order, uncopied), bool, float16 and long double widened to
        uint8, float32 and float64; ``affine`` index-to-world (mm), finite, invertible;
        ``space`` ``"RAS"`` (NIfTI, phantoms), ``"LPS"`` (DICOM) or ``"physical"``
        (raw, npy, zarr, HDF5); ``format`` the loader name; ``meta`` loader extras.

    Raises
    ------
    InputError
        The input is missing, not a regular file or folder, unreadable, corrupt, not a
        volume, bigger than its file can hold or than the free memory, has a NaN or
        singular affine, or an option does not apply to it.
    UnavailableError
        A decoder the input needs (e.g. for compressed DICOM) is not installed.
    ValueError
        An unknown option name.
    """
    unknown = sorted(set(options) - set(LOAD_OPTIONS))
    if unknown:
        raise ValueError(f"unknown load option(s): {', '.join(unknown)} "
                         f"(known: {', '.join(LOAD_OPTIONS)})")
    given = {k: v for k, v in options.items() if v is not None}
    volume = checked_loader(path, given).read(path, **given)
    _check_affine(volume)
    volume.data = _kernel_dtype(volume.data)
    return volume


def checked_loader(path, options) -> Loader:
    """The loader of ``path`` (:func:`find_loader`), after checking that it takes every
    option in ``options`` (the given ones, not None).

    Raises
    ------
    InputError
        As :func:`find_loader`, or an option that does not apply to the format.
    """
    loader = find_loader(path)
    source = ", ".join(map(str, path)) if isinstance(path, (list, tuple)) else os.fspath(path)
    stray = sorted(set(options) - set(loader.options))
    if stray:
        raise InputError(source, f"option {stray[0]!r} does not apply to {loader.name} input")
    return loader


# types no kernel, histogram or report handles, widened to the nearest one that holds
# them; long double beyond float64's range becomes inf, i.e. outside any level
_WIDEN = {np.dtype(np.bool_): np.uint8, np.dtype(np.float16): np.float32,
          np.dtype(np.longdouble): np.float64}


def _kernel_dtype(data):
    return data.astype(_WIDEN[data.dtype]) if data.dtype in _WIDEN else data


def _check_affine(volume):
    """Every volume maps index to world one to one: no NaN, no collapsed axis."""
    affine = volume.affine
    origin = {"sform": "sform", "qform": "qform", "none (pixdim only)": "pixdim"}.get(
        volume.meta.get("affine_source"), "affine")
    if not np.isfinite(affine).all():
        raise InputError(volume.source, f"the {origin} holds NaN or infinite values")
    scale = np.abs(affine[:3, :3]).max(axis=0)  # per column: any voxel size is fine
    if not (scale > 0).all() or not abs(np.linalg.det(affine[:3, :3] / scale)) > 1e-9:
        determinant = abs(np.linalg.det(affine[:3, :3]))
        raise InputError(volume.source, f"the {origin} is singular (its 3x3 part has "
                                        f"determinant {determinant:g}): no world position "
                                        f"for the voxels")
