"""DICOM series (a folder or a list of files) and multi-frame DICOM files via pydicom.

Slices are grouped by SeriesInstanceUID and ordered by their position along the
slice normal (ImagePositionPatient . (row x column direction)), never by file name
or InstanceNumber. The volume is ``data[slice, row, column]`` with an LPS affine
built from ImageOrientationPatient, ImagePositionPatient and PixelSpacing; the
slice step comes from the positions themselves.
"""

from __future__ import annotations

import os
import warnings
from collections import defaultdict

import numpy as np

from mtiso.errors import InputError, SeveralVolumesError, UnavailableError
from mtiso.io.registry import Loader
from mtiso.volume import Volume

# angle (radians) between the slice stacking direction and the slice normal above
# which the stack counts as tilted/sheared (DICOM decimal strings are exact far below)
TILT_TOLERANCE = 1e-3
# relative spread of the slice steps above which the spacing counts as non-uniform
SPACING_TOLERANCE = 1e-3

# transfer syntax UID prefix -> packages that decode it
_DECODERS = {
    "1.2.840.10008.1.2.4.5": "pylibjpeg pylibjpeg-libjpeg",  # JPEG baseline/extended
    "1.2.840.10008.1.2.4.57": "pylibjpeg pylibjpeg-libjpeg",  # JPEG lossless
    "1.2.840.10008.1.2.4.70": "pylibjpeg pylibjpeg-libjpeg",
    "1.2.840.10008.1.2.4.8": "pyjpegls",  # JPEG-LS
    "1.2.840.10008.1.2.4.9": "pylibjpeg pylibjpeg-openjpeg",  # JPEG 2000
    "1.2.840.10008.1.2.4.20": "pylibjpeg pylibjpeg-openjpeg",  # HTJ2K
    "1.2.840.10008.1.2.5": "pylibjpeg pylibjpeg-rle",  # RLE
}


def sniff_dicom(path) -> bool:
    """True when the file has the DICOM preamble and ``DICM`` prefix."""
    with open(path, "rb") as f:
        head = f.read(132)
    return len(head) == 132 and head[128:132] == b"DICM"


DICOMDIR_CLASS = "1.2.840.10008.1.3.10"  # Media Storage Directory Storage


def is_dicomdir(path) -> bool:
    """True when ``path`` is a DICOMDIR (a media directory: it lists image files), by its
    SOP class, whatever its name."""
    try:
        return (os.path.isfile(path) and sniff_dicom(path)
                and _sop_class(_read(path, stop_before_pixels=True,
                                     specific_tags=["SOPClassUID"])) == DICOMDIR_CLASS)
    except Exception:  # unreadable: the loader says why
        return False
SUFFIXES = (".dcm", ".dicom", ".ima")


def _files(path):
    if isinstance(path, (list, tuple)):
        return [os.fspath(p) for p in path], False
    path = os.fspath(path)
    if not os.path.isdir(path):
        return [path], False
    found = []
    for root, dirs, names in os.walk(path):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        found += [os.path.join(root, n) for n in sorted(names)
                  if not n.startswith(".") and n.upper() != "DICOMDIR"]
    return found, True


def _dicomdir_files(path, ds):
    """The image files the DICOMDIR ``ds`` references (paths relative to its folder)."""
    folder = os.path.dirname(os.path.abspath(path))
    files = []
    for record in _attribute(path, ds, "DirectoryRecordSequence") or []:
        parts = record.get("ReferencedFileID")
        if parts is None or str(record.get("DirectoryRecordType", "")).upper() != "IMAGE":
            continue
        parts = [parts] if isinstance(parts, str) else list(parts)
        files.append(os.path.join(folder, *map(str, parts)))
    if not files:
        raise InputError(path, "DICOMDIR references no image files")
    return files


def _read(name, **options):
    """``pydicom.dcmread`` without its warnings (they would break the one-line errors)."""
    import pydicom

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pydicom.dcmread(name, **options)


def _sop_class(ds):
    meta = getattr(ds, "file_meta", None)
    uid = (meta.get("MediaStorageSOPClassUID") if meta is not None else None) \
        or ds.get("SOPClassUID")
    return str(uid) if uid else None


def _image_class(uid) -> bool:
    """True for SOP classes that hold pixels (CT/MR/... Image Storage, RT Dose)."""
    from pydicom.uid import UID

    name = UID(uid).name if uid else ""
    return "Image Storage" in name or name == "RT Dose Storage"


def _headers(path, *, siblings_of=None, directories=True):
    """(file, dataset without pixels) for every image file of ``path``.

    A file of an image SOP class without image attributes (Rows, Columns: a
    truncated file) is kept too, to fail when its series is read (:func:`_broken`);
    without a SeriesInstanceUID it fails at once, since it may belong to any series.
    With ``siblings_of`` (a SOP class: the folder of one named file), unreadable files
    and those without a series are skipped, and truncated ones only count when they
    are of that class. A DICOMDIR named (when ``directories``) stands for the image
    files it references.
    """
    from pydicom.errors import InvalidDicomError

    files, from_folder = _files(path)
    headers = []
    for name in files:
        if not os.path.exists(name):
            raise InputError(name, "no such file")
        try:
            ds = _read(name, stop_before_pixels=True)
        except InvalidDicomError:
            if not from_folder:
                raise InputError(name, "not a DICOM file") from None
            if siblings_of is None and name.lower().endswith(SUFFIXES):  # a slice cut short?
                raise InputError(name, f"not a DICOM file ({os.path.getsize(name)} bytes: "
                                       f"truncated?)") from None
            continue  # folders often hold other files
        except Exception as err:
            if siblings_of is not None:
                continue
            raise InputError(name, f"cannot read DICOM header: {err}") from None
        kind = _sop_class(ds)
        short = _cut_short(ds)
        if short is not None:
            if siblings_of in (None, kind):
                raise InputError(name, f"truncated DICOM file: it ends inside {short} "
                                       f"({os.path.getsize(name)} bytes)")
            continue
        if "Rows" in ds and "Columns" in ds or _image_class(kind) and "SeriesInstanceUID" in ds:
            headers.append((name, ds))
        elif _image_class(kind) and siblings_of is None:
            _broken(name, ds)
        elif not from_folder:
            if kind != DICOMDIR_CLASS or not directories:
                raise InputError(name, "DICOM file without an image")
            headers += _headers(_dicomdir_files(name, ds), directories=False)
    if not headers:
        raise InputError(path if not isinstance(path, list) else ", ".join(path),
                         "no DICOM image files found")
    return headers


def _cut_short(ds):
    """The name of the first element whose value the file ends inside, or None.

    pydicom reads what there is of a truncated file without a word; the elements it
    has not converted yet still know their declared length.
    """
    from pydicom.dataelem import RawDataElement
    from pydicom.datadict import keyword_for_tag

    for part in (getattr(ds, "file_meta", None), ds):
        for tag in (part.keys() if part is not None else ()):
            raw = part.get_item(tag)
            if isinstance(raw, RawDataElement) and raw.length != 0xFFFFFFFF \
                    and raw.value is not None and len(raw.value) < raw.length:
                return keyword_for_tag(tag) or str(tag)
    return None


def _broken(name, ds):
    """Fail for an image file without its image attributes (truncated or corrupt)."""
    raise InputError(name, f"truncated or corrupt DICOM file: a {_class_name(_sop_class(ds))} "
                           f"without its image attributes (Rows, Columns)")


def _class_name(uid):
    from pydicom.uid import UID

    return UID(uid).name


def _group(headers):
    groups = defaultdict(list)
    for name, ds in headers:
        groups[str(ds.get("SeriesInstanceUID", "unknown"))].append((name, ds))
    return dict(groups)


def list_series(path):
    """The image series found in a DICOM folder or file list.

    Returns
    -------
    list of dict
        One per series: ``uid``, ``description``, ``modality``, ``files`` (count),
        ``frames`` (total), ``size`` ("rows x columns" of the first image).
    """
    series = []
    for uid, members in _group(_headers(path)).items():
        ds = next((d for _, d in members if "Rows" in d), members[0][1])
        series.append({
            "uid": uid, "description": str(ds.get("SeriesDescription", "")),
            "modality": str(ds.get("Modality", "")), "files": len(members),
            "frames": sum(_frame_count(*m) for m in members),
            "size": f"{ds.get('Rows', '?')}x{ds.get('Columns', '?')}"})
    return series


def _describe(series):
    return "; ".join(f"{s['uid']} ({s['modality']} {s['description']!r}, {s['files']} files)"
                     for s in series)


def _attribute(name, ds, key):
    """``ds.get(key)``; a value pydicom cannot convert is an error naming the file."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ds.get(key) if ds is not None else None
    except Exception as err:  # pydicom raises ValueError, OverflowError, ... on bad values
        raise InputError(name, f"malformed {key}: {str(err).splitlines()[0]}") from None


def _vector(name, ds, key, length):
    value = _attribute(name, ds, key)
    if value is None or isinstance(value, (str, bytes)) or not hasattr(value, "__len__") \
            or len(value) != length:
        raise InputError(name, f"missing or malformed {key}: not a volume slice")
    return _numbers(name, key, value)


def _numbers(name, key, values):
    """``values`` as finite floats, or an error naming the attribute."""
    try:
        numbers = np.array([float(v) for v in values])
    except (TypeError, ValueError):
        text = "\\".join(str(v) for v in values)
        raise InputError(name, f"malformed {key} {text!r}: not a number") from None
    if not np.isfinite(numbers).all():
        raise InputError(name, f"{key} {numbers.tolist()} is not finite")
    return numbers


def _number(name, ds, key, default):
    """A numeric attribute (e.g. RescaleSlope), ``default`` when absent or empty."""
    value = _attribute(name, ds, key)
    if value is None or value == "":
        return default
    return float(_numbers(name, key, [value])[0])


def _frame_count(name, ds) -> int:
    """NumberOfFrames (1 when absent), or an error naming the file."""
    value = _attribute(name, ds, "NumberOfFrames")
    if value is None or value == "":
        return 1
    try:
        frames = int(str(value).strip())
    except ValueError:
        raise InputError(name, f"malformed NumberOfFrames {str(value)!r}: not a whole "
                               f"number") from None
    if frames < 1:
        raise InputError(name, f"NumberOfFrames {frames}: no image")
    return frames


def _decode(name, ds):
    """``ds.pixel_array``, with a clear error when no decoder is installed."""
    try:
        return ds.pixel_array
    except Exception as err:
        syntax = ds.file_meta.get("TransferSyntaxUID") if hasattr(ds, "file_meta") else None
        if syntax is not None and syntax.is_compressed:
            packages = next((p for prefix, p in _DECODERS.items()
                             if str(syntax).startswith(prefix)), "pylibjpeg[all] or python-gdcm")
            raise UnavailableError(name, f"pixel data compressed as {syntax.name}: "
                                         f"no working decoder; install {packages}") from None
        raise InputError(name, f"cannot decode pixel data: {str(err).splitlines()[0]}") from None


def _rescale(values, slope, intercept):
    if slope == 1 and intercept == 0:
        return values
    return values.astype(np.float32) * np.float32(slope) + np.float32(intercept)


class _Plane:
    """Geometry shared by all slices: orientation, pixel spacing, size."""

    def __init__(self, name, orientation, pixel_spacing, rows, columns):
        lengths = np.linalg.norm(orientation[:3]), np.linalg.norm(orientation[3:])
        if min(lengths) < 1e-6:
            which = "row" if lengths[0] < 1e-6 else "column"
            raise InputError(name, f"ImageOrientationPatient {orientation.tolist()} has a "
                                   f"zero {which} direction: the slice has no orientation")
        if min(pixel_spacing) <= 0:
            raise InputError(name, f"PixelSpacing {pixel_spacing.tolist()} is not positive")
        self.row_dir = orientation[:3] / lengths[0]
        self.col_dir = orientation[3:] / lengths[1]
        if abs(self.row_dir @ self.col_dir) > 1e-3:
            raise InputError(name, "ImageOrientationPatient row and column directions "
                                   "are not perpendicular")
        self.normal = np.cross(self.row_dir, self.col_dir)
        self.pixel_spacing = pixel_spacing  # (between rows, between columns)
        self.size = (int(rows), int(columns))


def _stack_affine(source, plane, positions, labels, resample=False):
    """Order of the slices, the LPS affine of ``data[slice, row, column]``, and None or,
    with ``resample``, what to resample.

    ``positions`` (n, 3) are the ImagePositionPatient of the slices; ``labels`` name
    them (file names or frame numbers) in messages. With ``resample`` a tilted stack
    (gantry tilt) keeps its slices under a sheared affine, which places them exactly,
    and a stack of uneven steps (or missing slices) is to be resampled at its mean
    step: the third value is then ``(positions along the normal, the slices' new
    positions, what was done)``.
    """
    n = len(positions)
    if n < 2:
        raise InputError(source, "a single slice is not a volume (need at least 2)")
    along = positions @ plane.normal
    order = np.argsort(along, kind="stable")
    along, positions = along[order], positions[order]
    steps = np.diff(along)
    duplicate = np.flatnonzero(steps < 1e-3 * max(float(np.median(steps)), 1e-6) + 1e-6)
    if duplicate.size:
        k = duplicate[0]
        raise InputError(source, f"duplicate slices at position {along[k]:g} mm "
                                 f"({labels[order[k]]}, {labels[order[k + 1]]})")
    offsets = np.diff(positions, axis=0)
    in_plane = offsets - np.outer(steps, plane.normal)
    tilt = np.arctan2(np.linalg.norm(in_plane, axis=1), steps).max()
    done = []
    if tilt > TILT_TOLERANCE:
        if not resample:
            raise InputError(source, f"slices are tilted by {np.degrees(tilt):.3g} degrees "
                                     f"from the slice normal (gantry tilt or sheared stack): "
                                     f"--resample places them under a sheared affine")
        done.append(f"tilted by {np.degrees(tilt):.3g} degrees: kept, under a sheared affine")
    step = float(np.min(steps))
    targets = None
    if np.ptp(steps) > SPACING_TOLERANCE * step and resample:
        count = int(round((along[-1] - along[0]) / float(np.mean(steps)))) + 1
        targets = np.linspace(along[0], along[-1], count)
        done.append(f"slice steps from {steps.min():g} to {steps.max():g} mm: resampled "
                    f"(linear) to {count} slices {targets[1] - targets[0]:g} mm apart")
    elif np.ptp(steps) > SPACING_TOLERANCE * step:
        gaps = steps / step
        missing = np.abs(gaps - np.round(gaps)) < 0.05
        if np.all(missing):
            k = int(np.argmax(gaps))
            lost = int(round(gaps.sum())) - len(steps)
            raise InputError(source, f"missing slices: {lost} slice(s) of {step:g} mm absent "
                                     f"(first gap between {along[k]:g} and {along[k + 1]:g} mm)")
        raise InputError(source, f"non-uniform slice spacing: steps from {steps.min():g} to "
                                 f"{steps.max():g} mm (--resample resamples them)")
    affine = np.eye(4)
    affine[:3, 0] = (positions[-1] - positions[0]) / (n - 1 if targets is None
                                                      else len(targets) - 1)
    affine[:3, 1] = plane.col_dir * plane.pixel_spacing[0]
    affine[:3, 2] = plane.row_dir * plane.pixel_spacing[1]
    affine[:3, 3] = positions[0]
    return order, affine, (along, targets, "; ".join(done)) if done else None


def _resampled(data, along, targets):
    """The slices ``data`` at positions ``along`` (increasing) linearly interpolated at
    ``targets`` (within them), as float32."""
    upper = np.clip(np.searchsorted(along, targets, side="right"), 1, len(along) - 1)
    weight = ((targets - along[upper - 1]) / (along[upper] - along[upper - 1]))
    out = np.empty((len(targets),) + data.shape[1:], dtype=np.float32)
    for k, (u, w) in enumerate(zip(upper, weight.astype(np.float32))):
        out[k] = (1 - w) * data[u - 1].astype(np.float32) + w * data[u].astype(np.float32)
    return out


def _single_frame_volume(source, members, resample=False):
    first_name, first = members[0]
    orientation = _vector(first_name, first, "ImageOrientationPatient", 6)
    pixel_spacing = _vector(first_name, first, "PixelSpacing", 2)
    sizes = defaultdict(int)
    for name, ds in members:
        sizes[(int(ds.Rows), int(ds.Columns))] += 1
        if not np.allclose(_vector(name, ds, "ImageOrientationPatient", 6), orientation,
                           atol=1e-4):
            raise InputError(source, f"slices with different orientations ({first_name}, {name})")
        if not np.allclose(_vector(name, ds, "PixelSpacing", 2), pixel_spacing, rtol=1e-4):
            raise InputError(source, f"slices with different pixel spacing ({first_name}, {name})")
    if len(sizes) > 1:
        listing = ", ".join(f"{r}x{c} ({k} files)" for (r, c), k in sizes.items())
        raise InputError(source, f"mixed image sizes in one series: {listing}")
    plane = _Plane(first_name, orientation, pixel_spacing, first.Rows, first.Columns)
    positions = np.array([_vector(n, ds, "ImagePositionPatient", 3) for n, ds in members])
    labels = [os.path.basename(n) for n, _ in members]
    order, affine, resampling = _stack_affine(source, plane, positions, labels, resample)
    slices = []
    rescaled = False
    for index in order:
        name = members[index][0]
        try:
            ds = _read(name)
        except Exception as err:
            raise InputError(name, f"cannot read DICOM file: {err}") from None
        values = _decode(name, ds)
        if values.shape != plane.size:
            raise InputError(name, f"pixel data of shape {values.shape}, not one grey image "
                                   f"of {plane.size[0]}x{plane.size[1]}")
        slope = _number(name, ds, "RescaleSlope", 1.0)
        intercept = _number(name, ds, "RescaleIntercept", 0.0)
        rescaled |= (slope, intercept) != (1.0, 0.0)
        slices.append((values, slope, intercept))
    if rescaled:
        data = np.empty((len(slices),) + plane.size, dtype=np.float32)
        for k, (values, slope, intercept) in enumerate(slices):
            data[k] = _rescale(values, slope, intercept)
    else:
        data = np.stack([values for values, _, _ in slices])
    if resampling is None:
        return data, affine, None
    along, targets, done = resampling
    if targets is not None:
        data = _resampled(data, along, targets)
    return data, affine, done


def _item(ds, *path):
    """``ds.<seq>[0].<seq>[0]...`` or None."""
    for key in path:
        seq = ds.get(key) if ds is not None else None
        if not seq:
            return None
        ds = seq[0]
    return ds


def _frame_attr(per_frame, shared, seq, key):
    for source in (per_frame, shared):
        item = _item(source, seq)
        if item is not None and key in item:
            return item.get(key)
    return None


def _multi_frame_volume(name, _header, resample=False):
    try:
        ds = _read(name)
    except Exception as err:
        raise InputError(name, f"cannot read DICOM file: {err}") from None
    frames = _frame_count(name, ds)
    values = _decode(name, ds)
    if values.ndim != 3 or values.shape[0] != frames:
        raise InputError(name, f"pixel data of shape {values.shape}: not {frames} grey frames")
    shared = _item(ds, "SharedFunctionalGroupsSequence")
    per_frame = ds.get("PerFrameFunctionalGroupsSequence")
    slopes = np.ones(frames)
    intercepts = np.zeros(frames)
    if per_frame:  # enhanced multi-frame: geometry in the functional groups
        positions, orientation, pixel_spacing = [], None, None
        for k, item in enumerate(per_frame):
            ipp = _frame_attr(item, shared, "PlanePositionSequence", "ImagePositionPatient")
            iop = _frame_attr(item, shared, "PlaneOrientationSequence", "ImageOrientationPatient")
            spacing = _frame_attr(item, shared, "PixelMeasuresSequence", "PixelSpacing")
            if ipp is None or iop is None or spacing is None:
                raise InputError(name, f"frame {k + 1} lacks its position, orientation or "
                                       f"pixel spacing")
            iop = _numbers(name, "ImageOrientationPatient", iop)
            if orientation is not None and not np.allclose(iop, orientation, atol=1e-4):
                raise InputError(name, "frames with different orientations")
            orientation = iop
            pixel_spacing = _numbers(name, "PixelSpacing", spacing)
            positions.append(_numbers(name, "ImagePositionPatient", ipp))
            transform = _item(item, "PixelValueTransformationSequence")
            if transform is None:
                transform = _item(shared, "PixelValueTransformationSequence")
            slopes[k] = _number(name, transform, "RescaleSlope", 1.0)
            intercepts[k] = _number(name, transform, "RescaleIntercept", 0.0)
        positions = np.array(positions)
    else:  # legacy multi-frame (e.g. RT dose): one position plus frame offsets
        orientation = _vector(name, ds, "ImageOrientationPatient", 6)
        pixel_spacing = _vector(name, ds, "PixelSpacing", 2)
        origin = _vector(name, ds, "ImagePositionPatient", 3)
        offsets = ds.get("GridFrameOffsetVector")
        if offsets is None or len(offsets) != frames:
            raise InputError(name, "multi-frame file without per-frame positions "
                                   "(no functional groups or GridFrameOffsetVector)")
        plane = _Plane(name, orientation, pixel_spacing, ds.Rows, ds.Columns)
        offsets = _numbers(name, "GridFrameOffsetVector", offsets)
        positions = origin + np.outer(offsets, plane.normal)
        slopes[:] = (_number(name, ds, "RescaleSlope", 1.0)
                     * _number(name, ds, "DoseGridScaling", 1.0))
        intercepts[:] = _number(name, ds, "RescaleIntercept", 0.0)
    plane = _Plane(name, orientation, pixel_spacing, ds.Rows, ds.Columns)
    order, affine, resampling = _stack_affine(name, plane, positions,
                                              [f"frame {k + 1}" for k in range(frames)], resample)
    values = values[order]
    slopes, intercepts = slopes[order], intercepts[order]
    if np.any(slopes != 1) or np.any(intercepts != 0):
        values = (values.astype(np.float32) * slopes[:, None, None].astype(np.float32)
                  + intercepts[:, None, None].astype(np.float32))
    if resampling is None:
        return np.ascontiguousarray(values), affine, None
    along, targets, done = resampling
    return (values if targets is None else _resampled(values, along, targets)), affine, done


def _series_of_file(path, groups):
    """For one single-frame file, its whole series from the same folder (as viewers do):
    the single-frame files of that series, each instance once (other files of the
    named file's own SOPInstanceUID are copies of it, not slices)."""
    (uid, members), = groups.items()
    name, ds = members[0]
    if _frame_count(name, ds) > 1 or _is_mosaic(ds):  # a volume of its own
        return groups
    seen = {str(ds.get("SOPInstanceUID", ""))}
    series = [(name, ds)]
    folder = os.path.dirname(os.path.abspath(path))
    for other, sibling in _headers(folder, siblings_of=_sop_class(ds)):
        if os.path.samefile(other, name) or str(sibling.get("SeriesInstanceUID", "unknown")) != uid:
            continue
        instance = str(sibling.get("SOPInstanceUID", ""))
        if instance in seen and instance:
            continue
        if _frame_count(other, sibling) == 1:
            seen.add(instance)
            series.append((other, sibling))
    return {uid: series}


def _is_mosaic(ds) -> bool:
    """A Siemens MOSAIC image: the slices of a volume tiled in one frame (fMRI, DWI)."""
    return "MOSAIC" in [str(value).upper() for value in ds.get("ImageType", [])]


def _mosaic_volume(name):
    """The volume of one MOSAIC file, ``(data[slice, row, column], LPS affine)``, unpacked
    by nibabel's reader of Siemens' private (CSA) header, which holds the number of
    slices and the slice normal (the file's own position is the mosaic's corner)."""
    try:
        ds = _read(name)
    except Exception as err:
        raise InputError(name, f"cannot read DICOM file: {err}") from None
    _decode(name, ds)  # a missing decoder named as for other files
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # nibabel calls its DICOM readers experimental
        from nibabel.nicom import dicomwrappers

        try:
            wrapper = dicomwrappers.wrapper_from_data(ds)
            if not isinstance(wrapper, dicomwrappers.MosaicWrapper):
                raise InputError(name, "MOSAIC image without Siemens' CSA header: the number "
                                       "of its slices is unknown")
            values = wrapper.get_unscaled_data()  # [row, column, slice]
            affine = np.asarray(wrapper.affine, dtype=np.float64)
        except InputError:
            raise
        except Exception as err:
            raise InputError(name, f"MOSAIC image that cannot be unpacked: "
                                   f"{str(err).splitlines()[0]}") from None
    values = _rescale(values, _number(name, ds, "RescaleSlope", 1.0),
                      _number(name, ds, "RescaleIntercept", 0.0))
    return values.transpose(2, 0, 1), affine[:, [2, 0, 1, 3]]


def _mosaic_series(source, members, volume_index):
    """The chosen volume of a series of MOSAIC files (one volume each, in the order of
    their InstanceNumber)."""
    members = sorted(members, key=lambda m: (_number(*m, "InstanceNumber", 0), m[0]))
    if volume_index is None:
        if len(members) > 1:
            raise SeveralVolumesError(source, len(members))
        volume_index = 0
    elif not 0 <= volume_index < len(members):
        raise InputError(source, f"volume index {volume_index} out of range "
                                 f"0..{len(members) - 1}")
    data, affine = _mosaic_volume(members[volume_index][0])
    return data, affine, {"volume_index": int(volume_index), "volumes": len(members)}


def read_dicom(path, *, series=None, volume_index=None, resample=None):
    """Read a DICOM series (folder, file list or one multi-frame file).

    Parameters
    ----------
    path : str or list of str
        A folder, a list of files, a multi-frame file, or one slice of a series (the
        files of the same series in its folder are read with it).
    series : str, optional
        SeriesInstanceUID to use when several series are present.
    volume_index : int, optional
        Which volume of a series of Siemens MOSAIC files (one volume each, a time
        series or diffusion directions, by InstanceNumber); a MOSAIC file named alone
        is its own volume.
    resample : bool, optional
        Read a gantry-tilted (sheared) stack under its sheared affine, which places
        every slice exactly, and resample a stack of uneven steps or missing slices
        at its mean step (linear, float32), instead of refusing them; ``meta
        ["resampled"]`` says what was done (None: nothing was needed). A stack counts
        as tilted beyond ``TILT_TOLERANCE`` (1e-3 rad, 0.06 degrees: 0.3 mm over a
        30 cm stack) and uneven when its steps differ by more than
        ``SPACING_TOLERANCE`` (0.1 %) of the smallest.

    Returns
    -------
    Volume
        ``data[slice, row, column]`` (rescaled: float32 when any RescaleSlope/Intercept
        is not 1/0, else the stored integer type), ``affine`` LPS index-to-world,
        ``space="LPS"``, ``meta`` with ``series_uid``, ``series`` (all series found),
        ``files`` (count), ``modality``, ``description``.

    Raises
    ------
    InputError
        No images; several series and no ``series``; missing geometry; mixed sizes,
        orientations or pixel spacings; duplicate or missing slices; non-uniform
        spacing; gantry tilt; undecodable or truncated pixel data; ``volume_index``
        for a series that is not of MOSAIC files, or out of range.
    SeveralVolumesError
        A series of several MOSAIC volumes and no ``volume_index``.
    UnavailableError
        Compressed pixel data with no decoder installed (names the package).
    """
    source = ", ".join(map(str, path)) if isinstance(path, (list, tuple)) else os.fspath(path)
    headers = _headers(path)
    groups = _group(headers)
    if isinstance(path, (str, os.PathLike)) and [n for n, _ in headers] == [os.fspath(path)]:
        groups = _series_of_file(path, groups)  # one image file named (not a DICOMDIR)
    found = [{"uid": uid, "description": str(m[0][1].get("SeriesDescription", "")),
              "modality": str(m[0][1].get("Modality", "")), "files": len(m)}
             for uid, m in groups.items()]
    if series is None:
        if len(groups) > 1:
            raise InputError(source, f"{len(groups)} series found, choose one with --series: "
                                     f"{_describe(found)}")
        series = next(iter(groups))
    elif series not in groups:
        raise InputError(source, f"no series {series!r}; found: {_describe(found)}")
    members = groups[series]
    for name, ds in members:
        if "Rows" not in ds or "Columns" not in ds:
            _broken(name, ds)
    mosaics = [m for m in members if _is_mosaic(m[1])]
    extra = {}
    if volume_index is not None and not mosaics:
        raise InputError(source, f"--volume-index {volume_index} applies only to a series of "
                                 f"Siemens MOSAIC volumes")
    multi = [m for m in members if _frame_count(*m) > 1]
    if mosaics:
        if len(mosaics) < len(members):
            raise InputError(source, f"series {series} mixes {len(mosaics)} MOSAIC file(s) "
                                     f"with {len(members) - len(mosaics)} other(s)")
        data, affine, extra = _mosaic_series(source, mosaics, volume_index)
    elif multi:
        if len(members) > 1:
            raise InputError(source, f"series {series} mixes {len(multi)} multi-frame file(s) "
                                     f"with {len(members) - len(multi)} other(s)")
        data, affine, done = _multi_frame_volume(*multi[0], resample=resample)
    else:
        data, affine, done = _single_frame_volume(source, members, resample)
    if not mosaics:
        extra = {"resampled": done} if resample else {}
    if data.dtype.kind not in "biuf":
        raise InputError(source, f"pixel type {data.dtype} is not a grey value")
    first = members[0][1]
    meta = {"series_uid": series, "series": found, "files": len(members),
            "modality": str(first.get("Modality", "")),
            "description": str(first.get("SeriesDescription", "")), **extra}
    return Volume(data=np.ascontiguousarray(data), affine=affine, space="LPS", source=source,
                  format="dicom", meta=meta)


LOADERS = [Loader("dicom", SUFFIXES, sniff_dicom, read_dicom,
                  ("series", "volume_index", "resample"))]
