"""GIfTI surface output (``.gii``): the file nibabel reads back, its RAS space, through the
library and the command line (isosurface and label mode)."""

import dataclasses
import os

import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from mtiso.cli import exitcodes
from mtiso.cli.main import cli
from mtiso.errors import InputError, OutputError
from mtiso.io import export

nib = pytest.importorskip("nibabel")
trimesh = pytest.importorskip("trimesh")
SPHERE = "phantom:sphere:radius=6"
ANATOMICAL = os.path.join(os.path.dirname(nib.__file__), "tests", "data", "anatomical.nii")
LPS_OF_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def read_gifti(path):
    """(pointset, triangles, the pointset's coordinate system) of a GIfTI surface."""
    image = nib.load(str(path))
    assert isinstance(image, nib.gifti.GiftiImage)
    pointset, = image.get_arrays_from_intent("NIFTI_INTENT_POINTSET")
    triangles, = image.get_arrays_from_intent("NIFTI_INTENT_TRIANGLE")
    return pointset.data, triangles.data, pointset.coordsys


def read_ply(path):
    mesh = trimesh.load(str(path), process=False)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def assert_scanner_identity(coordsys):
    scanner = nib.nifti1.xform_codes.code["scanner"]
    assert coordsys.dataspace == scanner and coordsys.xformspace == scanner
    np.testing.assert_array_equal(coordsys.xform, np.eye(4))


@pytest.fixture(scope="module")
def sphere():
    volume = mtiso.load(SPHERE)
    return mtiso.extract(volume, volume.truth.level)


def test_library_writes_the_vertices_and_faces_in_scanner_space(tmp_path, sphere):
    path = tmp_path / "x.surf.gii"
    export.save(sphere, path, space="RAS")
    points, triangles, coordsys = read_gifti(path)
    assert points.dtype == np.float32 and triangles.dtype == np.int32
    np.testing.assert_array_equal(points, sphere.vertices.astype(np.float32))
    np.testing.assert_array_equal(triangles, sphere.faces)
    assert_scanner_identity(coordsys)
    image = nib.load(str(path))
    b64gz = nib.gifti.util.gifti_encoding_codes.code["GIFTI_ENCODING_B64GZ"]
    assert [array.encoding for array in image.darrays] == [b64gz, b64gz]
    assert image.meta["mtiso.space"] == export.space_marker("RAS")
    assert "mtiso" in image.meta["Description"]
    assert export.mesh_format(path) == "gii" and ".gii" in export.FORMATS


def test_library_turns_lps_into_ras_and_refuses_voxel(tmp_path, sphere):
    lps = dataclasses.replace(sphere, vertices=sphere.vertices @ LPS_OF_RAS[:3, :3],
                              space="LPS")
    export.save(lps, tmp_path / "given.surf.gii", space="LPS")
    export.save(lps, tmp_path / "own.surf.gii")  # no space given: the surface's own
    for name in ("given", "own"):
        points, triangles, _ = read_gifti(tmp_path / f"{name}.surf.gii")
        np.testing.assert_array_equal(points, sphere.vertices.astype(np.float32))
        np.testing.assert_array_equal(triangles, sphere.faces)  # a half turn: same winding
    assert nib.load(str(tmp_path / "given.surf.gii")).meta["mtiso.source_space"] == "LPS"
    with pytest.raises(OutputError, match="voxel coordinates are not written to .gii"):
        export.save(sphere, tmp_path / "v.surf.gii", space="voxel")
    assert sorted(os.listdir(tmp_path)) == ["given.surf.gii", "own.surf.gii"]


def test_coordinates_beyond_float32_are_refused(tmp_path, sphere):
    huge = dataclasses.replace(sphere, vertices=sphere.vertices * 1e38)
    with pytest.raises(OutputError, match=r"do not fit the 32-bit floats of \.gii"):
        export.save(huge, tmp_path / "h.surf.gii", space="RAS")
    assert os.listdir(tmp_path) == []


def test_cli_writes_what_the_ply_holds(tmp_path):
    gii, ply = tmp_path / "s.surf.gii", tmp_path / "s.ply"
    for path in (gii, ply):
        result = run("extract", SPHERE, "-o", path)
        assert result.exit_code == 0, result.output
    points, triangles, coordsys = read_gifti(gii)
    vertices, faces = read_ply(ply)
    assert len(points) == len(vertices) > 0
    np.testing.assert_array_equal(points, vertices)
    np.testing.assert_array_equal(triangles, faces)
    assert_scanner_identity(coordsys)
    assert run("extract", SPHERE, "-o", gii).exit_code == exitcodes.OUTPUT  # no clobbering


def test_nifti_input_is_written_in_ras_mm(tmp_path):
    gii, ply = tmp_path / "a.surf.gii", tmp_path / "a.ply"
    assert run("extract", ANATOMICAL, "-l", 300, "-o", gii).exit_code == 0
    assert run("extract", ANATOMICAL, "-l", 300, "--space", "ras", "-o", ply).exit_code == 0
    points, triangles, _ = read_gifti(gii)
    vertices, faces = read_ply(ply)
    np.testing.assert_array_equal(points, vertices)
    np.testing.assert_array_equal(triangles, faces)


def test_lps_input_is_written_in_ras_by_default_and_with_space_lps(tmp_path):
    nrrd = pytest.importorskip("nrrd")
    data = mtiso.load("phantom:ellipsoid:radii=5x4x3,offset=1x-1x0.5").data.astype(np.float32)
    lps = LPS_OF_RAS @ np.diag([0.8, 1.1, 1.3, 1.0])
    lps[:3, 3] = [12.0, -30.0, 7.5]
    source = tmp_path / "v.nrrd"
    nrrd.write(str(source), data, {"space": "left-posterior-superior", "kinds": ["domain"] * 3,
                                   "space directions": lps[:3, :3].T,
                                   "space origin": lps[:3, 3]})
    ply = tmp_path / "ras.ply"
    assert run("extract", source, "-l", 0, "--space", "ras", "-o", ply).exit_code == 0
    vertices, faces = read_ply(ply)
    default = run("extract", source, "-l", 0, "-o", tmp_path / "default.surf.gii")
    assert default.exit_code == 0, default.output
    assert "space RAS" in default.stderr  # the summary says the space of the file
    given = run("extract", source, "-l", 0, "--space", "lps", "-o", tmp_path / "lps.surf.gii")
    assert given.exit_code == 0, given.output
    for name in ("default", "lps"):
        points, triangles, _ = read_gifti(tmp_path / f"{name}.surf.gii")
        np.testing.assert_allclose(points, vertices, atol=1e-5)
        np.testing.assert_array_equal(triangles, faces)


@pytest.mark.parametrize("args, message", [
    (["--normals"], "is a format without vertex normals"),
    (["--space", "voxel"], "is a GIfTI surface, in RAS millimetres; use ras or lps"),
])
def test_normals_and_voxel_space_are_usage_errors(tmp_path, args, message):
    result = run("extract", SPHERE, "-o", tmp_path / "x.surf.gii", *args)
    assert result.exit_code == exitcodes.USAGE, result.output
    assert message in result.stderr and "Traceback" not in result.output
    assert os.listdir(tmp_path) == []


def test_labels_write_one_gifti_per_label(tmp_path):
    data = np.zeros((16, 16, 16), dtype=np.int16)
    data[3:8, 3:8, 3:8] = 1
    data[9:14, 4:12, 5:10] = 2
    source = tmp_path / "labels.nii.gz"
    nib.Nifti1Image(data, np.diag([1.0, 1.5, 2.0, 1.0])).to_filename(str(source))
    for suffix in ("surf.gii", "ply"):
        result = run("extract", source, "--labels", "all", "-o", tmp_path / f"{{label}}.{suffix}")
        assert result.exit_code == 0, result.output
    for label in (1, 2):
        points, triangles, coordsys = read_gifti(tmp_path / f"{label}.surf.gii")
        vertices, faces = read_ply(tmp_path / f"{label}.ply")
        assert len(triangles) > 0
        np.testing.assert_array_equal(points, vertices)
        np.testing.assert_array_equal(triangles, faces)
        assert_scanner_identity(coordsys)


def test_render_reads_gifti_back_in_ras(tmp_path):
    from mtiso.io.meshread import is_mesh_file, load_mesh

    surface = mtiso.extract(mtiso.load("phantom:sphere:radius=4"), 0.0)
    lps = dataclasses.replace(surface, space="LPS")
    path = tmp_path / "s.surf.gii"
    export.save(lps, path)
    assert is_mesh_file(str(path))
    mesh, space = load_mesh(str(path))
    assert space == "RAS"
    np.testing.assert_allclose(mesh.vertices, surface.vertices * [-1, -1, 1], atol=1e-5)
    assert np.array_equal(mesh.faces, surface.faces)
    (tmp_path / "points.gii").write_bytes(nib.gifti.GiftiImage(darrays=[
        nib.gifti.GiftiDataArray(np.zeros((3, 3), np.float32),
                                     intent="NIFTI_INTENT_POINTSET")]).to_bytes())
    with pytest.raises(InputError, match="without a pointset and triangles"):
        load_mesh(str(tmp_path / "points.gii"))


def test_label_mode_refuses_voxel_space_for_gifti_before_any_work(tmp_path):
    seg = tmp_path / "seg.npy"
    np.save(seg, np.pad(np.ones((3, 3, 3), np.uint8), 2))
    result = CliRunner().invoke(cli, ["extract", str(seg), "--labels", "all", "--space",
                                      "voxel", "-o", str(tmp_path / "{label}.surf.gii")])
    assert result.exit_code == 2
    assert "voxel: '" in result.stderr and "is a GIfTI surface, in RAS millimetres" in \
        result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seg.npy"]
