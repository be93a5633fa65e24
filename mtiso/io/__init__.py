"""Reading volumes and writing meshes.

:func:`load` turns a path, a DICOM folder (or a list of DICOM files), a zarr store,
an HDF5 dataset (``scan.h5:/path``) or a ``phantom:NAME[:key=value,...]`` spec into
one :class:`mtiso.Volume`; nothing
downstream knows which format it came from. Loaders are registered by suffix and
each can sniff its format, so a file with an unknown or wrong suffix still loads.
:mod:`mtiso.io.sources` reads zarr, HDF5 and NIfTI volumes a slab at a time.
:func:`mtiso.io.export.save` writes a :class:`mtiso.Surface`.
"""

from __future__ import annotations

from mtiso.io import dicom, itk, nifti, phantom, raw, sources
from mtiso.io.registry import LOAD_OPTIONS, REGISTRY, Loader, find_loader, load, register

for _format in (nifti, itk, dicom, raw, phantom, sources):
    for _loader in _format.LOADERS:
        register(_loader)
del _format, _loader

__all__ = ["load", "find_loader", "register", "Loader", "REGISTRY", "LOAD_OPTIONS"]
