"""Volumes nibabel reads: NIfTI-1/2 (``.nii``, ``.nii.gz``, ``.hdr/.img`` pairs), MGH
(``.mgz``), Analyze 7.5 (``.hdr/.img``), MINC 1 and 2 (``.mnc``; MINC 2 needs h5py),
Philips PAR/REC (``.par/.rec``) and AFNI (``.HEAD/.BRIK[.gz]``), all with nibabel's
RAS affine."""

from __future__ import annotations

import gzip
import logging
import math
import os
import stat
import struct

import numpy as np

from mtiso.errors import InputError, SeveralVolumesError
from mtiso.io.registry import Loader
from mtiso.io.sizes import check_memory, describe_claim, format_bytes
from mtiso.volume import Volume

_NIFTI_MAGIC = (b"n+1\0", b"ni1\0", b"n+2\0", b"ni2\0")
# deflate stores at most 258 bytes in a 2-bit code: no gzip file expands by more
_DEFLATE_MAX_RATIO = 1032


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


# a data file's header file (nibabel opens images by their header)
_HEADER_OF = {".img": ".hdr", ".rec": ".par", ".brik": ".head", ".brik.gz": ".head"}
_FORMAT_OF_CLASS = {"Nifti1Image": "nifti", "Nifti2Image": "nifti", "Nifti1Pair": "nifti",
                    "Nifti2Pair": "nifti", "MGHImage": "mgh", "AnalyzeImage": "analyze",
                    "Spm99AnalyzeImage": "analyze", "Spm2AnalyzeImage": "analyze",
                    "Minc1Image": "minc", "Minc2Image": "minc", "PARRECImage": "parrec",
                    "AFNIImage": "afni"}


def header_file(path) -> str:
    """The file nibabel opens for ``path``: a data file's header (``x.img`` -> ``x.hdr``,
    ``.rec`` -> ``.par``, ``.BRIK[.gz]`` -> ``.HEAD``, in the data file's case), else
    ``path`` itself."""
    path = str(path)
    for data, header in _HEADER_OF.items():
        if path.lower().endswith(data):
            stem = path[:len(path) - len(data)]
            upper = path[len(stem) + 1].isupper()
            return stem + (header.upper() if upper else header)
    return path


def _expected_format(header) -> str:
    """What the header file's suffix says it is, for messages."""
    suffix = header.lower().rsplit(".", 2)
    return {"hdr": "Analyze/NIfTI pair", "mnc": "MINC", "par": "PAR/REC",
            "head": "AFNI"}.get(suffix[-1], "NIfTI/MGH")


def sniff_analyze(path) -> bool:
    """True for an Analyze 7.5 / NIfTI pair header (348 bytes, either byte order), or
    a data file beside one."""
    header = header_file(path)
    head = _head(header, 348) if os.path.exists(header) else b""
    return len(head) == 348 and 348 in (struct.unpack("<i", head[:4])[0],
                                        struct.unpack(">i", head[:4])[0])


def sniff_minc(path) -> bool:
    """True for netCDF (MINC 1) or HDF5 (MINC 2) files."""
    head = _head(path, 8)
    return head[:3] == b"CDF" or head == b"\x89HDF\r\n\x1a\n"


def sniff_parrec(path) -> bool:
    """True for a Philips PAR file (or a REC beside one)."""
    header = header_file(path)
    return os.path.exists(header) and b"DATA DESCRIPTION FILE" in _head(header, 512).upper()


def sniff_afni(path) -> bool:
    """True for an AFNI HEAD file (or a BRIK beside one)."""
    header = header_file(path)
    return os.path.exists(header) and b"type = " in _head(header, 256)


def read_nifti(path, *, volume_index=None):
    """Read a volume nibabel reads (see the module) into a RAS :class:`Volume`.

    Parameters
    ----------
    path : str
        The image's header file, or its data file (``.img``, ``.rec``, ``.BRIK``).
    volume_index : int, optional
        Which volume of a 4D image (required when there are several).

    Returns
    -------
    Volume
        ``data`` (n0, n1, n2) with scl_slope/scl_inter applied (integer data without
        scaling stay integer), ``affine`` from the sform, else the qform (nibabel's
        choice), ``space="RAS"``; ``meta`` holds ``"affine_source"`` and the 4D
        ``"volume_index"`` / ``"volumes"``.

    Raises
    ------
    InputError
        A corrupt header (sizes below 1, dim[0] outside 1..7, vox_offset inside it),
        voxel data the file cannot hold or that are short (checked before anything is
        allocated: gzipped data are decompressed in pieces), more than the free memory,
        a voxel type that is not a number.
    """
    path = os.fspath(path)
    image, kind, shape, meta = open_image(path, volume_index=volume_index)
    stored = image.get_data_dtype()
    # NIfTI and MGH are checked and streamed by mtiso (their corrupt headers are common);
    # the other formats are read by nibabel as it knows them (per-volume scaling etc.)
    gzipped = _check_claim(path, image, math.prod(shape[:3])) if kind in ("nifti", "mgh") \
        else False
    index = int(volume_index) if len(shape) == 4 else 0
    try:
        if gzipped:
            data = _scaled(image.dataobj, _gzip_voxels(path, image.dataobj, index))
        elif len(shape) == 4:
            data = np.asanyarray(image.dataobj[..., index])
        else:
            data = np.asanyarray(image.dataobj).reshape(shape)
        if _is_scaled(image) and stored != np.float64 and _float32_holds(image, data):
            data = data.astype(np.float32)  # like rescaled DICOM; float32 holds int16 * slope
    except InputError:
        raise
    except Exception as err:  # truncated data, bad compression stream
        raise InputError(path, f"cannot read the voxel data (truncated or corrupt?): "
                               f"{_reason(err)}") from None
    meta.update(affine_source(image))
    data = data.astype(data.dtype.newbyteorder("="), copy=False)
    if not (data.flags.c_contiguous or data.flags.f_contiguous):
        data = np.ascontiguousarray(data)  # NIfTI is Fortran order: kept, extract reads it
    return Volume(data=data, affine=np.asarray(image.affine, float),
                  space="RAS", source=path, format=kind, meta=meta)


def open_image(path, *, volume_index=None):
    """Open the image nibabel reads at ``path`` (its header: no voxel data) and check
    its sizes, the 4D ``volume_index`` and the voxel type.

    Returns
    -------
    tuple
        ``(image, kind, shape, meta)``: the nibabel image, the format (``"nifti"``,
        ``"mgh"``, ...), the shape without a length-1 fourth axis, and ``meta`` with
        the 4D ``"volume_index"`` / ``"volumes"``.

    Raises
    ------
    InputError
        What :func:`read_nifti` finds before it reads the voxel data.
    """
    import nibabel as nib
    from nibabel.imageglobals import logger

    opened = header_file(path)
    _check_dimensions(opened)
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)  # nibabel's notes on the header: one line is ours
    try:
        image = nib.load(opened)
    except ModuleNotFoundError as err:  # MINC 2 is HDF5
        raise InputError(path, f"reading this file needs the Python package {err.name} "
                               f"(pip install {err.name})") from None
    except Exception as err:  # nibabel raises many types for corrupt headers
        raise InputError(path, f"cannot read as {_expected_format(opened)}: "
                               f"{_reason(err)}") from None
    finally:
        logger.setLevel(level)
    kind = _FORMAT_OF_CLASS.get(type(image).__name__, type(image).__name__.lower())
    shape = image.shape
    bad = next(((axis, n) for axis, n in enumerate(shape, 1) if n < 1), None)
    if bad is not None:  # dim 0xFFFF is -1 as the header's int16
        raise InputError(path, f"the header gives dim[{bad[0]}] = {bad[1]}: sizes must be "
                               f"at least 1 (a corrupt header?)")
    meta = {}
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) == 4:
        if volume_index is None:
            raise SeveralVolumesError(path, shape[3])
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
    stored = image.get_data_dtype()
    if stored.kind not in "biuf":
        raise InputError(path, f"voxel type {stored} is not a scalar number")
    return image, kind, shape, meta


def affine_source(image) -> dict:
    """``{"affine_source": "sform" | "qform" | "none (pixdim only)"}`` for NIfTI-like
    headers, else ``{}``."""
    header = image.header
    if not hasattr(header, "get_sform"):
        return {}
    _, sform_code = header.get_sform(coded=True)
    _, qform_code = header.get_qform(coded=True)
    return {"affine_source": "sform" if sform_code else "qform" if qform_code
            else "none (pixdim only)"}


def _check_dimensions(path):
    """Name a dim[0] outside 1..7: nibabel takes it as the other byte order, then
    complains about the data type."""
    head = _head(path, 540)
    for order in "<>":
        for size, dim, kind in ((348, 40, "h"), (540, 16, "q")):
            if len(head) >= dim + 8 and struct.unpack(order + "i", head[:4])[0] == size:
                ndim = struct.unpack(order + kind, head[dim:dim + struct.calcsize(kind)])[0]
                if not 1 <= ndim <= 7:
                    raise InputError(path, f"the header gives dim[0] = {ndim}: the number of "
                                           f"dimensions must be 1 to 7 (a corrupt header?)")
                return


def _check_claim(path, image, voxels):
    """Refuse a header whose data the file cannot hold, or this machine cannot, before
    anything is read (nibabel allocates the claimed size, then finds the data short).

    Returns whether the data are gzipped: those are read by :func:`_gzip_voxels`.
    """
    gzipped = check_stored(path, image)
    proxy = image.dataobj
    if not isinstance(getattr(proxy, "file_like", None), str):
        return False
    scaled = 8 if _is_scaled(image) else 0  # the scaled copy beside the stored values
    check_memory(path, voxels * (proxy.dtype.itemsize + scaled),
                 f"{'x'.join(map(str, proxy.shape[:3]))} {proxy.dtype.name} voxels")
    return gzipped


def check_stored(path, image) -> bool:
    """Refuse a NIfTI/MGH header whose voxel data its file cannot hold (a corrupt
    ``vox_offset``, a short file, more than gzip data can expand to).

    Returns whether the data are gzipped.
    """
    proxy = image.dataobj
    data_file, offset = getattr(proxy, "file_like", None), int(getattr(proxy, "offset", 0))
    if not isinstance(data_file, str):
        return False
    header_size = getattr(image.header, "single_vox_offset", 0)
    if image.header.get("magic", b"") == getattr(image.header, "single_magic", None) \
            and offset < header_size:  # nibabel reads vox_offset 0 as the header's own bytes
        raise InputError(path, f"vox_offset {offset} lies inside the {header_size}-byte "
                               f"header (a corrupt header?)")
    needed = math.prod(proxy.shape) * proxy.dtype.itemsize
    claimed = f"the header claims {describe_claim(proxy.shape, proxy.dtype)}"
    the_file = "the file" if data_file == path else f"its data file {data_file}"
    try:
        status = os.stat(data_file)
    except OSError as err:
        raise InputError(path, f"cannot open {the_file}: {err.strerror}") from None
    if not stat.S_ISREG(status.st_mode):  # a FIFO would block the read
        raise InputError(path, f"{the_file} is not a regular file")
    size = status.st_size
    with open(data_file, "rb") as f:
        gzipped = f.read(2) == b"\x1f\x8b"
    if not gzipped and size < offset + needed:
        raise InputError(path, f"{claimed} but {the_file} holds "
                               f"{format_bytes(max(size - offset, 0))} of data "
                               f"(truncated, or a corrupt header)")
    if gzipped and offset + needed > _DEFLATE_MAX_RATIO * size:
        raise InputError(path, f"{claimed} but {format_bytes(size)} of gzip data cannot "
                               f"hold more than {format_bytes(_DEFLATE_MAX_RATIO * size)} "
                               f"(a corrupt header?)")
    return gzipped


def _gzip_voxels(path, proxy, index, piece=1 << 24):
    """The stored values of volume ``index`` of a gzipped image, decompressed in pieces
    into an array whose memory is committed only as the data arrive: a stream shorter
    than its header claims (the gzip trailer's length can lie) stops at its end."""
    shape = tuple(int(n) for n in proxy.shape[:3])
    count = math.prod(shape) * proxy.dtype.itemsize
    buffer = np.empty(count, dtype=np.uint8)
    view, done = memoryview(buffer), 0
    with gzip.open(proxy.file_like, "rb") as f:
        f.seek(int(proxy.offset) + index * count)  # decompresses what it skips, in pieces
        while done < count:
            read = f.readinto(view[done:done + piece])
            if not read:
                break
            done += read
    if done < count:
        part = f"volume {index}" if len(proxy.shape) == 4 else "voxel data"
        raise InputError(path, f"the header claims {'x'.join(map(str, proxy.shape))} "
                               f"{proxy.dtype.name} ({format_bytes(count)} per volume) but the "
                               f"file decompresses to only {format_bytes(done)} of {part} "
                               f"(truncated, or a corrupt header)")
    return buffer.view(proxy.dtype).reshape(shape, order=proxy.order)


def _scaled(proxy, stored):
    """``stored * slope + inter`` as nibabel's array proxy makes it (same types)."""
    from nibabel.volumeutils import apply_read_scaling

    slope, inter = np.asanyarray(proxy.slope), np.asanyarray(proxy.inter)
    if np.can_cast(inter, slope.dtype):
        inter = inter.astype(slope.dtype)
    return apply_read_scaling(stored, slope, inter)


def _float32_holds(image, scaled):
    """Whether float32 holds the scaled values (a slope of 1e38 would make them inf)."""
    stored = image.get_data_dtype()
    if stored.kind in "iu":  # bounded by the stored type's ends, scaled: no pass over the data
        slope, inter = float(image.dataobj.slope), float(image.dataobj.inter)
        ends = np.iinfo(stored)
        largest = max(abs(ends.min * slope + inter), abs(ends.max * slope + inter))
    else:
        finite = np.isfinite(scaled)
        largest = max(-float(np.min(scaled, where=finite, initial=0.0)),
                      float(np.max(scaled, where=finite, initial=0.0)))
    return largest <= float(np.finfo(np.float32).max)


def _is_scaled(image):
    # nibabel moves scl_slope/scl_inter from the header into the array proxy on load
    slope = getattr(image.dataobj, "slope", 1.0)
    inter = getattr(image.dataobj, "inter", 0.0)
    return slope != 1.0 or inter != 0.0


def _reason(err):
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


LOADERS = [
    Loader("nifti", (".nii", ".nii.gz"), sniff_nifti, read_nifti, ("volume_index",)),
    Loader("mgh", (".mgz", ".mgh"), sniff_mgh, read_nifti, ("volume_index",)),
    Loader("analyze", (".hdr", ".img"), sniff_analyze, read_nifti, ("volume_index",)),
    Loader("minc", (".mnc",), sniff_minc, read_nifti, ("volume_index",)),
    Loader("parrec", (".par", ".rec"), sniff_parrec, read_nifti, ("volume_index",)),
    Loader("afni", (".head", ".brik", ".brik.gz"), sniff_afni, read_nifti, ("volume_index",)),
]
