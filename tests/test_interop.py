"""Mesh files state their world space where the next tool looks for it (issue 15, part 1).

3D Slicer reads ``SPACE=RAS`` / ``SPACE=LPS`` from PLY comments, OBJ's comment, and
STL's header through VTK's readers (vtkPLYReader.GetComments, vtkOBJReader.GetComment,
vtkSTLReader.GetHeader) and takes a file without one as LPS: the tests read the files
back with those same readers and look for the marker as Slicer does (a substring).
GLB is checked against glTF's frame (metres, +Y up).
"""

import json
import os
import struct

import numpy as np
import pytest

import mtiso
from mtiso.io import export
from mtiso.io.meshread import load_mesh, stated_space

trimesh = pytest.importorskip("trimesh")


@pytest.fixture(scope="module")
def surface():
    """The quick start's sphere, moved off the origin so that every axis's sign shows."""
    sphere = mtiso.extract(mtiso.load("phantom:sphere:radius=4").data, 0.0)
    sphere.vertices = sphere.vertices + np.array([10.0, 20.0, 30.0])
    return sphere


def slicer_space(header):
    """vtkMRMLModelStorageNode::GetCoordinateSystemFromFileHeader."""
    if "SPACE=RAS" in header:
        return "RAS"
    if "SPACE=LPS" in header:
        return "LPS"
    return None


def vtk_read(path, kind):
    """(points, the header text Slicer looks at) through the VTK reader Slicer uses."""
    vtk = pytest.importorskip("vtkmodules.all")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    reader = {"stl": vtk.vtkSTLReader, "ply": vtk.vtkPLYReader, "obj": vtk.vtkOBJReader}[kind]()
    reader.SetFileName(str(path))
    reader.Update()
    if kind == "stl":
        header = reader.GetHeader() or ""
    elif kind == "ply":
        comments = reader.GetComments()
        header = " ".join(comments.GetValue(i) for i in range(comments.GetNumberOfValues()))
    else:
        header = reader.GetComment() or ""
    return vtk_to_numpy(reader.GetOutput().GetPoints().GetData()), header


def sorted_rows(points):
    points = np.asarray(points, dtype=np.float64)
    return points[np.lexsort(points.T[::-1])]


@pytest.mark.parametrize("space", ["RAS", "LPS"])
@pytest.mark.parametrize("suffix, ascii", [(".ply", False), (".ply", True), (".obj", False),
                                           (".stl", False), (".stl", True)])
def test_slicer_reads_the_space_from_every_format_it_opens(tmp_path, surface, space, suffix,
                                                           ascii):
    path = tmp_path / f"mesh{suffix}"
    export.save(surface, path, ascii=ascii, space=space)
    points, header = vtk_read(path, suffix[1:])
    assert slicer_space(header) == space
    assert stated_space(path) == (space, None)
    # the coordinates are the surface's, whatever the format stores per face
    unique = np.unique(np.round(points.astype(np.float64), 3), axis=0)
    expected = np.unique(np.round(surface.vertices.astype(np.float32).astype(np.float64), 3),
                         axis=0)
    assert unique.shape == expected.shape and np.allclose(unique, expected, atol=2e-3)


@pytest.mark.parametrize("ascii", [False, True])
def test_stl_is_closed_and_keeps_the_volume_for_trimesh(tmp_path, surface, ascii):
    path = tmp_path / "mesh.stl"
    export.save(surface, path, ascii=ascii, space="RAS")
    mesh = trimesh.load(path)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(surface.volume, rel=1e-5)
    with open(path, "rb") as f:
        start = f.read(5)
    assert (start == b"solid") == ascii  # a binary header must not look like ASCII STL


def test_off_states_the_space_in_a_comment_that_readers_skip(tmp_path, surface):
    path = tmp_path / "mesh.off"
    export.save(surface, path, space="LPS")
    lines = path.read_text().splitlines()
    assert lines[0] == "OFF" and lines[1] == "# SPACE=LPS"
    mesh = trimesh.load(path)
    assert len(mesh.faces) == len(surface.faces) and mesh.is_watertight
    assert stated_space(path) == ("LPS", None)


def test_files_without_a_marker_state_no_space(tmp_path, surface):
    for suffix in (".ply", ".stl", ".obj", ".off"):
        path = tmp_path / f"other{suffix}"
        surface.to_trimesh().export(path)
        assert stated_space(path) == (None, None), suffix
    path = tmp_path / "voxel.ply"
    export.save(surface, path, space="voxel")
    assert stated_space(path) == (None, None)


def glb_json(path):
    data = path.read_bytes()
    assert data[:4] == b"glTF"
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20:20 + length])


@pytest.mark.parametrize("space, to_ras", [("RAS", (1, 1, 1)), ("LPS", (-1, -1, 1))])
def test_glb_is_in_metres_with_superior_up_and_records_the_way_back(tmp_path, surface, space,
                                                                    to_ras):
    path = tmp_path / "mesh.glb"
    export.save(surface, path, space=space)
    extras = glb_json(path)["asset"]["extras"]["mtiso"]
    assert extras["space"] == space and extras["units"] == "mm"
    scene = trimesh.load(path)
    (mesh,) = scene.dump()
    ras = surface.vertices * np.array(to_ras)
    # glTF: metres; +Y is superior, -Z anterior, +X right (Blender's importer makes it RAS)
    expected = np.column_stack([ras[:, 0], ras[:, 2], -ras[:, 1]]) / 1000.0
    assert np.allclose(mesh.vertices, expected, atol=1e-6)
    assert mesh.is_watertight and mesh.volume > 0  # still wound outward
    back, stated = load_mesh(str(path))
    assert stated == space
    assert np.allclose(sorted_rows(back.vertices), sorted_rows(surface.vertices), atol=1e-3)


def test_render_reads_the_space_a_mesh_file_states(tmp_path):
    pytest.importorskip("vtkmodules")
    pytest.importorskip("PIL")
    from click.testing import CliRunner
    from PIL import Image

    from mtiso.cli.main import cli
    from mtiso.errors import UnavailableError
    from mtiso.io.render import panel_layout, render_image

    try:
        render_image([(np.eye(3), np.array([[0, 1, 2]]))], size=(16, 16), captions=[""])
    except UnavailableError as err:
        pytest.skip(f"no offscreen OpenGL here: {err}")
    # a small sphere at the patient's right of a big one: the same anatomy written in
    # RAS and in LPS coordinates, each file saying which
    big = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    small = trimesh.creation.icosphere(subdivisions=2, radius=0.7)
    ras = trimesh.util.concatenate([big, small.apply_translation([4.0, 0.0, 0.0])])
    images = {}
    for space, sign in (("RAS", 1.0), ("LPS", -1.0)):
        mesh = mtiso.Surface(ras.vertices * np.array([sign, sign, 1.0]), ras.faces, 0.0, "6",
                             "linear")
        export.save(mesh, tmp_path / f"{space}.ply", space=space)
        out = tmp_path / f"{space}.png"
        result = CliRunner().invoke(cli, ["render", str(tmp_path / f"{space}.ply"), "-q",
                                          "--view", "front", "--size", "200x120", "-o", str(out)])
        assert result.exit_code == 0, result.output
        with Image.open(out) as png:
            image = np.asarray(png)
        caption_height = panel_layout(1, image.shape[1::-1])[4]
        images[space] = image[:-caption_height]  # the caption names the file
    assert np.array_equal(images["RAS"], images["LPS"])
    # seen from the front, the patient's right is on the image's left
    foreground = (images["RAS"] != 255).any(axis=2)
    columns = np.nonzero(foreground.any(axis=0))[0]
    left_part = foreground[:, columns[0]:columns[0] + 10].sum()
    right_part = foreground[:, columns[-1] - 10:columns[-1] + 1].sum()
    assert left_part < right_part  # the small sphere is on the left


# --- issue 15, part 2: the volumes nibabel reads -------------------------------------

NIBABEL_DATA = __import__("nibabel.testing", fromlist=["data_path"]).data_path


@pytest.mark.parametrize("name, index", [("tiny.mnc", None), ("minc1_1_scale.mnc", None),
                                         ("phantom_EPI_asc_CLEAR_2_1.PAR", 1),
                                         ("phantom_EPI_asc_CLEAR_2_1.REC", 1),
                                         ("example4d+orig.HEAD", 2),
                                         ("example4d+orig.BRIK.gz", 2),
                                         ("scaled+tlrc.BRIK", None)])
def test_volumes_nibabel_reads_come_with_its_values_and_affine(name, index):
    import nibabel as nib
    from mtiso.io.nifti import header_file

    path = os.path.join(NIBABEL_DATA, name)
    volume = mtiso.load(path, volume_index=index)
    image = nib.load(header_file(path))
    expected = np.asanyarray(image.dataobj)
    expected = expected[..., index] if index is not None else expected.reshape(volume.shape)
    assert volume.space == "RAS" and volume.format in ("minc", "parrec", "afni")
    np.testing.assert_array_equal(volume.data, expected)
    np.testing.assert_array_equal(volume.affine, image.affine)


def test_analyze_pair_by_either_file_gives_the_nifti_mesh(tmp_path):
    import nibabel as nib

    data = mtiso.load("phantom:sphere:radius=5").data.astype(np.float32)
    # Analyze stores voxel sizes and (SPM) an origin, no rotation: the NIfTI gets the
    # affine nibabel reads back from it, so that both hold the same object
    affine = np.array([[-1.2, 0, 0, 30], [0, 0.9, 0, -20], [0, 0, 1.5, 10], [0, 0, 0, 1]])
    nib.Spm2AnalyzeImage(data, affine).to_filename(tmp_path / "b.hdr")
    affine = nib.load(tmp_path / "b.hdr").affine
    assert affine[0, 0] < 0 and np.count_nonzero(affine[:3, 3]) == 3  # not the identity
    nib.Nifti1Image(data, affine).to_filename(tmp_path / "a.nii")
    reference = mtiso.load(str(tmp_path / "a.nii"))
    expected = mtiso.extract(reference.data, 0.0, affine=reference.affine)
    for name in ("b.hdr", "b.img"):
        volume = mtiso.load(str(tmp_path / name))
        assert volume.format == "analyze" and volume.space == "RAS"
        mesh = mtiso.extract(volume.data, 0.0, affine=volume.affine)
        np.testing.assert_allclose(mesh.vertices, expected.vertices, atol=1e-4)
        np.testing.assert_array_equal(mesh.faces, expected.faces)


def test_minc2_without_h5py_is_one_line_naming_the_package(tmp_path):
    import subprocess
    import sys

    path = os.path.join(NIBABEL_DATA, "minc2_1_scale.mnc")
    # h5py is a test dependency (mtiso[scale]): the process runs as if it were not installed
    without_h5py = ("import runpy, sys; sys.modules['h5py'] = None; sys.argv[0] = 'mtiso'; "
                    "runpy.run_module('mtiso', run_name='__main__')")
    result = subprocess.run([sys.executable, "-c", without_h5py, "extract", path, "-o",
                             str(tmp_path / "m.ply")], capture_output=True, text=True)
    assert result.returncode == 3  # input error
    assert result.stderr.strip().splitlines() == [
        f"Error: {path}: reading this file needs the Python package h5py (pip install h5py)"]
    assert os.listdir(tmp_path) == []


# --- NRRD and MetaImage: 3D Slicer's and ITK's formats --------------------------------

def _object():
    """An off-centre ellipsoid phantom with a rotated, anisotropic RAS affine."""
    data = mtiso.load("phantom:ellipsoid:radii=5x4x3,offset=1x-1x0.5").data.astype(np.float32)
    angle = np.deg2rad(20)
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                         [0, 0, 1]])
    affine = np.eye(4)
    affine[:3, :3] = rotation @ np.diag([0.8, 1.1, 1.3])
    affine[:3, 3] = [12.0, -30.0, 7.5]
    return data, affine


LPS_OF_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def _nifti_mesh(tmp_path, data, affine):
    import nibabel as nib

    nib.Nifti1Image(data, affine).to_filename(tmp_path / "ref.nii")
    volume = mtiso.load(str(tmp_path / "ref.nii"))
    return mtiso.extract(volume.data, 0.0, affine=volume.affine)


def _same_object(volume, reference):
    """The volume's mesh, taken to RAS, against the NIfTI one."""
    mesh = mtiso.extract(volume.data, 0.0, affine=volume.affine)
    to_ras = LPS_OF_RAS if volume.space == "LPS" else np.eye(4)
    vertices = mesh.vertices @ to_ras[:3, :3].T
    np.testing.assert_allclose(sorted_rows(vertices), sorted_rows(reference.vertices), atol=1e-4)
    assert mesh.volume == pytest.approx(reference.volume, rel=1e-6)  # NIfTI's float32 sform


@pytest.mark.parametrize("suffix, detached", [(".nrrd", False), (".nhdr", True),
                                              (".seg.nrrd", False)])
def test_nrrd_as_slicer_writes_it_is_the_nifti_object(tmp_path, suffix, detached):
    nrrd = pytest.importorskip("nrrd")
    data, affine = _object()
    reference = _nifti_mesh(tmp_path, data, affine)
    lps = LPS_OF_RAS @ affine
    header = {"space": "left-posterior-superior", "space directions": lps[:3, :3].T,
              "space origin": lps[:3, 3], "kinds": ["domain"] * 3}
    path = tmp_path / f"volume{suffix}"
    nrrd.write(str(path), data, header, detached_header=detached)
    volume = mtiso.load(str(path))
    assert volume.space == "LPS" and volume.format == "nrrd"
    np.testing.assert_allclose(volume.affine, lps, atol=1e-12)
    _same_object(volume, reference)


def test_nrrd_4d_needs_a_volume_index_and_space_directions(tmp_path):
    nrrd = pytest.importorskip("nrrd")
    data, affine = _object()
    stack = np.stack([data, -data], axis=0)  # a list axis first, as Slicer's segment layers
    directions = np.vstack([np.full(3, np.nan), affine[:3, :3].T])
    header = {"space": "right-anterior-superior", "space directions": directions,
              "space origin": affine[:3, 3], "kinds": ["list", "domain", "domain", "domain"]}
    path = tmp_path / "layers.nrrd"
    nrrd.write(str(path), stack, header)
    with pytest.raises(mtiso.errors.InputError, match="4D image with 2 volumes: choose one "
                                                      "with --volume-index 0..1"):
        mtiso.load(str(path))
    volume = mtiso.load(str(path), volume_index=1)
    assert volume.space == "RAS" and volume.meta["volumes"] == 2
    np.testing.assert_array_equal(volume.data, -data)
    np.testing.assert_allclose(volume.affine, affine)
    bare = tmp_path / "bare.nrrd"
    nrrd.write(str(bare), data)
    with pytest.raises(mtiso.errors.InputError, match="has no 'space directions'"):
        mtiso.load(str(bare))


@pytest.mark.parametrize("suffix", [".mha", ".mhd"])
def test_metaimage_is_the_nifti_object(tmp_path, suffix):
    sitk = pytest.importorskip("SimpleITK")
    data, affine = _object()
    reference = _nifti_mesh(tmp_path, data, affine)
    lps = LPS_OF_RAS @ affine
    spacing = np.linalg.norm(lps[:3, :3], axis=0)
    image = sitk.GetImageFromArray(data.transpose(2, 1, 0))  # ITK arrays are (k, j, i)
    image.SetSpacing(spacing.tolist())
    image.SetDirection((lps[:3, :3] / spacing).ravel().tolist())
    image.SetOrigin(lps[:3, 3].tolist())
    path = tmp_path / f"volume{suffix}"
    sitk.WriteImage(image, str(path))
    volume = mtiso.load(str(path))
    assert volume.space == "LPS" and volume.format == "metaimage"
    np.testing.assert_allclose(volume.affine, lps, atol=1e-9)
    _same_object(volume, reference)


def test_metaimage_without_simpleitk_names_the_extra(tmp_path, monkeypatch):
    import sys

    path = tmp_path / "v.mha"
    path.write_bytes(b"ObjectType = Image\nNDims = 3\n")
    monkeypatch.setitem(sys.modules, "SimpleITK", None)
    with pytest.raises(mtiso.errors.InputError, match=r"v.mha: reading MetaImage needs "
                                                      r"SimpleITK \(pip install 'mtiso\[itk\]'"):
        mtiso.load(str(path))


# --- inside below the level (issue 15, part 4) ----------------------------------------

@pytest.mark.parametrize("dtype", [np.float32, np.uint8, np.int32])
def test_inside_below_is_the_surface_of_the_low_values_wound_outward(dtype):
    field = mtiso.load("phantom:sphere:radius=5").data  # positive inside the sphere
    if dtype == np.float32:
        high, level = field.astype(dtype), 0.25
        low, low_level = -high, -level
    else:  # small integers, low inside the sphere, in every dtype's range
        high, level = np.rint(field * 7 + 80).astype(dtype), 80.5
        low, low_level = (160 - high.astype(np.int64)).astype(dtype), 160 - level
    below = mtiso.extract(low, low_level, inside="below", close=True)
    sphere = mtiso.extract(high, level, close=True)
    # the low values' region is the high values' one: the same mesh, bit for bit
    assert np.array_equal(below.vertices, sphere.vertices)
    assert np.array_equal(below.faces, sphere.faces)
    assert below.level == low_level and below.inside == "below" and below.volume > 0
    # and it is the negated volume's surface, also where it is closed at the border
    open_side = mtiso.extract(high, level, inside="below", close=True)
    negated = mtiso.extract(-high.astype(np.float64), -level, close=True)
    assert np.array_equal(open_side.faces, negated.faces)
    assert np.array_equal(open_side.vertices, negated.vertices)
    measured = mtiso.measure(low, low_level, inside="below", close=True)
    assert measured.volume == pytest.approx(below.volume, rel=1e-12)


def test_inside_must_be_above_or_below():
    with pytest.raises(ValueError, match="inside must be 'above' or 'below', got 'under'"):
        mtiso.extract(np.zeros((3, 3, 3)), 0.0, inside="under")


def test_cli_inside_below_reports_it_and_no_phantom_truth(tmp_path):
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    result = CliRunner().invoke(cli, ["extract", "phantom:sphere:radius=5", "--inside", "below",
                                      "-o", str(tmp_path / "s.ply"), "--json", "-q"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["inside"] == "below" and report["truth"] is None
    assert report["mesh"]["watertight"] and report["volume"] > 0
    assert report["voxel_volume"] > report["volume"] * 0.5


# --- vertex normals from the data gradient (issue 15, section 4) ---------------------

def test_normals_are_the_analytic_ones_outward_and_unit():
    sphere = mtiso.load("phantom:sphere:radius=10,offset=0.31x0.17x0.23")
    surface = mtiso.extract(sphere, 0.0, normals=True, close=True)
    assert surface.normals.shape == surface.vertices.shape
    np.testing.assert_allclose(np.linalg.norm(surface.normals, axis=1), 1.0, atol=1e-12)
    cosines = np.einsum("ij,ij->i", surface.normals, sphere.truth.normal(surface.vertices))
    assert np.degrees(np.arccos(np.clip(cosines, -1, 1))).max() < 0.5  # measured: 0.14
    below = mtiso.extract(sphere, 0.0, normals=True, inside="below")  # outward of the rest
    cosines = np.einsum("ij,ij->i", below.normals, sphere.truth.normal(below.vertices))
    assert cosines.max() < -0.99
    assert mtiso.extract(sphere, 0.0).normals is None


def test_normals_are_written_and_read_back(tmp_path):
    from mtiso.io.export import save

    surface = mtiso.extract(mtiso.load("phantom:ellipsoid:radii=6x5x4"), 0.0, normals=True,
                            close=True)
    for name, ascii in (("binary.ply", False), ("text.ply", True), ("mesh.obj", False)):
        save(surface, tmp_path / name, ascii=ascii, space="RAS")
        mesh = trimesh.load(tmp_path / name, process=False, maintain_order=True)
        np.testing.assert_allclose(mesh.vertices, surface.vertices, atol=1e-5)
        np.testing.assert_allclose(mesh.vertex_normals, surface.normals, atol=1e-6, err_msg=name)
    save(surface, tmp_path / "scene.glb", space="RAS")
    (mesh,) = trimesh.load(tmp_path / "scene.glb", process=False).geometry.values()
    ras = surface.normals  # glTF's frame: +Y superior, -Z anterior, +X right
    np.testing.assert_allclose(mesh.vertex_normals,
                               np.column_stack([ras[:, 0], ras[:, 2], -ras[:, 1]]), atol=1e-6)
    save(mtiso.extract(mtiso.load("phantom:sphere:radius=4"), 0.0), tmp_path / "plain.ply")
    assert b"property float nx" not in (tmp_path / "plain.ply").read_bytes()[:400]


def test_normals_option_of_the_command(tmp_path):
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    def run(*args):
        return CliRunner().invoke(cli, ["extract", "phantom:sphere:radius=5", "-q", *args])

    result = run("--normals", "-o", str(tmp_path / "s.ply"))
    assert result.exit_code == 0, result.output
    expected = mtiso.extract(mtiso.load("phantom:sphere:radius=5"), 0.0, normals=True, close=True)
    mesh = trimesh.load(tmp_path / "s.ply", process=False)
    np.testing.assert_allclose(mesh.vertex_normals, expected.normals, atol=1e-6)
    for args, message in (
            (["-o", str(tmp_path / "s.stl")],
             f"Error: --normals: {str(tmp_path / 's.stl')!r} is a format without vertex "
             "normals; they are written to ply, obj, glb"),
            (["--smooth", "2", "-o", str(tmp_path / "t.ply")],
             "Error: --normals does not apply with --largest, --smooth or --decimate (they "
             "move or drop the vertices)")):
        result = run("--normals", *args)
        assert result.exit_code == 2 and result.stderr.strip().splitlines()[-1] == message
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.ply"]  # nothing else written
