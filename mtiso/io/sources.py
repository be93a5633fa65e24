"""Volumes on storage, read a slab of layers at a time: zarr (v2 and v3) stores,
OME-Zarr images, HDF5 datasets, NIfTI images through nibabel's array proxy, and
array-likes.

:func:`open_source` reads metadata only; :meth:`Source.read` returns layers
``first..stop-1`` along axis 0. A :class:`Source` pickles without its open file (so that
dask.distributed can send it to workers): each process opens the file on its first read.
The ``zarr`` and ``hdf5`` loaders of :func:`mtiso.io.load` read a whole volume through it.
zarr and HDF5 need the extra ``mtiso[scale]`` (zarr, h5py); they are imported on use.
"""

from __future__ import annotations

import importlib
import math
import operator
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from mtiso.arguments import _WIDEN as _EXTRACT_WIDEN
from mtiso.arguments import check_affine, check_count
from mtiso.errors import InputError, SeveralVolumesError, UnavailableError
from mtiso.io.nifti import _float32_holds, _is_scaled, _scaled, affine_source, check_stored, \
    header_file, open_image, sniff_nifti
from mtiso.io.registry import _WIDEN as _LOAD_WIDEN
from mtiso.io.registry import Loader, _check_affine, split_dataset
from mtiso.io.sizes import check_memory
from mtiso.kernels import KERNEL_DTYPES
from mtiso.volume import Volume

SCALE_EXTRA = "pip install 'mtiso[scale]'"
_ZARR_FILES = (".zarray", ".zgroup", "zarr.json")
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_HDF5_OFFSETS = (0, 512, 1024, 2048)  # the superblock follows a user block of 2^n bytes
_NOT_A_SOURCE = "not a zarr store, HDF5 file, NIfTI image or .npy file"


def kernel_dtype(dtype) -> np.dtype:
    """The type of :data:`mtiso.kernels.KERNEL_DTYPES` that holds ``dtype``'s values, as
    :func:`mtiso.io.load` and :func:`mtiso.extract` widen them: itself (native byte
    order), bool -> uint8, int8 -> int16, float16 -> float32, long double and the other
    integers -> float64."""
    native = np.dtype(dtype).newbyteorder("=")
    if native.type in KERNEL_DTYPES:
        return native
    return np.dtype({**_LOAD_WIDEN, **_EXTRACT_WIDEN}.get(native, np.float64))


@dataclass(eq=False)
class Source:
    """A 3D volume on storage, read layer slab by layer slab (see :func:`open_source`).

    Attributes
    ----------
    path : str
        What messages name: ``"ct.zarr"``, ``"scan.h5:/data/volume"``, ``"<array>"``.
    format : str
        ``"zarr"``, ``"ome-zarr"``, ``"hdf5"``, ``"nifti"``, ``"npy"`` or ``"array"``.
    shape : tuple of 3 ints
    dtype : numpy.dtype
        What :meth:`read` returns: a kernel type (see :func:`kernel_dtype`); scaled
        NIfTI (scl_slope/scl_inter) float32 when it holds the scaled values of integers
        (as :func:`mtiso.io.load`), else float64.
    affine : ndarray (4, 4)
        Index to world, float64, finite and invertible.
    space : str
        ``"RAS"`` (NIfTI) or ``"physical"`` (the others).
    chunks : tuple of 3 ints or None
        The storage chunk shape (None: contiguous or unknown).
    meta : dict
        Extras for ``mtiso info``: ``stored_dtype``, ``compressor``, ``zarr_format``,
        ``ome`` (version, level, levels), ``dataset``, ``volume_index`` / ``volumes``...
    """

    path: str
    format: str
    shape: tuple
    dtype: np.dtype
    affine: np.ndarray
    space: str
    chunks: tuple | None
    meta: dict
    # what a process opens (a path, a (file, inner path) pair, or the array itself)
    _target: object = field(repr=False)
    # per stored axis: None for the 3 spatial axes, the index taken of the others
    _pick: tuple = field(repr=False)

    def __post_init__(self):
        self._handle = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_handle"] = None  # open files do not travel: each process opens its own
        return state

    def read(self, first, stop, *, rows=None) -> np.ndarray:
        """Layers ``first..stop-1`` along axis 0, all of axis 2 and of axis 1 (or its
        ``rows``).

        Parameters
        ----------
        first, stop : int
            ``0 <= first < stop <= shape[0]``.
        rows : (int, int), optional
            ``(j0, j1)``: only rows ``j0..j1-1`` of axis 1 (a chunk's height of them at a
            time reads a slab of chunks with no copy of the slab decoded on the way).

        Returns
        -------
        ndarray, shape (stop - first, n1 or j1 - j0, n2)
            A new C-contiguous array, native byte order, of :attr:`dtype`. The file is
            opened on the first read in this process.

        Raises
        ------
        ValueError
            ``first`` or ``stop`` outside that range.
        InputError
            The stored data cannot be read (a missing or corrupt chunk).
        """
        first, stop = operator.index(first), operator.index(stop)
        if not 0 <= first < self.shape[0]:
            raise ValueError(f"first must be in 0..{self.shape[0] - 1}, got {first}")
        if not first < stop <= self.shape[0]:
            raise ValueError(f"stop must be in {first + 1}..{self.shape[0]}, got {stop}")
        if self._handle is None:
            self._handle = _OPENERS[self.format](self._target)
        spans = iter((slice(first, stop), slice(None) if rows is None else slice(*rows),
                      slice(None)))
        index = tuple(next(spans) if taken is None else taken for taken in self._pick)
        try:
            block = np.asarray(self._handle[index])
        except InputError:
            raise
        except Exception as err:  # decoders raise their own types for corrupt chunks
            raise InputError(self.path, f"cannot read layers {first}..{stop - 1}: "
                                        f"{_reason(err)}") from None
        fresh = type(block) is np.ndarray and block.flags.owndata and block.flags.writeable
        if not (fresh and block.flags.c_contiguous and block.dtype == self.dtype):
            block = np.array(block, dtype=self.dtype, order="C")
        return block

    def stand_in(self) -> Volume:
        """A :class:`Volume` of this shape, dtype, affine, space and meta whose data are
        a read-only broadcast zero (no memory): for the facts that need no voxel."""
        data = np.broadcast_to(np.zeros((), dtype=self.dtype), self.shape)
        return Volume(data=data, affine=self.affine, space=self.space, source=self.path,
                      format=self.format, meta=self.meta)


def open_source(path, *, level=None, volume_index=None, affine=None) -> Source:
    """Open a volume on storage for reading by layer slabs (metadata only).

    Parameters
    ----------
    path : str, path-like or array-like
        A zarr store (a folder with ``.zarray`` (v2) or ``zarr.json`` (v3)), a zarr group
        holding one 3D array, an OME-Zarr image (``multiscales`` of OME-NGFF 0.4 or 0.5);
        ``file.h5:/path/to/dataset`` (also ``.hdf5``, ``.he5``; without ``:/path`` the
        file's only 3D dataset); a NIfTI image (``.nii``, ``.nii.gz``); a ``.npy`` file
        (memory-mapped); or an array-like
        with ``shape``, ``dtype`` and ``__getitem__`` (numpy array, np.memmap, zarr.Array,
        h5py.Dataset, dask array). Axes before the last three must have length 1, but
        one that ``volume_index`` chooses from (OME-Zarr: the time axis only).
    level : int, optional
        OME-Zarr resolution level (default 0, the finest).
    volume_index : int, optional
        Which volume of a 4D input.
    affine : array (4, 4), optional
        Array-likes only: index to world (default identity).

    Returns
    -------
    Source
        OME-Zarr: the level's scale and translation (then the image's own) as a
        diagonal affine; plain zarr and HDF5: identity; NIfTI: nibabel's affine (RAS).

    Raises
    ------
    InputError
        No such path, not a zarr/HDF5/NIfTI, a missing dataset (the 3D ones are listed),
        not 3D, a type that is not a real number, a bad OME level (the levels are
        counted) or axis, a NaN or singular affine.
    SeveralVolumesError
        A 4D input and no ``volume_index``.
    UnavailableError
        zarr or h5py is not installed (``pip install 'mtiso[scale]'``).
    ValueError
        ``level`` or ``volume_index`` not a non-negative integer; ``affine`` not a finite
        invertible 4x4 matrix, or given with a path.
    """
    level = check_count("level", level, smallest=0)
    volume_index = check_count("volume_index", volume_index, smallest=0)
    if not isinstance(path, (str, os.PathLike)):
        if not all(hasattr(path, name) for name in ("shape", "dtype", "__getitem__")):
            raise ValueError(f"path must be a path or an array-like with shape, dtype and "
                             f"__getitem__, got {type(path).__name__}")
        return _array_source(path, affine, level, volume_index)
    if affine is not None:
        raise ValueError("affine applies only to array-likes: files give their own")
    path = os.fspath(path)
    file, dataset = split_dataset(path)
    if dataset is None and not os.path.exists(path):
        raise InputError(path, "no such file or directory")
    if dataset is None and os.path.isdir(path):
        if not sniff_zarr(path):
            raise InputError(path, f"{_NOT_A_SOURCE} (a folder without .zarray, .zgroup "
                                   f"or zarr.json)")
        source = _zarr_source(path, level, volume_index)
    elif not os.path.isfile(file):  # a FIFO or a device would block the sniffing
        raise InputError(path, "not a regular file")
    elif not os.access(file, os.R_OK):
        raise InputError(path, "permission denied")
    elif sniff_hdf5(file):
        _no_level(path, level)
        source = _hdf5_source(path, file, dataset, volume_index)
    elif dataset is not None:
        raise InputError(path, f"not an HDF5 file: only HDF5 files take ':/dataset' "
                               f"({file})")
    elif sniff_nifti(path):
        _no_level(path, level)
        source = _nifti_source(path, volume_index)
    elif _sniff_npy(path):
        _no_level(path, level)
        source = _npy_source(path, volume_index)
    else:
        raise InputError(path, _NOT_A_SOURCE)
    _check_affine(source.stand_in())
    return source


def _no_level(path, level):
    if level not in (None, 0):
        raise InputError(path, f"resolution level {level} applies only to OME-Zarr images")


def _require(module, path):
    """Import an optional package, or say which extra installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise UnavailableError(path, f"reading this input needs the Python package {module}: "
                                     f"{SCALE_EXTRA}") from None


def _reason(err):
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def _shape_text(shape):
    return "x".join(map(str, shape)) or "scalar"


def _check_type(path, dtype):
    dtype = np.dtype(dtype)
    if dtype.kind not in "biuf":
        raise InputError(path, f"voxel type {dtype} is not a real number type")
    return dtype


def _plain_pick(path, shape, volume_index):
    """The pick of an array without axis names: its last three axes are the volume's;
    those before have length 1, but one that ``volume_index`` chooses from."""
    if len(shape) < 3:
        raise InputError(path, f"not a 3D volume (shape {_shape_text(shape)})")
    leading = shape[:-3]
    several = [axis for axis, n in enumerate(leading) if n > 1]
    if len(several) > 1:
        raise InputError(path, f"not a 3D volume (shape {_shape_text(shape)})")
    volume_axis = several[0] if several else None
    pick, meta = _choose(path, leading, volume_axis, volume_index)
    return pick + (None, None, None), meta


def _choose(path, leading, volume_axis, volume_index):
    """The indices taken of the ``leading`` (non-spatial) axes: 0, and ``volume_index``
    on ``volume_axis``; ``meta`` says which volume of how many."""
    if not leading and volume_index is not None:
        raise InputError(path, f"3D image: --volume-index {volume_index} applies only to "
                               f"4D images")
    if volume_axis is None:
        if volume_index not in (None, 0):
            raise InputError(path, f"volume index {volume_index} out of range 0..0")
        return (0,) * len(leading), {}
    count = int(leading[volume_axis])
    if volume_index is None:
        raise SeveralVolumesError(path, count)
    if volume_index >= count:
        raise InputError(path, f"volume index {volume_index} out of range 0..{count - 1}")
    pick = tuple(volume_index if axis == volume_axis else 0 for axis in range(len(leading)))
    return pick, {"volume_index": volume_index, "volumes": count}


def _spatial(shape, pick):
    return tuple(int(n) for n, taken in zip(shape, pick) if taken is None)


# ---- zarr and OME-Zarr ----

def sniff_zarr(path) -> bool:
    """True for a folder holding zarr metadata (``.zarray``, ``.zgroup``, ``zarr.json``)."""
    return os.path.isdir(path) and any(os.path.isfile(os.path.join(path, name))
                                       for name in _ZARR_FILES)


def _open_zarr(target):
    store, inner = target
    return importlib.import_module("zarr").open_array(store=store, path=inner, mode="r")


def _zarr_source(path, level, volume_index):
    zarr = _require("zarr", path)
    try:
        node = zarr.open(store=path, mode="r")
    except Exception as err:  # zarr raises many types for bad metadata
        raise InputError(path, f"cannot read as zarr: {_reason(err)}") from None
    if isinstance(node, zarr.Group):
        attrs = node.attrs.asdict()
        ome = attrs.get("ome") if isinstance(attrs.get("ome"), dict) else attrs
        if ome.get("multiscales"):
            version = ome.get("version") or ome["multiscales"][0].get("version")
            return _ome_source(path, node, ome["multiscales"][0], version, level,
                               volume_index)
        _no_level(path, level)
        inner = _only_volume(path, node)
        array = node[inner]
    else:
        _no_level(path, level)
        inner, array = "", node
    pick, meta = _plain_pick(path, array.shape, volume_index)
    if inner:
        meta["array"] = inner
    return _zarr_array_source(path, "zarr", array, inner, pick, np.eye(4), meta)


def _only_volume(path, group):
    """The name of the group's only 3D array."""
    arrays = {name: array.shape for name, array in group.arrays()}
    volumes = sorted(name for name, shape in arrays.items() if _is_volume(shape))
    if len(volumes) == 1:
        return volumes[0]
    if volumes:
        raise InputError(path, f"the zarr group holds {len(volumes)} 3D arrays: name one "
                               f"as {path}/NAME ({', '.join(volumes)})")
    found = ", ".join(f"{name} ({_shape_text(shape)})" for name, shape in sorted(arrays.items()))
    raise InputError(path, f"the zarr group holds no 3D array "
                           f"({'arrays: ' + found if found else 'no arrays'})")


def _is_volume(shape):
    return len(shape) >= 3 and all(n == 1 for n in shape[:-3])


def _zarr_array_source(path, kind, array, inner, pick, affine, meta):
    stored = _check_type(path, array.dtype)
    compressors = getattr(array, "compressors", None)  # zarr 3; zarr 2 has one compressor
    if compressors is None:
        compressors = () if array.compressor is None else (array.compressor,)
    metadata = getattr(array, "metadata", None)
    meta = {"stored_dtype": stored.name,
            "zarr_format": int(getattr(metadata, "zarr_format", 2)),
            "compressor": ", ".join(map(str, compressors)) or "none", **meta}
    shards = getattr(array, "shards", None)
    if shards:
        meta["shards"] = list(_spatial(shards, pick))
    return Source(path=path, format=kind, shape=_spatial(array.shape, pick),
                  dtype=kernel_dtype(stored), affine=affine, space="physical",
                  chunks=_spatial(array.chunks, pick), meta=meta, _target=(path, inner),
                  _pick=pick)


_AXIS_KINDS = {"x": "space", "y": "space", "z": "space", "t": "time", "c": "channel"}


def _ome_source(path, group, multiscale, version, level, volume_index):
    """The OME-Zarr image's resolution ``level`` (OME-NGFF 0.4 / 0.5 multiscales)."""
    datasets = multiscale.get("datasets") or []
    level = level or 0
    if not level < len(datasets):
        raise InputError(path, f"resolution level {level} out of range: the image has "
                               f"{len(datasets)} level{'s' * (len(datasets) != 1)} "
                               f"(0..{len(datasets) - 1})")
    axes = [{"name": axis} if isinstance(axis, str) else axis
            for axis in multiscale.get("axes") or ["z", "y", "x"]]  # 0.3 names, else 3D
    names = [str(axis.get("name")) for axis in axes]
    kinds = [axis.get("type") or _AXIS_KINDS.get(name) for axis, name in zip(axes, names)]
    spatial = [axis for axis, kind in enumerate(kinds) if kind == "space"]
    if len(spatial) != 3:
        raise InputError(path, f"not a 3D image: its axes {','.join(names)} have "
                               f"{len(spatial)} spatial axes")
    levels = []
    for index, dataset in enumerate(datasets):
        scale, shift = _ome_transform(path, index, dataset, multiscale, len(axes))
        try:
            array = group[dataset["path"]]
        except Exception:  # KeyError; zarr 2 and 3 differ
            raise InputError(path, f"resolution level {index} (array "
                                   f"{dataset.get('path')!r}) is missing") from None
        if len(array.shape) != len(axes):
            raise InputError(path, f"level {index} has {len(array.shape)} axes, the "
                                   f"multiscales name {len(axes)} ({','.join(names)})")
        levels.append((dataset["path"], array, scale, shift))
    inner, array, scale, shift = levels[level]
    others = [axis for axis in range(len(axes)) if axis not in spatial]
    volume_axis = next((others.index(axis) for axis in others if kinds[axis] == "time"), None)
    for axis in others:
        if kinds[axis] != "time" and array.shape[axis] != 1:
            raise InputError(path, f"axis {names[axis]!r} ({kinds[axis] or 'unknown'}) has "
                                   f"{array.shape[axis]} entries: mtiso reads one scalar "
                                   f"volume (only a time axis is chosen, by --volume-index)")
    if volume_axis is not None and array.shape[others[volume_axis]] == 1:
        volume_axis = None
    taken, meta = _choose(path, [array.shape[axis] for axis in others], volume_axis,
                          volume_index)
    pick = [None] * len(axes)
    for axis, index in zip(others, taken):
        pick[axis] = index
    affine = np.diag([*(scale[axis] for axis in spatial), 1.0])
    affine[:3, 3] = [shift[axis] for axis in spatial]
    units = [axes[axis].get("unit") for axis in spatial]
    meta["ome"] = {"version": str(version), "level": level, "axes": ",".join(names),
                   "levels": [{"path": name, "shape": list(_spatial(a.shape, pick)),
                               "scale": [s[axis] for axis in spatial]}
                              for name, a, s, _ in levels]}
    if any(units):
        meta["ome"]["units"] = units
    return _zarr_array_source(path, "ome-zarr", array, inner, tuple(pick), affine, meta)


def _ome_transform(path, index, dataset, multiscale, ndim):
    """The scale and translation of level ``index``, the image's own applied after."""
    scale, shift = [1.0] * ndim, [0.0] * ndim
    for where, transforms in (
            (f"level {index}", dataset.get("coordinateTransformations") or []),
            ("the multiscales", multiscale.get("coordinateTransformations") or [])):
        for transform in transforms:
            kind = transform.get("type")
            if kind == "identity":
                continue
            if kind not in ("scale", "translation"):
                raise InputError(path, f"{where}: coordinate transformation {kind!r} is not "
                                       f"supported (scale, translation)")
            values = transform.get(kind)
            if values is None:
                raise InputError(path, f"{where}: {kind} values stored elsewhere "
                                       f"({transform.get('path')!r}) are not supported")
            if len(values) != ndim:
                raise InputError(path, f"{where}: {kind} has {len(values)} values for "
                                       f"{ndim} axes")
            values = [float("nan") if v is None else float(v) for v in values]
            if kind == "scale":
                scale = [s * v for s, v in zip(scale, values)]
                shift = [t * v for t, v in zip(shift, values)]
            else:
                shift = [t + v for t, v in zip(shift, values)]
    return scale, shift


# ---- HDF5 ----

def sniff_hdf5(path) -> bool:
    """True for an HDF5 file (its signature at 0, or after a user block of 512..2048)."""
    try:
        with open(split_dataset(path)[0], "rb") as f:
            head = f.read(_HDF5_OFFSETS[-1] + len(_HDF5_MAGIC))
    except OSError:
        return False
    return any(head[at:at + len(_HDF5_MAGIC)] == _HDF5_MAGIC for at in _HDF5_OFFSETS)


def _open_hdf5(target):
    file, dataset = target
    return importlib.import_module("h5py").File(file, "r")[dataset]


def _hdf5_source(path, file, dataset, volume_index):
    h5py = _require("h5py", path)
    try:
        handle = h5py.File(file, "r")
    except OSError as err:
        raise InputError(path, f"cannot read as HDF5: {_reason(err)}") from None
    with handle:
        shapes = {}
        handle.visititems(lambda name, node: shapes.update(
            {"/" + name: node.shape}) if isinstance(node, h5py.Dataset) else None)
        volumes = sorted(name for name, shape in shapes.items() if _is_volume(shape))
        listing = f"3D datasets: {', '.join(volumes)}" if volumes else "no 3D datasets"
        if dataset is None:
            if len(volumes) > 1:
                raise InputError(path, f"{len(volumes)} 3D datasets: choose one as "
                                       f"{file}:/NAME ({', '.join(volumes)})")
            if not volumes:
                found = ", ".join(f"{name} ({_shape_text(shape)})"
                                  for name, shape in sorted(shapes.items()))
                raise InputError(path, "no 3D dataset in the file "
                                       f"({'datasets: ' + found if found else 'no datasets'})")
            dataset = volumes[0]
        node = handle.get(dataset)
        if node is None:
            raise InputError(path, f"no dataset {dataset} in the file ({listing})")
        if not isinstance(node, h5py.Dataset):
            raise InputError(path, f"{dataset} is a group, not a dataset ({listing})")
        name = f"{file}:{node.name}"
        stored = _check_type(name, node.dtype)
        pick, meta = _plain_pick(name, node.shape, volume_index)
        compressor = node.compression or "none"
        if node.compression_opts is not None:
            compressor += f" ({node.compression_opts})"
        meta = {"stored_dtype": stored.name, "dataset": node.name,
                "compressor": compressor, **meta}
        chunks = None if node.chunks is None else _spatial(node.chunks, pick)
        return Source(path=name, format="hdf5", shape=_spatial(node.shape, pick),
                      dtype=kernel_dtype(stored), affine=np.eye(4), space="physical",
                      chunks=chunks, meta=meta, _target=(file, node.name), _pick=pick)


# ---- NIfTI ----

class _NiftiLayers:
    """Layer slabs of a NIfTI image's volume, scaled as nibabel's array proxy scales
    them. The first axis varies fastest on disk, so that every slab touches the whole
    volume: an uncompressed file is mapped (a slab reads the pages it touches), a
    gzipped one decompressed from its start in pieces of whole planes, keeping the
    slab's layers (gzip cannot seek; nibabel's proxy makes a small read per run)."""

    def __init__(self, path):
        import nibabel as nib

        self.path = path
        self.image = nib.load(header_file(path))
        self.proxy = self.image.dataobj
        with open(self.proxy.file_like, "rb") as f:
            gzipped = f.read(2) == b"\x1f\x8b"
        self.mapped = None if gzipped else np.memmap(
            self.proxy.file_like, dtype=self.proxy.dtype, mode="r", offset=self.proxy.offset,
            shape=self.proxy.shape, order=self.proxy.order)

    def __getitem__(self, index):
        layers, volume = index[0], index[3] if len(index) == 4 else 0
        if self.mapped is not None:
            stored = np.array(self.mapped[index])
        else:
            stored = self._decompressed(layers, volume)
        return _scaled(self.proxy, stored) if _is_scaled(self.image) else stored

    def _decompressed(self, layers, volume, piece=1 << 24):
        import gzip

        n0, n1, n2 = (int(n) for n in self.proxy.shape[:3])
        dtype = self.proxy.dtype
        plane = n0 * n1 * dtype.itemsize
        planes = max(1, piece // plane)
        out = np.empty((layers.stop - layers.start, n1, n2), dtype=dtype)
        with gzip.open(self.proxy.file_like, "rb") as f:
            f.seek(int(self.proxy.offset) + volume * plane * n2)  # decompresses what it skips
            for k in range(0, n2, planes):
                count = min(planes, n2 - k)
                raw = f.read(count * plane)
                if len(raw) < count * plane:
                    raise InputError(self.path, f"the file decompresses to only "
                                                f"{k * plane + len(raw)} of the "
                                                f"{n2 * plane} bytes of voxel data "
                                                f"(truncated, or a corrupt header)")
                stored = np.frombuffer(raw, dtype=dtype).reshape((n0, n1, count), order="F")
                out[:, :, k:k + count] = stored[layers]
        return out


def _nifti_source(path, volume_index):
    image, _, shape, meta = open_image(path, volume_index=volume_index)
    check_stored(path, image)
    stored = image.get_data_dtype()
    if not _is_scaled(image):
        dtype = kernel_dtype(stored)
    elif stored.kind in "iu" and _float32_holds(image, None):
        dtype = np.dtype(np.float32)  # as load: float32 holds the scaled integers
    else:  # load narrows scaled floats to float32 when the data fit: that needs a pass
        dtype = np.dtype(np.float64)
    pick = (None, None, None) + ((meta.get("volume_index", 0),) if len(image.shape) == 4
                                 else ())
    meta.update(affine_source(image), stored_dtype=stored.name)
    return Source(path=path, format="nifti", shape=tuple(map(int, shape[:3])), dtype=dtype,
                  affine=np.asarray(image.affine, float), space="RAS", chunks=None,
                  meta=meta, _target=path, _pick=pick)


# ---- array-likes ----

def _sniff_npy(path):
    with open(path, "rb") as f:
        return f.read(6) == b"\x93NUMPY"


def _open_npy(path):
    return np.load(path, mmap_mode="r", allow_pickle=False)


def _npy_source(path, volume_index):
    """A ``.npy`` file, memory-mapped (the identity affine, as ``mtiso.load`` gives
    without ``--spacing`` and ``--origin``)."""
    try:
        array = _open_npy(path)
    except (ValueError, OSError) as err:
        raise InputError(path, f"not a readable .npy file ({_reason(err)})") from None
    source = _array_source(array, None, None, volume_index)
    source.path, source.format, source._target = path, "npy", path
    return source


def _array_source(array, affine, level, volume_index):
    h5py = sys.modules.get("h5py")
    if h5py is not None and isinstance(array, h5py.Dataset):  # its file handle does not pickle
        source = open_source(f"{array.file.filename}:{array.name}", level=level,
                             volume_index=volume_index)
        if affine is not None:
            source.affine = check_affine(affine)
        return source
    path = "<array>"
    _no_level(path, level)
    stored = _check_type(path, array.dtype)
    shape = tuple(int(n) for n in array.shape)
    pick, meta = _plain_pick(path, shape, volume_index)
    chunks = getattr(array, "chunksize", None) or getattr(array, "chunks", None)  # dask, zarr
    if chunks is not None and not all(isinstance(n, (int, np.integer)) for n in chunks):
        chunks = None
    return Source(path=path, format="array", shape=_spatial(shape, pick),
                  dtype=kernel_dtype(stored),
                  affine=np.eye(4) if affine is None else check_affine(affine),
                  space="physical", chunks=None if chunks is None else _spatial(chunks, pick),
                  meta={"stored_dtype": stored.name, **meta}, _target=array, _pick=pick)


_OPENERS = {"zarr": _open_zarr, "ome-zarr": _open_zarr, "hdf5": _open_hdf5,
            "nifti": _NiftiLayers, "npy": _open_npy, "array": lambda array: array}


# ---- the in-memory loaders ----

def read_storage(path, *, volume_index=None, resolution=None):
    """Read a whole zarr / OME-Zarr (its level ``resolution``, default 0) / HDF5 volume
    into memory.

    Parameters
    ----------
    path : str
        See :func:`open_source`.
    volume_index : int, optional
        Which volume of a 4D input.
    resolution : int, optional
        OME-Zarr: the resolution level (``open_source``'s ``level``).

    Returns
    -------
    Volume
        ``data`` C-contiguous, of :attr:`Source.dtype`; the source's affine, ``space``
        ``"physical"``, ``format`` and ``meta``.

    Raises
    ------
    InputError
        As :func:`open_source`, or the volume is bigger than the free memory.
    """
    source = open_source(path, level=resolution, volume_index=volume_index)
    stored = np.dtype(source.meta["stored_dtype"])
    # a widened type is decoded first, then converted
    per_voxel = source.dtype.itemsize + (stored.itemsize if stored != source.dtype else 0)
    check_memory(path, math.prod(source.shape) * per_voxel,
                 f"{_shape_text(source.shape)} {stored.name} voxels")
    return Volume(data=source.read(0, source.shape[0]), affine=source.affine,
                  space=source.space, source=os.fspath(path), format=source.format,
                  meta=source.meta)


LOADERS = [
    Loader("zarr", (".zarr",), sniff_zarr, read_storage, ("volume_index", "resolution")),
    Loader("hdf5", (".h5", ".hdf5", ".he5"), sniff_hdf5, read_storage, ("volume_index",)),
]
