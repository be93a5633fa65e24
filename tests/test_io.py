"""Loaders (NIfTI, raw, npy, phantoms), levels, spaces, export and mesh clean-up."""

import gzip
import math
import os

import numpy as np
import pytest

import mtiso
from mtiso.errors import EmptySurfaceError, InputError, OutputError
from mtiso.io import find_loader
from mtiso.io.export import save
from mtiso.analysis.levels import data_range, otsu_threshold
from mtiso.analysis.mesh import face_components
from mtiso.analysis.meshops import decimate, largest_component, smooth_taubin
from mtiso.io.phantom import ellipsoid_area
from mtiso.volume import to_space

nib = pytest.importorskip("nibabel")
trimesh = pytest.importorskip("trimesh")
NIBABEL_DATA = __import__("nibabel.testing", fromlist=["data_path"]).data_path


# --- phantoms -------------------------------------------------------------------------

@pytest.mark.parametrize("spec", ["phantom:sphere:radius=7,offset=0.3x-0.2x0.1",
                                  "phantom:ellipsoid:radii=8x6x4,spacing=0.8",
                                  "phantom:torus:major=8,minor=3,spacing=1x1x0.7"])
def test_phantom_field_is_zero_on_its_surface_and_normal_is_its_gradient(spec):
    volume = mtiso.load(spec)
    assert volume.truth.level == 0.0 and volume.space == "RAS"
    surface = mtiso.extract(volume.data, 0.0, affine=volume.affine)
    truth = volume.truth
    assert surface.volume == pytest.approx(truth.volume, rel=0.05)
    assert surface.area == pytest.approx(truth.area, rel=0.05)
    # the analytic normal is the unit gradient of the (continuous) field
    points = surface.vertices[::7]
    offset = np.array(volume.meta["params"]["offset"], float)
    shape = __import__("mtiso.io.phantom", fromlist=["SHAPES"]).SHAPES[volume.meta["phantom"]]
    obj = shape(**{k: v for k, v in volume.meta["params"].items()
                   if k not in ("offset", "spacing", "size")})
    h = 1e-5
    gradient = np.stack([(obj.field(points - offset + h * e) - obj.field(points - offset - h * e))
                         / (2 * h) for e in np.eye(3)], axis=1)
    expected = -gradient / np.linalg.norm(gradient, axis=1, keepdims=True)  # field falls outward
    np.testing.assert_allclose(volume.truth.normal(points), expected, atol=1e-6)


def test_ellipsoid_area_quadrature_matches_closed_forms():
    assert ellipsoid_area(5, 5, 5) == pytest.approx(4 * math.pi * 25, rel=1e-12)
    a, c = 6.0, 2.0  # oblate spheroid: 2 pi a^2 (1 + (1 - e^2)/e atanh e)
    e = math.sqrt(1 - c * c / (a * a))
    oblate = 2 * math.pi * a * a * (1 + (1 - e * e) / e * math.atanh(e))
    assert ellipsoid_area(a, a, c) == pytest.approx(oblate, rel=1e-12)
    a, c = 2.0, 6.0  # prolate: 2 pi a^2 (1 + c/(a e) asin e)
    e = math.sqrt(1 - a * a / (c * c))
    prolate = 2 * math.pi * a * a * (1 + c / (a * e) * math.asin(e))
    assert ellipsoid_area(a, a, c) == pytest.approx(prolate, rel=1e-12)


@pytest.mark.parametrize("spec, problem", [
    ("phantom:cube", "unknown phantom 'cube'"),
    ("phantom:sphere:radius=abc", "radius='abc' is not a number"),
    ("phantom:sphere:colour=3", "unknown phantom parameter 'colour=3'"),
    ("phantom:sphere:radius=10,size=12", "does not fit in a grid of 12x12x12"),
    ("phantom:torus:major=2,minor=3", "need 0 < minor < major"),
])
def test_phantom_bad_specs(spec, problem):
    with pytest.raises(InputError, match=problem) as err:
        mtiso.load(spec)
    assert err.value.source == spec


# --- levels ---------------------------------------------------------------------------

def test_otsu_separates_two_populations_like_scikit_image():
    filters = pytest.importorskip("skimage.filters")
    rng = np.random.default_rng(0)
    data = np.concatenate([rng.normal(100, 10, 6000), rng.normal(300, 30, 4000)])
    threshold = otsu_threshold(data)
    assert 130 < threshold < 230
    bin_width = np.ptp(data) / 256
    assert threshold == pytest.approx(filters.threshold_otsu(data, nbins=256), abs=bin_width)


def test_otsu_on_few_integer_values_falls_between_them():
    data = np.array([0] * 50 + [1] * 10 + [9] * 40 + [10] * 50, dtype=np.int16)
    assert otsu_threshold(data) == pytest.approx(5.0)  # ties over 2..8 take the middle


def test_levels_reject_nan_only_and_constant_volumes():
    with pytest.raises(InputError, match="no finite values"):
        data_range(np.full((3, 3, 3), np.nan))
    with pytest.raises(InputError, match="all values are 2"):
        otsu_threshold(np.full((3, 3, 3), 2.0))
    assert data_range(np.array([np.nan, -1.0, np.inf, 4.0])) == (-1.0, 4.0)


# --- raw and npy ----------------------------------------------------------------------

@pytest.mark.parametrize("order, byte_order", [("C", "little"), ("F", "big")])
def test_raw_round_trip(tmp_path, order, byte_order):
    data = np.arange(4 * 5 * 6, dtype=np.uint16).reshape(4, 5, 6)
    path = tmp_path / "v.bin"
    disk = data.astype(np.dtype(np.uint16).newbyteorder("<" if byte_order == "little" else ">"))
    with open(path, "wb") as f:
        f.write(b"H" * 17)
        f.write(disk.tobytes(order=order))
    volume = mtiso.load(str(path), shape=(4, 5, 6), dtype="uint16", byte_order=byte_order,
                        header_bytes=17, order=order, spacing=(0.5, 1, 2), origin=(1, 2, 3))
    np.testing.assert_array_equal(volume.data, data)
    assert volume.data.dtype.isnative and volume.data.flags.c_contiguous
    np.testing.assert_allclose(volume.affine @ [2, 3, 4, 1], [2, 5, 11, 1])
    assert volume.space == "physical"


def test_raw_size_mismatch_says_expected_and_actual(tmp_path):
    path = tmp_path / "v.raw"
    np.zeros(100, np.int16).tofile(path)
    with pytest.raises(InputError, match="expected 2000 bytes .*got 200$"):
        mtiso.load(str(path), shape=(10, 10, 10), dtype="int16")
    with pytest.raises(InputError, match="needs --shape and --dtype"):
        mtiso.load(str(path))
    with pytest.raises(InputError, match="unknown dtype 'int7'"):
        mtiso.load(str(path), shape=(10, 10, 1), dtype="int7")


def test_npy_loads_and_rejects_non_volumes(tmp_path):
    np.save(tmp_path / "v.npy", np.ones((3, 4, 5), dtype=">f8"))
    volume = mtiso.load(str(tmp_path / "v.npy"), spacing=2.0)
    assert volume.shape == (3, 4, 5) and volume.data.dtype.isnative
    assert volume.spacing == (2.0, 2.0, 2.0)
    np.save(tmp_path / "flat.npy", np.ones((3, 4)))
    with pytest.raises(InputError, match=r"not a 3D volume \(shape \(3, 4\)\)"):
        mtiso.load(str(tmp_path / "flat.npy"))


def test_options_of_other_formats_are_refused(tmp_path):
    np.save(tmp_path / "v.npy", np.ones((3, 4, 5)))
    with pytest.raises(InputError, match="option 'shape' does not apply to npy input"):
        mtiso.load(str(tmp_path / "v.npy"), shape=(3, 4, 5))
    with pytest.raises(ValueError, match="unknown load option"):
        mtiso.load(str(tmp_path / "v.npy"), shap=(3, 4, 5))


# --- NIfTI ----------------------------------------------------------------------------

def test_nifti_scaling_and_sform_over_qform(tmp_path):
    data = np.arange(60, dtype=np.int16).reshape(3, 4, 5)
    sform = np.diag([2.0, 3.0, 4.0, 1.0])
    sform[:3, 3] = (5, 6, 7)
    image = nib.Nifti1Image(data, sform)
    image.set_qform(np.eye(4), code=1)
    image.set_sform(sform, code=2)
    image.header.set_slope_inter(0.25, 100)
    nib.save(image, tmp_path / "v.nii")
    volume = mtiso.load(str(tmp_path / "v.nii"))
    np.testing.assert_allclose(volume.data, data * 0.25 + 100)
    np.testing.assert_allclose(volume.affine, sform)
    assert volume.meta["affine_source"] == "sform" and volume.space == "RAS"
    image.set_sform(sform, code=0)
    nib.save(image, tmp_path / "q.nii")
    assert mtiso.load(str(tmp_path / "q.nii")).meta["affine_source"] == "qform"


def test_shipped_nibabel_files_load():
    anatomical = mtiso.load(str(NIBABEL_DATA / "anatomical.nii"))
    reference = nib.load(NIBABEL_DATA / "anatomical.nii")
    np.testing.assert_array_equal(anatomical.data, reference.get_fdata())
    np.testing.assert_array_equal(anatomical.affine, reference.affine)
    with pytest.raises(InputError, match="4D image with 2 volumes: choose one with "
                                         "--volume-index 0..1"):
        mtiso.load(str(NIBABEL_DATA / "example4d.nii.gz"))
    second = mtiso.load(str(NIBABEL_DATA / "example4d.nii.gz"), volume_index=1)
    np.testing.assert_array_equal(
        second.data, nib.load(NIBABEL_DATA / "example4d.nii.gz").get_fdata()[..., 1])
    with pytest.raises(InputError, match="volume index 5 out of range"):
        mtiso.load(str(NIBABEL_DATA / "example4d.nii.gz"), volume_index=5)
    assert mtiso.load(str(NIBABEL_DATA / "example_nifti2.nii.gz"), volume_index=0).format == "nifti"
    assert mtiso.load(str(NIBABEL_DATA / "test.mgz"), volume_index=0).format == "mgh"


def test_truncated_and_fake_nifti(tmp_path):
    good = (NIBABEL_DATA / "example4d.nii.gz").read_bytes()
    (tmp_path / "cut.nii.gz").write_bytes(good[: len(good) // 2])
    with pytest.raises(InputError, match="truncated or corrupt"):
        mtiso.load(str(tmp_path / "cut.nii.gz"), volume_index=0)
    (tmp_path / "fake.nii").write_text("not an image at all\n" * 40)
    with pytest.raises(InputError, match="not a nifti file"):
        mtiso.load(str(tmp_path / "fake.nii"))
    with pytest.raises(InputError, match="no such file or directory"):
        mtiso.load(str(tmp_path / "absent.nii"))


def test_sniffing_finds_the_format_despite_the_suffix(tmp_path):
    raw = (NIBABEL_DATA / "anatomical.nii").read_bytes()
    (tmp_path / "scan.dat").write_bytes(gzip.compress(raw))
    assert find_loader(str(tmp_path / "scan.dat")).name == "nifti"
    np.save(tmp_path / "array.nii", np.zeros((2, 2, 2)))  # np.save appends .npy
    os.rename(tmp_path / "array.nii.npy", tmp_path / "array.nii")
    assert find_loader(str(tmp_path / "array.nii")).name == "npy"
    (tmp_path / "x.unknown").write_bytes(b"\0" * 400)
    with pytest.raises(InputError, match="not a volume mtiso can read"):
        find_loader(str(tmp_path / "x.unknown"))


# --- spaces ---------------------------------------------------------------------------

def test_space_conversion_moves_vertices_and_normals_together():
    volume = mtiso.load("phantom:ellipsoid:radii=6x5x4,offset=1x2x-1")
    lps = to_space(volume, "lps")
    voxel = to_space(volume, "voxel")
    assert (lps.space, voxel.space) == ("LPS", "voxel")
    np.testing.assert_allclose(voxel.affine, np.eye(4))
    point = np.array([[7.0, 2.0, -1.0]])  # on the +x tip, normal +x (RAS)
    np.testing.assert_allclose(volume.truth.normal(point), [[1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(lps.truth.normal(point * [-1, -1, 1]), [[-1, 0, 0]], atol=1e-12)
    index = np.linalg.inv(volume.affine) @ [7.0, 2.0, -1.0, 1.0]
    np.testing.assert_allclose(voxel.truth.normal(index[None, :3]), [[1, 0, 0]], atol=1e-12)
    with pytest.raises(ValueError, match="space must be ras, lps or voxel"):
        to_space(volume, "xyz")


# --- export ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sphere():
    volume = mtiso.load("phantom:sphere:radius=5,offset=0.2x0.1x0")
    return mtiso.extract(volume.data, 0.0, affine=volume.affine)


@pytest.mark.parametrize("name, ascii", [("s.ply", False), ("s.ply", True), ("s.obj", False),
                                         ("s.stl", False), ("s.stl", True), ("s.off", False),
                                         ("s.glb", False)])
def test_export_round_trip(tmp_path, sphere, name, ascii):
    path = tmp_path / name
    save(sphere, path, ascii=ascii, space="RAS")
    mesh = trimesh.load(path, process=False, force="mesh")
    assert len(mesh.faces) == len(sphere.faces)
    if name.endswith(".stl"):  # STL stores triangles, not shared vertices
        np.testing.assert_allclose(mesh.triangles, sphere.vertices[sphere.faces], atol=1e-5)
    else:
        assert len(mesh.vertices) == len(sphere.vertices)
    cubic_mm = 1e9 if name.endswith(".glb") else 1.0  # glTF is in metres
    assert mesh.volume * cubic_mm == pytest.approx(sphere.volume, rel=1e-6)
    assert mesh.volume > 0
    head = path.read_bytes()[:200]
    if not name.endswith(".glb"):  # GLB: see tests/test_interop.py
        assert b"SPACE=RAS" in head
    assert os.listdir(tmp_path) == [name]  # no temporary file left


def test_export_refuses_overwrite_and_bad_targets(tmp_path, sphere):
    path = tmp_path / "s.ply"
    path.write_bytes(b"mine")
    with pytest.raises(OutputError, match="exists \\(use --force to overwrite\\)"):
        save(sphere, path)
    assert path.read_bytes() == b"mine"
    save(sphere, path, force=True)
    assert path.read_bytes().startswith(b"ply")
    with pytest.raises(OutputError, match="unknown mesh format '.xyz'"):
        save(sphere, tmp_path / "s.xyz")
    with pytest.raises(OutputError, match="does not exist"):
        save(sphere, tmp_path / "missing" / "s.ply")
    empty = mtiso.Surface(np.zeros((0, 3)), np.zeros((0, 3), np.int64), 0.0, "6", "linear")
    with pytest.raises(EmptySurfaceError):
        save(empty, tmp_path / "e.ply")
    assert sorted(os.listdir(tmp_path)) == ["s.ply"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_export_into_read_only_folder(tmp_path, sphere):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="not writable"):
            save(sphere, folder / "s.ply")
    finally:
        folder.chmod(0o700)


# --- mesh clean-up --------------------------------------------------------------------

def test_components_largest_smooth_decimate():
    x = np.linspace(-12, 12, 33)
    p = np.stack(np.meshgrid(x, x[:22], x[:22], indexing="ij"), -1)
    field = np.maximum(5 - np.linalg.norm(p - [-5.5, -4, -4], axis=-1),
                       3 - np.linalg.norm(p - [6, -4, -4], axis=-1))
    surface = mtiso.extract(field, 0.0, spacing=(0.75, 0.75, 0.75))
    assert face_components(surface.faces, len(surface.vertices))[1] == 2
    big = largest_component(surface)
    assert face_components(big.faces, len(big.vertices))[1] == 1
    assert big.volume == pytest.approx(4 / 3 * math.pi * 125, rel=0.05)
    assert len(big.vertices) == len(np.unique(big.faces))  # unused vertices dropped
    centre = np.array([-5.5, -4, -4]) + 12  # index 0 lies at world 0

    def roughness(s):
        return np.std(np.linalg.norm(s.vertices - centre, axis=1) - 5)

    noise = np.random.default_rng(1).normal(0, 0.1, big.vertices.shape)
    noisy = type(big)(big.vertices + noise, big.faces, 0.0, "6", "linear", big.affine)
    smooth = smooth_taubin(noisy, iterations=10)
    assert roughness(smooth) < 0.5 * roughness(noisy)
    assert smooth.volume == pytest.approx(noisy.volume, rel=0.02)  # Taubin keeps volume
    fewer = decimate(big, reduction=0.75)
    assert len(fewer.faces) < 0.35 * len(big.faces)
    assert fewer.volume == pytest.approx(big.volume, rel=0.03)
    with pytest.raises(ValueError, match="reduction must be between 0 and 1"):
        decimate(big, reduction=1.5)


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, sphere, monkeypatch):
    path = tmp_path / "s.ply"
    path.write_bytes(b"old")

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OutputError, match="cannot write: No space left on device"):
        save(sphere, path, force=True)
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["s.ply"]
