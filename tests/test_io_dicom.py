"""DICOM series and world coordinates: NIfTI vs DICOM vs raw of one object."""

import os
import shutil

import numpy as np
import pytest

import mtiso
from mtiso.errors import InputError, UnavailableError
from mtiso.volume import to_space

pydicom = pytest.importorskip("pydicom")
from pydicom.data import get_testdata_file  # noqa: E402
from pydicom.dataset import Dataset, FileMetaDataset  # noqa: E402
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid  # noqa: E402
from pydicom.valuerep import format_number_as_ds  # noqa: E402

FLIP_XY = np.diag([-1.0, -1.0, 1.0, 1.0])


def _describe_int16_pixels(ds, shape):
    """Pixel module attributes of signed 16-bit greyscale frames of ``shape`` (rows, columns)."""
    ds.Rows, ds.Columns = shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 1


def _ds(values):
    return [format_number_as_ds(float(v)) for v in values]


def write_series(folder, stored, affine_lps, *, slope=1.0, intercept=0.0, series_uid=None,
                 seed=0, description="test", prefix="img"):
    """Write ``stored`` (n, rows, cols) int16 as one file per slice, shuffled on disk.

    ``affine_lps`` maps (slice, row, column) to LPS mm like the loader's affine: column 0
    is the slice step, column 1 the step down the rows, column 2 along a row.
    File names and InstanceNumber are in a random order, not the slice order.
    """
    os.makedirs(folder, exist_ok=True)
    series_uid = series_uid or generate_uid()
    study_uid = generate_uid()
    row_step, col_step = affine_lps[:3, 2], affine_lps[:3, 1]
    row_dir = row_step / np.linalg.norm(row_step)
    col_dir = col_step / np.linalg.norm(col_step)
    n = stored.shape[0]
    shuffle = np.random.default_rng(seed).permutation(n)
    paths = []
    for k in range(n):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.StudyInstanceUID = study_uid
        ds.SeriesInstanceUID = series_uid
        ds.SeriesDescription = description
        ds.Modality = "CT"
        ds.InstanceNumber = int(shuffle[k]) + 1
        _describe_int16_pixels(ds, stored.shape[1:])
        ds.ImageOrientationPatient = _ds([*row_dir, *col_dir])
        ds.ImagePositionPatient = _ds(affine_lps[:3, 3] + k * affine_lps[:3, 0])
        ds.PixelSpacing = _ds([np.linalg.norm(col_step), np.linalg.norm(row_step)])
        ds.SliceThickness = format_number_as_ds(float(np.linalg.norm(affine_lps[:3, 0])))
        ds.RescaleSlope = format_number_as_ds(slope)
        ds.RescaleIntercept = format_number_as_ds(intercept)
        ds.PixelData = np.ascontiguousarray(stored[k], dtype="<i2").tobytes()
        path = os.path.join(folder, f"{prefix}{shuffle[k]:04d}.dcm")
        ds.save_as(path, enforce_file_format=True)
        paths.append(path)
    return paths


def _rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


SHAPE = (20, 18, 16)
SPACING = (1.2, 0.9, 1.1)
SLOPE, INTERCEPT = 0.5, -1000.0
CENTRE_RAS = np.array([3.0, -2.0, 5.0])


def oblique_ras_affine():
    """Rotated and flipped (negative determinant) index-to-RAS matrix."""
    linear = _rotation((1, 2, 3), 25) @ np.diag(SPACING) @ np.diag([1, -1, 1])
    affine = np.eye(4)
    affine[:3, :3] = linear
    index_centre = (np.array(SHAPE) - 1) / 2
    affine[:3, 3] = CENTRE_RAS + np.array([0.4, -0.3, 0.2]) - linear @ index_centre
    return affine


def stored_object(affine_ras):
    """int16 samples of a tilted ellipsoid field (world RAS), and their scaled values."""
    index = np.stack(np.meshgrid(*map(np.arange, SHAPE), indexing="ij"), -1).reshape(-1, 3)
    world = index @ affine_ras[:3, :3].T + affine_ras[:3, 3]
    local = (world - CENTRE_RAS) @ _rotation((0, 1, 1), 40).T / np.array([7.0, 5.0, 4.0])
    field = 1000.0 * (1.0 - np.linalg.norm(local, axis=1))
    stored = np.round((field - INTERCEPT) / SLOPE).astype(np.int16).reshape(SHAPE)
    return stored, (stored.astype(np.float32) * np.float32(SLOPE) + np.float32(INTERCEPT))


def _outward(surface, centre):
    v, f = surface.vertices, surface.faces
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    proper = np.linalg.norm(normals, axis=1) > 1e-9  # a level at a sample gives slivers
    facing = np.einsum("ij,ij->i", normals, v[f].mean(axis=1) - centre)[proper]
    return proper.mean() > 0.9 and np.all(facing > 0)


def test_nifti_dicom_raw_coincide_in_world_space(tmp_path):
    nib = pytest.importorskip("nibabel")
    affine_ras = oblique_ras_affine()
    assert np.linalg.det(affine_ras) < 0
    stored, values = stored_object(affine_ras)

    image = nib.Nifti1Image(stored, affine_ras)
    image.header.set_slope_inter(SLOPE, INTERCEPT)
    nib.save(image, tmp_path / "object.nii.gz")
    write_series(tmp_path / "series", stored, FLIP_XY @ affine_ras, slope=SLOPE,
                 intercept=INTERCEPT, seed=3)
    values.astype(">f4").tofile(tmp_path / "object.raw")

    nifti = mtiso.load(str(tmp_path / "object.nii.gz"))
    dicom = mtiso.load(str(tmp_path / "series"))
    raw = mtiso.load(str(tmp_path / "object.raw"), shape=SHAPE, dtype="float32",
                     byte_order="big", spacing=SPACING, origin=(10, 20, 30))
    assert (nifti.space, dicom.space, raw.space) == ("RAS", "LPS", "physical")
    np.testing.assert_array_equal(dicom.data, nifti.data)  # slice order from positions
    np.testing.assert_array_equal(raw.data, nifti.data)

    def surface(volume):
        return mtiso.extract(volume.data, 0.0, affine=volume.affine, close=True)

    from_nifti = surface(nifti)
    from_dicom_ras = surface(to_space(dicom, "ras"))
    from_dicom_lps = surface(dicom)
    from_raw = surface(raw)
    assert len(from_nifti.faces) > 500
    np.testing.assert_allclose(from_dicom_ras.vertices, from_nifti.vertices, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(from_dicom_ras.faces, from_nifti.faces)
    lps_of_nifti = from_nifti.vertices * [-1, -1, 1]
    np.testing.assert_allclose(from_dicom_lps.vertices, lps_of_nifti, rtol=0, atol=1e-4)
    raw_to_ras = affine_ras @ np.linalg.inv(raw.affine)
    raw_in_ras = from_raw.vertices @ raw_to_ras[:3, :3].T + raw_to_ras[:3, 3]
    np.testing.assert_allclose(raw_in_ras, from_nifti.vertices, rtol=0, atol=1e-4)

    centre_raw = np.linalg.inv(raw_to_ras) @ [*CENTRE_RAS, 1]
    assert _outward(from_nifti, CENTRE_RAS)
    assert _outward(from_dicom_lps, CENTRE_RAS * [-1, -1, 1])
    assert _outward(from_raw, centre_raw[:3])
    for s in (from_dicom_ras, from_dicom_lps, from_raw):
        assert s.volume == pytest.approx(from_nifti.volume, rel=1e-6)
    assert from_nifti.volume > 0


def simple_affine(step=2.0):
    affine = np.eye(4)
    affine[:3, 0] = (0, 0, step)
    affine[:3, 1] = (0, 0.8, 0)
    affine[:3, 2] = (0.7, 0, 0)
    affine[:3, 3] = (-10, -20, 30)
    return affine


def stack(n=6, rows=8, cols=9):
    return (np.arange(n * rows * cols) % 97).astype(np.int16).reshape(n, rows, cols)


def test_series_geometry_rescale_and_file_order(tmp_path):
    stored = stack()
    write_series(tmp_path, stored, simple_affine(), slope=2.0, intercept=-5.0, seed=1)
    volume = mtiso.load(str(tmp_path))
    np.testing.assert_array_equal(volume.data, stored * 2.0 - 5.0)
    np.testing.assert_allclose(volume.affine, simple_affine(), atol=1e-9)
    assert volume.spacing == pytest.approx((2.0, 0.8, 0.7))
    assert volume.meta["files"] == 6 and volume.format == "dicom"


def test_file_list_loads_like_the_folder(tmp_path):
    paths = write_series(tmp_path, stack(), simple_affine(), seed=2)
    from_list = mtiso.load(sorted(paths, reverse=True))
    np.testing.assert_array_equal(from_list.data, mtiso.load(str(tmp_path)).data)
    assert from_list.data.dtype == np.int16  # no rescale: stored type kept


def _expect(path, pattern, error=InputError, **options):
    with pytest.raises(error, match=pattern):
        mtiso.load(str(path), **options)


def test_duplicate_slice(tmp_path):
    paths = write_series(tmp_path, stack(), simple_affine())
    shutil.copy(paths[2], tmp_path / "copy.dcm")
    _expect(tmp_path, "duplicate slices")


def test_missing_slice(tmp_path):
    paths = write_series(tmp_path, stack(), simple_affine(), seed=0)
    positions = [float(pydicom.dcmread(p).ImagePositionPatient[2]) for p in paths]
    os.remove(paths[int(np.argsort(positions)[3])])
    _expect(tmp_path, r"missing slices: 1 slice\(s\) of 2 mm")


def test_non_uniform_spacing(tmp_path):
    paths = write_series(tmp_path, stack(), simple_affine())
    ds = pydicom.dcmread(paths[0])
    ds.ImagePositionPatient = _ds(np.array(ds.ImagePositionPatient, float) + [0, 0, 0.7])
    ds.save_as(paths[0])
    _expect(tmp_path, "non-uniform slice spacing: steps from 1.3 to 2 mm")


def test_gantry_tilt(tmp_path):
    tilted = simple_affine()
    tilted[:3, 0] = (0, 0.3, 2.0)  # each slice shifted along the columns
    write_series(tmp_path, stack(), tilted)
    _expect(tmp_path, "tilted by 8.53 degrees from the slice normal .*: --resample places "
                      "them under a sheared affine")


def test_a_tilted_stack_resampled_keeps_its_slices_under_a_sheared_affine(tmp_path):
    tilted = simple_affine()
    tilted[:3, 0] = (0, 0.3, 2.0)
    stored = stack()
    write_series(tmp_path, stored, tilted)
    volume = mtiso.load(str(tmp_path), resample=True)
    np.testing.assert_array_equal(volume.data, stored)  # no sample interpolated
    np.testing.assert_allclose(volume.affine, tilted, atol=1e-9)
    assert volume.meta["resampled"] == "tilted by 8.53 degrees: kept, under a sheared affine"
    regular = tmp_path / "regular"
    write_series(regular, stored, simple_affine())
    assert mtiso.load(str(regular), resample=True).meta["resampled"] is None  # not needed
    assert "resampled" not in mtiso.load(str(regular)).meta


def test_uneven_steps_resampled_linearly_at_the_mean_step(tmp_path):
    positions = np.array([0.0, 2.0, 4.0, 7.0, 9.0, 11.0])  # one step of 3 mm among 2 mm
    values = np.repeat(positions[:, None, None], 4, axis=1).repeat(5, axis=2)  # value = z
    affine = simple_affine()
    paths = write_series(tmp_path, (values * 10).astype(np.int16), affine)
    for path in paths:  # move slice k from 2 k to positions[k]
        ds = pydicom.dcmread(path)
        z = float(ds.ImagePositionPatient[2]) - affine[2, 3]
        ds.ImagePositionPatient = _ds(affine[:3, 3] + [0, 0, positions[int(round(z / 2))]])
        ds.save_as(path)
    _expect(tmp_path, r"non-uniform slice spacing: steps from 2 to 3 mm \(--resample "
                      r"resamples them\)")
    volume = mtiso.load(str(tmp_path), resample=True)
    assert volume.data.dtype == np.float32 and volume.data.shape == (6, 4, 5)
    np.testing.assert_allclose(volume.affine[:3, 0], (0, 0, 2.2))  # 11 mm in 5 steps
    # a linear field stays exactly linear: the value at new slice k is 10 z
    np.testing.assert_allclose(volume.data[:, 0, 0], 10 * 2.2 * np.arange(6), rtol=1e-6)
    assert volume.meta["resampled"] == ("slice steps from 2 to 3 mm: resampled (linear) to "
                                        "6 slices 2.2 mm apart")


def test_the_report_says_what_was_resampled(tmp_path):
    import json

    from click.testing import CliRunner

    from mtiso.cli.main import cli

    tilted = simple_affine()
    tilted[:3, 0] = (0, 0.3, 2.0)
    write_series(tmp_path / "dicom", stack(), tilted)
    result = CliRunner().invoke(cli, ["extract", str(tmp_path / "dicom"), "--resample", "-l",
                                      "40", "-o", str(tmp_path / "m.ply"), "--report",
                                      str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["input"]["resampled"] == "tilted by 8.53 degrees: kept, under a sheared affine"
    assert "resampled   tilted by 8.53 degrees" in result.stderr


def test_resample_applies_to_dicom_only(tmp_path):
    np.save(tmp_path / "v.npy", np.zeros((3, 3, 3)))
    _expect(tmp_path / "v.npy", "option 'resample' does not apply to npy input",
            resample=True)


def test_mixed_sizes(tmp_path):
    write_series(tmp_path, stack(), simple_affine(), series_uid="1.2.3.4")
    smaller = tmp_path / "small"
    write_series(smaller, stack(n=1, rows=5), simple_affine() @ np.diag([1, 1, 1, 1]),
                 series_uid="1.2.3.4")
    _expect(tmp_path, r"mixed image sizes in one series: 8x9 \(6 files\), 5x9 \(1 files\)")


def test_several_series_listed_and_one_picked(tmp_path):
    write_series(tmp_path / "a", stack(), simple_affine(), series_uid="1.2.3.1",
                 description="first")
    write_series(tmp_path / "b", stack(n=4), simple_affine(), series_uid="1.2.3.2",
                 description="second")
    _expect(tmp_path, r"2 series found, choose one with --series: 1\.2\.3\.1 .*'first'.*1\.2\.3\.2")
    assert mtiso.load(str(tmp_path), series="1.2.3.2").shape == (4, 8, 9)
    _expect(tmp_path, "no series '9.9'", series="9.9")


def test_single_slice_is_not_a_volume(tmp_path):
    shutil.copy(get_testdata_file("CT_small.dcm"), tmp_path)
    _expect(tmp_path / "CT_small.dcm", "a single slice is not a volume")


def test_shipped_multiframe_rt_dose_loads():
    path = get_testdata_file("rtdose.dcm")
    ds = pydicom.dcmread(path)
    volume = mtiso.load(path)
    assert volume.shape == (int(ds.NumberOfFrames), ds.Rows, ds.Columns)
    np.testing.assert_allclose(volume.data, ds.pixel_array * float(ds.DoseGridScaling),
                               rtol=1e-6)
    offsets = np.array(ds.GridFrameOffsetVector, float)
    np.testing.assert_allclose(volume.affine[:3, 0], (0, 0, offsets[1] - offsets[0]))
    np.testing.assert_allclose(volume.affine[:3, 3], np.array(ds.ImagePositionPatient, float))


def _copies_at_positions(tmp_path, name, count=3):
    source = pydicom.dcmread(get_testdata_file(name))
    for k in range(count):
        source.ImagePositionPatient = _ds([0, 0, 2.0 * k])
        source.SOPInstanceUID = generate_uid()
        source.save_as(tmp_path / f"{k}.dcm")


def test_compressed_without_decoder_names_the_package(tmp_path):
    _copies_at_positions(tmp_path, "MR_small_jpeg_ls_lossless.dcm")
    try:
        pydicom.dcmread(tmp_path / "0.dcm").pixel_array
        pytest.skip("a JPEG-LS decoder is installed")
    except Exception:
        pass
    _expect(tmp_path, "compressed as JPEG-LS Lossless.*install pyjpegls", UnavailableError)


def test_truncated_pixel_data(tmp_path):
    _copies_at_positions(tmp_path, "MR_truncated.dcm")
    _expect(tmp_path, "cannot decode pixel data")


def test_folder_without_dicom(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    _expect(tmp_path, "no DICOM image files found")


def test_enhanced_multiframe_with_functional_groups(tmp_path):
    """Frames stored out of order, geometry and rescale in the functional groups."""
    from pydicom.sequence import Sequence

    stored = stack(n=5)
    affine = simple_affine(step=1.5)
    order = [3, 0, 4, 1, 2]
    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.2.1"  # Enhanced CT
    ds.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID
    ds.SeriesInstanceUID = generate_uid()
    ds.Modality = "CT"
    ds.NumberOfFrames = len(order)
    _describe_int16_pixels(ds, stored.shape[1:])
    shared = Dataset()
    orientation, measures, transform = Dataset(), Dataset(), Dataset()
    orientation.ImageOrientationPatient = _ds([*affine[:3, 2] / 0.7, *affine[:3, 1] / 0.8])
    measures.PixelSpacing = _ds([0.8, 0.7])
    measures.SliceThickness = "1.5"
    transform.RescaleSlope, transform.RescaleIntercept = "3", "-7"
    shared.PlaneOrientationSequence = Sequence([orientation])
    shared.PixelMeasuresSequence = Sequence([measures])
    shared.PixelValueTransformationSequence = Sequence([transform])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    frames = []
    for k in order:
        position = Dataset()
        position.ImagePositionPatient = _ds(affine[:3, 3] + k * affine[:3, 0])
        item = Dataset()
        item.PlanePositionSequence = Sequence([position])
        frames.append(item)
    ds.PerFrameFunctionalGroupsSequence = Sequence(frames)
    ds.PixelData = np.ascontiguousarray(stored[order], dtype="<i2").tobytes()
    ds.save_as(tmp_path / "enhanced.dcm", enforce_file_format=True)

    volume = mtiso.load(str(tmp_path / "enhanced.dcm"))
    np.testing.assert_array_equal(volume.data, stored * 3.0 - 7.0)
    np.testing.assert_allclose(volume.affine, affine, atol=1e-9)


def test_one_slice_file_loads_its_series_from_the_folder(tmp_path):
    paths = write_series(tmp_path, stack(), simple_affine(), series_uid="1.2.3.9")
    write_series(tmp_path, stack(n=3), simple_affine(), series_uid="1.2.3.8", prefix="other")
    volume = mtiso.load(paths[2])
    np.testing.assert_array_equal(volume.data, mtiso.load(str(tmp_path), series="1.2.3.9").data)


def _info(*args):
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    return CliRunner().invoke(cli, ["info", *map(str, args)], catch_exceptions=False)


def _fails(result, code, message):
    """Exit ``code`` with exactly ``Error: <message>`` on stderr, no traceback."""
    assert result.exit_code == code, result.output
    assert result.stderr == f"Error: {message}\n"


def _by_position(paths):
    return [paths[k] for k in np.argsort([float(pydicom.dcmread(p).ImagePositionPatient[2])
                                          for p in paths])]


@pytest.mark.parametrize("which", [-1, 5])
@pytest.mark.parametrize("size, inside", [(300, "ImplementationClassUID"),
                                          (600, "SeriesInstanceUID")])
def test_a_truncated_slice_is_an_error_naming_it(tmp_path, which, size, inside):
    """The last slice cut short used to vanish (11 of 12 slices, exit 0), a middle one
    to show up as "missing slices"; from the folder or from another slice alike."""
    paths = _by_position(write_series(tmp_path, stack(n=12), simple_affine()))
    cut = paths[which]
    with open(cut, "r+b") as f:
        f.truncate(size)
    for named in (tmp_path, paths[0]):
        _fails(_info(named), 3, f"{cut}: truncated DICOM file: it ends inside {inside} "
                                f"({size} bytes)")


def test_an_empty_slice_file_is_an_error_naming_it(tmp_path):
    """Disk full leaves empty files: an empty .dcm in a series folder is not skipped."""
    paths = _by_position(write_series(tmp_path, stack(n=12), simple_affine()))
    open(paths[-1], "wb").close()
    (tmp_path / "notes.txt").write_text("other files are skipped")
    _fails(_info(tmp_path), 3, f"{paths[-1]}: not a DICOM file (0 bytes: truncated?)")


def test_an_image_file_without_its_image_attributes_is_named(tmp_path):
    paths = write_series(tmp_path, stack(), simple_affine())
    ds = pydicom.dcmread(paths[1])
    del ds.Rows, ds.Columns, ds.PixelData
    ds.save_as(paths[1])
    _fails(_info(tmp_path), 3, f"{paths[1]}: truncated or corrupt DICOM file: a CT Image "
                               f"Storage without its image attributes (Rows, Columns)")


def test_one_named_file_is_read_whatever_its_neighbours(tmp_path):
    """pydicom's rtdose_1frame.dcm sits beside badVR.dcm (NumberOfFrames "1A") and other
    copies of the same instance: it is read on its own, and it is one frame."""
    folder = os.path.dirname(get_testdata_file("rtdose_1frame.dcm"))
    assert os.path.exists(os.path.join(folder, "badVR.dcm"))
    _fails(_info(os.path.join(folder, "rtdose_1frame.dcm")), 3,
           f"{os.path.join(folder, 'rtdose_1frame.dcm')}: a single slice is not a volume "
           f"(need at least 2)")
    # a slice of a good series beside unreadable and unrelated DICOM files
    paths = write_series(tmp_path, stack(), simple_affine())
    for name in ("badVR.dcm", "UN_sequence.dcm", "rtdose.dcm"):
        shutil.copy(get_testdata_file(name), tmp_path)
    (tmp_path / "junk.dcm").write_bytes(b"\0" * 128 + b"DICM" + b"\xff" * 40)
    assert mtiso.load(paths[3]).shape == (6, 8, 9)


def _edit(paths, key, value):
    """Store ``value`` as the raw text of ``key`` (pydicom refuses to set bad numbers)."""
    for path in paths:
        ds = pydicom.dcmread(path)
        ds[key]._value = value
        ds.save_as(path)


@pytest.mark.parametrize("key, value, every, problem", [
    ("RescaleSlope", "abc", False, "malformed RescaleSlope 'abc': not a number"),
    ("ImagePositionPatient", ["nan", "0", "0"], False,
     "ImagePositionPatient [nan, 0.0, 0.0] is not finite"),
    ("ImageOrientationPatient", ["0"] * 6, True,
     "ImageOrientationPatient [0.0, 0.0, 0.0, 0.0, 0.0, 0.0] has a zero row direction: "
     "the slice has no orientation"),
    ("PixelSpacing", ["0", "0.7"], True, "PixelSpacing [0.0, 0.7] is not positive"),
    ("ImageOrientationPatient", ["1", "0", "0", "1", "0", "0"], True,
     "ImageOrientationPatient row and column directions are not perpendicular"),
])
def test_bad_geometry_and_rescale_say_what_is_wrong(tmp_path, key, value, every, problem):
    paths = sorted(write_series(tmp_path, stack(), simple_affine()))
    _edit(paths if every else paths[2:3], key, value)
    _fails(_info(tmp_path), 3, f"{paths[0] if every else paths[2]}: {problem}")


def test_malformed_number_of_frames(tmp_path):
    shutil.copy(get_testdata_file("badVR.dcm"), tmp_path)
    _fails(_info(tmp_path / "badVR.dcm"), 3,
           f"{tmp_path / 'badVR.dcm'}: malformed NumberOfFrames '1A': not a whole number")


def test_dicomdir_reads_the_series_it_references():
    dicomdir = get_testdata_file("DICOMDIR")
    with pytest.raises(InputError) as several:
        mtiso.load(dicomdir)
    assert str(several.value).startswith(f"{dicomdir}: 13 series found, choose one with "
                                         f"--series: ")
    volume = mtiso.load(dicomdir, series="1.3.6.1.4.1.5962.1.1.0.0.0.1194734704.16302.0.6")
    assert volume.shape == (5, 16, 16) and volume.meta["files"] == 5


# --- Siemens MOSAIC (nibabel's test data: a two-volume diffusion series) ---------------

@pytest.fixture
def mosaic_series(tmp_path):
    """The two MOSAIC files of nibabel's test data (b = 0 and b = 1000, one series)."""
    import gzip

    import nibabel

    data = os.path.join(os.path.dirname(nibabel.__file__), "nicom", "tests", "data")
    folder = tmp_path / "dwi"
    folder.mkdir()
    for b in (0, 1000):
        with gzip.open(os.path.join(data, f"siemens_dwi_{b}.dcm.gz")) as packed:
            (folder / f"b{b}.dcm").write_bytes(packed.read())
    return folder


def test_a_mosaic_file_is_a_volume_with_its_slices_in_place(mosaic_series):
    path = mosaic_series / "b1000.dcm"
    volume = mtiso.load(str(path))
    assert volume.data.shape == (48, 128, 128) and volume.space == "LPS"
    assert volume.meta["volumes"] == 1  # named alone: its own volume, not its series
    ds = pydicom.dcmread(path, stop_before_pixels=True)
    orientation = np.array(ds.ImageOrientationPatient, dtype=float)
    row_step, column_step = map(float, ds.PixelSpacing)
    # down a column (next row), along a row (next column), then across slices
    assert np.allclose(volume.affine[:3, 1], orientation[3:] * row_step)
    assert np.allclose(volume.affine[:3, 2], orientation[:3] * column_step)
    normal = np.cross(orientation[:3], orientation[3:])
    assert np.allclose(volume.affine[:3, 0], normal * 3.0, atol=1e-4)  # 3 mm slices
    # the first slice is not at the mosaic's corner (ImagePositionPatient) but inside it
    corner = np.array(ds.ImagePositionPatient, dtype=float)
    assert np.linalg.norm(volume.affine[:3, 3] - corner) > 100


def test_a_series_of_mosaics_is_4d(mosaic_series):
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    result = CliRunner().invoke(cli, ["extract", str(mosaic_series), "-l", "1", "-o",
                                      str(mosaic_series / "x.ply")])
    assert result.exit_code == 3
    assert result.stderr == (f"Error: {mosaic_series}: 4D image with 2 volumes: choose one "
                             f"with --volume-index 0..1\n")
    second = mtiso.load(str(mosaic_series), volume_index=1)
    assert second.meta["volume_index"] == 1 and second.meta["volumes"] == 2
    assert np.array_equal(second.data, mtiso.load(str(mosaic_series / "b1000.dcm")).data)
    with pytest.raises(InputError, match=r"volume index 2 out of range 0\.\.1"):
        mtiso.load(str(mosaic_series), volume_index=2)
    info = CliRunner().invoke(cli, ["info", str(mosaic_series)])
    assert info.exit_code == 0 and "volume 1 of 2:" in info.stdout


def test_volume_index_applies_only_to_mosaic_series():
    path = get_testdata_file("CT_small.dcm")
    with pytest.raises(InputError, match="--volume-index 0 applies only to a series of "
                                         "Siemens MOSAIC volumes"):
        mtiso.load(path, volume_index=0)


def test_info_lists_the_series_of_a_dicomdir():
    import json

    from click.testing import CliRunner

    from mtiso.cli.main import cli

    path = get_testdata_file("DICOMDIR")
    result = CliRunner().invoke(cli, ["info", path, "--json"])
    assert result.exit_code == 0, result.output
    listing = json.loads(result.stdout)
    assert listing["source"] == path and len(listing["series"]) == 13
    brain = next(s for s in listing["series"] if s["description"] == "Routine Brain")
    assert (brain["modality"], brain["files"]) == ("CT", 4)
    text = CliRunner().invoke(cli, ["info", path])
    assert text.stdout.splitlines()[0] == f"{path}: 13 DICOM series (pick one with --series UID):"
    assert len(text.stdout.splitlines()) == 14
