"""The mtiso extract / info / schemes commands, through CliRunner and a real process."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from mtiso.cli import exitcodes
from mtiso.cli.main import cli

# click 9 removes what click 8 deprecates: the commands must use none of it
pytestmark = pytest.mark.filterwarnings("error::DeprecationWarning")
trimesh = pytest.importorskip("trimesh")
nib = pytest.importorskip("nibabel")
NIBABEL_DATA = __import__("nibabel.testing", fromlist=["data_path"]).data_path
SPHERE = "phantom:sphere:radius=5"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def assert_fails(result, code, pattern, folder=None, allowed=()):
    """Exit ``code``, one line ``Error: <source>: <problem>`` matching, nothing left behind."""
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("Error: ") and pattern in lines[0], lines[0]
    assert "Traceback" not in result.output
    if folder is not None:
        assert sorted(os.listdir(folder)) == sorted(allowed)


def assert_usage_error(result, message, folder=None, allowed=()):
    """Exit 2, click's usage lines and then exactly ``Error: <message>``; nothing written."""
    assert result.exit_code == exitcodes.USAGE, result.output
    assert result.stderr.strip().splitlines()[-1] == f"Error: {message}", result.stderr
    assert "Traceback" not in result.output
    if folder is not None:
        assert sorted(os.listdir(folder)) == sorted(allowed)


def test_phantom_sphere_report_has_truth_beside_measure(tmp_path):
    out, report = tmp_path / "s.ply", tmp_path / "r.json"
    result = run("extract", "phantom:sphere:radius=10", "-o", out, "--report", report)
    assert result.exit_code == 0, result.output
    assert "level 0 (phantom)" in result.stderr
    data = json.loads(report.read_text())
    mesh = trimesh.load(out, process=False)
    assert data["truth"]["volume"] == pytest.approx(4 / 3 * np.pi * 1000)
    assert data["volume"] == pytest.approx(mesh.volume, rel=1e-5)
    assert data["volume"] == pytest.approx(data["truth"]["volume"], rel=0.02)
    assert data["space"] == "RAS"
    assert b"SPACE=RAS" in out.read_bytes()[:100]
    # the mesh is written while the report is measured: both stages are timed
    timing = data["timing"]
    assert {"load", "extract", "write", "report", "total"} <= timing.keys()
    assert timing["total"] >= timing["extract"] + max(timing["write"], timing["report"])


def test_a_failed_mesh_write_beside_the_report_leaves_no_report(tmp_path, monkeypatch):
    from mtiso.errors import OutputError
    from mtiso.io import export

    def failing_save(surface, path, **options):
        raise OutputError(str(path), "cannot write: No space left on device")

    monkeypatch.setattr(export, "stage_mesh", failing_save)
    result = run("extract", SPHERE, "-o", tmp_path / "s.ply", "--report", tmp_path / "r.json")
    assert_fails(result, exitcodes.OUTPUT, "s.ply: cannot write: No space left on device",
                 tmp_path)


@pytest.mark.parametrize("name, extra", [("m.ply", []), ("m.ply", ["--ascii"]), ("m.obj", []),
                                         ("m.stl", []), ("m.stl", ["--ascii"]), ("m.off", []),
                                         ("m.glb", [])])
def test_every_format_round_trips(tmp_path, name, extra):
    result = run("extract", SPHERE, "-o", tmp_path / name, "--json", "-q", *extra)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    mesh = trimesh.load(tmp_path / name, process=False, force="mesh")
    assert len(mesh.faces) == report["mesh"]["faces"]
    if not name.endswith(".stl"):
        assert len(mesh.vertices) == report["mesh"]["vertices"]
    cubic_mm = 1e9 if name.endswith(".glb") else 1.0  # glTF is in metres
    assert mesh.volume * cubic_mm == pytest.approx(report["volume"], rel=1e-5)
    assert result.stderr == ""  # --quiet


def test_otsu_is_the_default_for_files_and_is_reported(tmp_path):
    source = NIBABEL_DATA / "anatomical.nii"
    result = run("extract", source, "-o", tmp_path / "a.ply")
    assert result.exit_code == 0, result.output
    from mtiso.analysis.levels import otsu_threshold

    otsu = otsu_threshold(mtiso.load(str(source)).data)
    assert f"level {otsu:g} (otsu)" in result.stderr
    mesh = trimesh.load(tmp_path / "a.ply", process=False)
    assert mesh.volume > 0  # outward even though the affine flips x


def test_spaces_mirror_the_mesh(tmp_path):
    meshes = {}
    for space in ("ras", "lps", "voxel"):
        result = run("extract", "phantom:ellipsoid:radii=5x4x3,offset=1x2x3,spacing=0.8",
                     "--space", space, "-o", tmp_path / f"{space}.obj", "-q")
        assert result.exit_code == 0, result.output
        meshes[space] = trimesh.load(tmp_path / f"{space}.obj", process=False)
    np.testing.assert_allclose(meshes["lps"].vertices, meshes["ras"].vertices * [-1, -1, 1],
                               atol=1e-6)
    assert meshes["lps"].volume == pytest.approx(meshes["ras"].volume, rel=1e-6)
    assert meshes["lps"].volume > 0
    assert meshes["voxel"].volume == pytest.approx(meshes["ras"].volume / 0.8 ** 3, rel=1e-6)
    assert (tmp_path / "lps.obj").read_text().startswith("# SPACE=LPS")


def test_several_inputs_with_template_and_out_dir(tmp_path):
    np.save(tmp_path / "a.npy", mtiso.load(SPHERE).data)
    np.save(tmp_path / "b.npy", mtiso.load("phantom:sphere:radius=4").data)
    inputs = [tmp_path / "a.npy", tmp_path / "b.npy"]
    result = run("extract", *inputs, "-l", "0", "-s", "24", "-o",
                 tmp_path / "{stem}_{scheme}_{level}.stl", "-q")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "a_24_0.stl").exists() and (tmp_path / "b_24_0.stl").exists()
    result = run("extract", *inputs, "-l", "0", "--out-dir", tmp_path / "meshes", "-q")
    assert result.exit_code == 0, result.output
    assert sorted(os.listdir(tmp_path / "meshes")) == ["a.ply", "b.ply"]
    result = run("extract", *inputs, "-l", "0", "-o", tmp_path / "same.ply")
    assert result.exit_code == exitcodes.USAGE
    assert "would write the same" in result.stderr and not (tmp_path / "same.ply").exists()


def test_largest_smooth_decimate(tmp_path):
    x = np.arange(30.0)
    p = np.stack(np.meshgrid(x, x[:16], x[:16], indexing="ij"), -1)
    two = np.maximum(6 - np.linalg.norm(p - [8, 8, 8], axis=-1),
                     3 - np.linalg.norm(p - [22, 8, 8], axis=-1))
    np.save(tmp_path / "two.npy", two)
    result = run("extract", tmp_path / "two.npy", "-l", "0", "--largest", "--smooth", "5",
                 "--decimate", "0.5", "-o", tmp_path / "one.ply", "--json", "-q")
    assert result.exit_code == 0, result.output
    mesh = trimesh.load(tmp_path / "one.ply", process=False)
    assert mesh.body_count == 1
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 6 ** 3, rel=0.05)
    plain = json.loads(run("extract", tmp_path / "two.npy", "-l", "0", "--json").stdout)
    assert len(mesh.faces) < 0.6 * (plain["mesh"]["faces"])


def _closed_and_manifold(path):
    """The mesh file as a reader that merges vertices sees it: every edge in two faces
    that run it both ways, and every vertex's faces one fan."""
    from mtiso.analysis.mesh import mesh_topology

    mesh = trimesh.load(path, force="mesh")  # merges vertices by position
    counts = mesh_topology(mesh.vertices, mesh.faces)
    return (mesh.is_watertight and mesh.is_winding_consistent
            and counts["nonmanifold_edges"] == counts["nonmanifold_vertices"] == 0)


def test_postprocessing_keeps_the_mesh_closed_and_manifold_and_reports_each_step(tmp_path):
    x = np.arange(30.0)
    p = np.stack(np.meshgrid(x, x[:16], x[:16], indexing="ij"), -1)
    two = np.maximum(6 - np.linalg.norm(p - [8.3, 8.1, 7.6], axis=-1),  # off the lattice
                     3 - np.linalg.norm(p - [22.4, 8.2, 7.7], axis=-1))
    np.save(tmp_path / "two.npy", two)
    out, report_path = tmp_path / "one.stl", tmp_path / "r.json"
    result = run("extract", tmp_path / "two.npy", "-l", "0", "-s", "24", "--largest",
                 "--smooth", "5", "--decimate", "0.5", "-o", out, "--report", report_path, "-q")
    assert result.exit_code == 0, result.output
    report = json.loads(report_path.read_text())
    assert _closed_and_manifold(out)
    assert report["mesh"]["watertight"] and report["mesh"]["manifold"]
    assert report["mesh"]["faces"] == len(trimesh.load(out, process=False).faces)
    steps = report["postprocess"]
    assert [s["step"] for s in steps] == ["largest", "smooth", "decimate"]
    assert all(s["applied"] for s in steps)
    largest, smooth, decimate = steps
    assert (largest["components_before"], largest["components_after"]) == (2, 1)
    assert smooth["iterations"] == 5 and smooth["method"] == "taubin"
    assert decimate["reduction"] == 0.5 and decimate["faces_after"] == report["mesh"]["faces"]
    assert decimate["faces_before"] == smooth["faces_after"] == largest["faces_after"]
    # the whole volume's voxels are not the kept sphere's
    assert report["voxel_volume"] is None
    assert report["voxel_volume_all_components"] == np.count_nonzero(two >= 0)
    assert report["volume"] == pytest.approx(4 / 3 * np.pi * 6 ** 3, rel=0.05)
    plain = json.loads(run("extract", tmp_path / "two.npy", "-l", "0", "--json", "-q").stdout)
    assert plain["postprocess"] == [] and plain["voxel_volume"] == np.count_nonzero(two >= 0)


def test_a_decimation_that_would_break_the_mesh_is_not_written_silently(tmp_path):
    """Quadric decimation joins the close sheets of a folded surface (non-manifold
    edges and vertices): the written mesh stays closed and manifold, and what was not
    done is said on stderr (even with -q) and in the report."""
    ndimage = pytest.importorskip("scipy.ndimage")
    rng = np.random.default_rng(1)
    folded = ndimage.gaussian_filter(rng.normal(size=(48, 48, 48)), 2.0)
    np.save(tmp_path / "folded.npy", folded + 1e-3 * rng.random(folded.shape))  # no ties
    out, report_path = tmp_path / "f.stl", tmp_path / "r.json"
    result = run("extract", tmp_path / "folded.npy", "-l", "0", "--decimate", "0.8", "-o", out,
                 "--report", report_path, "-q")
    assert result.exit_code == 0, result.output
    assert _closed_and_manifold(out)
    from mtiso.analysis import meshops

    surface = mtiso.extract(np.load(tmp_path / "folded.npy"), 0.0, close=True)
    plain = meshops.decimate(surface, reduction=0.8)  # what the test is about
    assert meshops.damage(meshops.topology(surface), meshops.topology(plain))
    (step,) = json.loads(report_path.read_text())["postprocess"]
    assert step["step"] == "decimate" and step["reduction"] == 0.8
    if not step["applied"] or step["achieved_reduction"] < 0.75:
        assert step["warning"] and f"Warning: {step['warning']}" in result.stderr
    else:
        assert result.stderr == ""


def test_force_overwrites_and_its_absence_refuses(tmp_path):
    out = tmp_path / "s.ply"
    out.write_text("precious")
    assert_fails(run("extract", SPHERE, "-o", out), exitcodes.OUTPUT,
                 f"Error: {out}: exists (use --force to overwrite)", tmp_path, ["s.ply"])
    assert out.read_text() == "precious"
    assert run("extract", SPHERE, "-o", out, "--force", "-q").exit_code == 0
    assert out.read_bytes().startswith(b"ply")


def test_four_d_input_needs_volume_index(tmp_path):
    source = NIBABEL_DATA / "example4d.nii.gz"
    assert_fails(run("extract", source, "-o", tmp_path / "x.ply"), exitcodes.INPUT,
                 "4D image with 2 volumes: choose one with --volume-index 0..1", tmp_path)
    result = run("extract", source, "--volume-index", "1", "-o", tmp_path / "x.ply", "-q")
    assert result.exit_code == 0, result.output


def test_info_describes_every_volume_of_a_4d_image():
    source = NIBABEL_DATA / "example4d.nii.gz"
    result = run("info", source, "--json")
    assert result.exit_code == 0, result.output
    described = json.loads(result.stdout)
    assert described["source"] == str(source) and len(described["volumes"]) == 2
    for index, facts in enumerate(described["volumes"]):
        data = np.asanyarray(nib.load(source).dataobj[..., index])
        assert (facts["volume_index"], facts["volumes"]) == (index, 2)
        assert facts["shape"] == list(data.shape)
        assert facts["range"] == [float(data.min()), float(data.max())]
        assert facts == json.loads(run("info", source, "--volume-index", index,
                                       "--json").stdout)
    text = run("info", source).stdout
    assert text.startswith("volume 0 of 2:\nsource:") and "\n\nvolume 1 of 2:\n" in text


def _bad_files(tmp_path):
    (tmp_path / "text.nii").write_text("hello\n" * 100)
    good = (NIBABEL_DATA / "example4d.nii.gz").read_bytes()
    (tmp_path / "cut.nii.gz").write_bytes(good[: len(good) // 3])
    np.zeros(1000, np.int16).tofile(tmp_path / "v.raw")
    np.save(tmp_path / "nan.npy", np.full((4, 4, 4), np.nan))
    np.save(tmp_path / "ramp.npy", np.arange(64.0).reshape(4, 4, 4))


BAD_INPUTS = [
    (["missing.nii"], exitcodes.INPUT, "missing.nii: no such file or directory"),
    (["text.nii"], exitcodes.INPUT, "text.nii: not a nifti file"),
    (["cut.nii.gz", "--volume-index", "0"], exitcodes.INPUT, "truncated or corrupt"),
    (["v.raw", "--shape", "10x10x11", "--dtype", "int16"], exitcodes.INPUT,
     "v.raw: expected 2200 bytes (0 header + 10x10x11 int16), got 2000"),
    (["nan.npy"], exitcodes.INPUT, "nan.npy: the volume holds no finite values"),
    (["ramp.npy", "-l", "100"], exitcodes.EMPTY, "level 100 is outside the data range [0, 63]"),
    (["ramp.npy", "-l", "0", "--no-close"], exitcodes.EMPTY, "empty surface at level 0"),
    (["phantom:cube"], exitcodes.INPUT, "phantom:cube: unknown phantom 'cube'"),
]


@pytest.mark.parametrize("args, code, message", BAD_INPUTS)
def test_bad_input_through_cli_runner(tmp_path, args, code, message):
    _bad_files(tmp_path)
    before = sorted(os.listdir(tmp_path))
    first = args[0] if args[0].startswith("phantom:") else tmp_path / args[0]
    result = run("extract", first, *args[1:], "-o", tmp_path / "out.ply",
                 "--report", tmp_path / "r.json")
    assert_fails(result, code, message, tmp_path, before)


@pytest.mark.parametrize("args, message", [
    (["-s", "7"], "Invalid value for '-s' / '--scheme'"),
    (["-l", "high"], "'high' is neither a number nor 'otsu'"),
    (["--decimate", "2"], "Invalid value for '--decimate'"),
    (["--shape", "1x2"], "does not have 3 values"),
    (["--smooth", "0"], "Invalid value for '--smooth'"),
])
def test_bad_option_values_are_usage_errors(tmp_path, args, message):
    result = run("extract", SPHERE, *args, "-o", tmp_path / "s.ply")
    assert result.exit_code == exitcodes.USAGE
    assert message in result.stderr and "Traceback" not in result.output
    assert os.listdir(tmp_path) == []


def test_unwritable_output(tmp_path):
    (tmp_path / "file").write_text("")
    for args in (["--out-dir", tmp_path / "file" / "sub"], ["-o", tmp_path / "file" / "s.ply"]):
        assert_fails(run("extract", SPHERE, *args), exitcodes.OUTPUT,
                     f"cannot create folder {tmp_path / 'file'}", tmp_path, ["file"])


def test_real_process_bad_input_and_success(tmp_path):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    bad = subprocess.run([sys.executable, "-m", "mtiso", "extract", str(tmp_path / "none.nii"),
                          "-o", str(tmp_path / "x.ply")], capture_output=True, text=True,
                         env=env, timeout=120)
    assert bad.returncode == exitcodes.INPUT
    assert bad.stderr.strip() == f"Error: {tmp_path / 'none.nii'}: no such file or directory"
    assert bad.stdout == "" and os.listdir(tmp_path) == []
    good = subprocess.run([sys.executable, "-m", "mtiso", "extract", SPHERE, "-v", "-o",
                           str(tmp_path / "s.ply")], capture_output=True, text=True,
                          env=env, timeout=120)
    assert good.returncode == 0, good.stderr
    assert "[1/3] load phantom:sphere:radius=5" in good.stderr
    assert os.listdir(tmp_path) == ["s.ply"]


def test_info_facts(tmp_path):
    source = NIBABEL_DATA / "anatomical.nii"
    result = run("info", source, "--json")
    assert result.exit_code == 0, result.output
    facts = json.loads(result.stdout)
    image = nib.load(source)
    assert facts["shape"] == list(image.shape) and facts["dtype"] == "int16"
    assert facts["orientation"] == "".join(nib.aff2axcodes(image.affine))
    assert facts["range"] == [float(image.get_fdata().min()), float(image.get_fdata().max())]
    text = run("info", source).stdout
    assert "orientation:" in text and "otsu threshold:" in text
    lps = json.loads(run("info", source, "--space", "lps", "--json").stdout)
    assert lps["orientation"] == "".join(nib.aff2axcodes(image.affine))  # same anatomy
    np.testing.assert_allclose(lps["bounding_box"][0][2], facts["bounding_box"][0][2])
    phantom = json.loads(run("info", SPHERE, "--json").stdout)
    assert phantom["truth"]["area"] == pytest.approx(4 * np.pi * 25)


def test_info_lists_dicom_series(tmp_path):
    from test_io_dicom import simple_affine, stack, write_series

    write_series(tmp_path / "a", stack(), simple_affine(), series_uid="1.2.3.1")
    write_series(tmp_path / "b", stack(n=3), simple_affine(), series_uid="1.2.3.2")
    result = run("info", tmp_path)
    assert result.exit_code == 0
    assert "2 DICOM series" in result.stdout and "1.2.3.2" in result.stdout
    facts = json.loads(run("info", tmp_path, "--series", "1.2.3.2", "--json").stdout)
    assert facts["shape"] == [3, 8, 9] and facts["series_uid"] == "1.2.3.2"
    assert facts["space"] == "LPS"


def test_schemes_lists_every_scheme():
    rows = json.loads(run("schemes", "--json").stdout)
    assert {r["name"] for r in rows} == set(mtiso.SCHEMES)
    assert {r["name"]: r["tets"] for r in rows}["48"] == 48
    text = run("schemes").stdout
    assert all(name in text for name in mtiso.SCHEMES)


@pytest.mark.parametrize("command", ["extract", "info", "schemes"])
def test_help_has_an_example(command):
    result = run(command, "--help")
    assert result.exit_code == 0 and "Example" in result.stdout
    if command != "schemes":
        assert "Exit codes" in result.stdout


def test_importing_mtiso_and_every_help_load_no_heavy_library():
    """``import mtiso`` and ``mtiso COMMAND --help`` load neither numba (with scipy, half
    a second) nor the readers and writers: those come with the work that needs them."""
    from mtiso.cli.main import COMMANDS

    heavy = ("numba", "scipy", "trimesh", "nibabel", "pydicom", "dask", "zarr", "h5py",
             "matplotlib", "vtkmodules", "SimpleITK", "skimage")
    code = ("import contextlib, io, sys\n"
            "import mtiso\n"
            "from mtiso.cli.main import main\n"
            f"for args in [['--help']] + [[name, '--help'] for name in {list(COMMANDS)!r}]:\n"
            "    with contextlib.redirect_stdout(io.StringIO()):\n"
            "        with contextlib.suppress(SystemExit):\n"
            "            main(args)\n"
            f"print(sorted(name for name in {heavy!r} if name in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout == "[]\n", done.stdout


def test_every_command_help_works_without_the_editable_install_hook(tmp_path):
    """A plain ``pip install .`` has no import hook that loads ``importlib.util`` and
    friends first: import the package from a copy with site processing off (``-S``), so
    a submodule used through a parent that was never imported fails here too."""
    import shutil
    import site
    from mtiso.cli.main import COMMANDS

    shutil.copytree(os.path.dirname(mtiso.__file__), tmp_path / "mtiso",
                    ignore=shutil.ignore_patterns("__pycache__"))
    path = [str(tmp_path)] + site.getsitepackages()
    for args in [["--help"]] + [[name, "--help"] for name in COMMANDS]:
        code = (f"import sys; sys.path[:0] = {path!r}; from mtiso.cli.main import main; "
                f"main({args!r})")
        done = subprocess.run([sys.executable, "-S", "-c", code], cwd=tmp_path,
                              capture_output=True, text=True)
        assert done.returncode == 0, (args, done.stderr)
        assert "Usage: mtiso" in done.stdout, args


# --- one language across commands (issue 10, section 4) ---

def NO_SUCH_OPTION(name):  # noqa: N802  click's own message, worded as this click words it
    return click.NoSuchOption(name).format_message()


def _help(*command):
    result = run(*command, "--help")
    assert result.exit_code == 0, result.output
    return " ".join(result.stdout.split())  # click wraps the help text


def test_every_command_that_writes_a_folder_calls_it_out_dir():
    for command in (["extract"], ["study", "sphere"]):
        assert "--out-dir DIR" in _help(*command)


def test_study_writes_into_out_dir_and_creates_it(tmp_path):
    pytest.importorskip("matplotlib")
    target = tmp_path / "new" / "study"
    result = run("study", "sphere", "--out-dir", target, "--radii", "1:2:1", "--schemes", "6",
                 "--values", "real", "--aux", "linear", "--jobs", "1", "-q")
    assert result.exit_code == 0, result.output
    assert sorted(os.listdir(target)) == ["area_error.png", "sphere_study.csv",
                                          "volume_error.png"]
    assert_usage_error(run("study", "sphere", "-o", tmp_path / "old"), NO_SUCH_OPTION("-o"))


@pytest.mark.parametrize("command", [["extract"], ["render"], ["compare"], ["study", "sphere"]])
def test_every_command_that_writes_has_f_force(command):
    assert "-f, --force" in _help(*command)


def test_extract_f_overwrites(tmp_path):
    out = tmp_path / "s.ply"
    out.write_text("old")
    assert run("extract", SPHERE, "-o", out, "-f", "-q").exit_code == 0
    assert out.read_bytes().startswith(b"ply")


def test_smooth_means_mesh_smoothing_and_render_says_shading():
    assert "--smooth N" in _help("extract")
    text = _help("render")
    assert "--shading [flat|smooth]" in text and "--smooth" not in text and "--flat" not in text
    assert_usage_error(run("render", SPHERE, "--smooth", "-o", "x.png"),
                       NO_SUCH_OPTION("--smooth"))
    assert_usage_error(run("render", SPHERE, "--shading", "bumpy", "-o", "x.png"),
                       "Invalid value for '--shading': 'bumpy' is not one of 'flat', 'smooth'.")


@pytest.mark.parametrize("args, message", [
    (["extract", SPHERE, "-o", "x.vtk"], "Invalid value for '-o' / '--output': 'x.vtk': "
                                         "unknown mesh format '.vtk'; use .ply, .obj, .stl, "
                                         ".off, .glb, .gii"),
    (["extract", SPHERE, "-o", "x"], "Invalid value for '-o' / '--output': 'x': unknown mesh "
                                     "format '(no suffix)'; use .ply, .obj, .stl, .off, .glb, "
                                     ".gii"),
    (["extract", SPHERE, "--out-dir", "meshes", "-o", "{stem}.vtk"],
     "Invalid value for '-o' / '--output': 'meshes/sphere.vtk': unknown mesh format '.vtk'; "
     "use .ply, .obj, .stl, .off, .glb, .gii"),
    (["render", SPHERE, "-o", "x.jpg"], "Invalid value for '-o' / '--output': 'x.jpg': "
                                        "unknown image format '.jpg'; use .png"),
    (["compare", SPHERE, "--render", "x.jpg"], "Invalid value for '--render': 'x.jpg': "
                                               "unknown image format '.jpg'; use .png"),
])
def test_an_unknown_output_suffix_is_a_usage_error_listing_the_formats(tmp_path, monkeypatch,
                                                                     args, message):
    monkeypatch.chdir(tmp_path)
    assert_usage_error(run(*args), message, tmp_path)


def test_missing_output_folders_are_created_as_out_dir_does(tmp_path):
    out, report = tmp_path / "a" / "b" / "s.ply", tmp_path / "c" / "r.json"
    result = run("extract", SPHERE, "-o", out, "--report", report, "-q")
    assert result.exit_code == 0, result.output
    assert out.read_bytes().startswith(b"ply") and json.loads(report.read_text())["mesh"]
    # made only once there is a surface to write: a failed run leaves no folder
    result = run("extract", SPHERE, "-l", "100", "-o", tmp_path / "d" / "s.ply")
    assert_fails(result, exitcodes.EMPTY, "level 100 is outside the data range")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("args, option", [
    (["-l", "30", "-l", "80"], "'-l' / '--level'"),
    (["--level=3", "-l3"], "'-l' / '--level'"),
    (["-s", "6", "--scheme", "24"], "'-s' / '--scheme'"),
    (["--close", "--no-close"], "'--close' / '--no-close'"),  # a switch: see the message
    (["--report", "a.json", "--report", "b.json"], "'--report'"),
    (["-o", "a.ply", "-o", "b.ply"], "'-o' / '--output'"),
])
def test_a_repeated_single_valued_option_is_a_usage_error(tmp_path, monkeypatch, args, option):
    monkeypatch.chdir(tmp_path)
    result = run("extract", SPHERE, *args, *([] if "-o" in args else ["-o", "s.ply"]))
    what = "a switch" if "--close" in args else "one value"
    assert_usage_error(result, f"Option {option} is given more than once (it takes {what}).",
                       tmp_path)


def test_a_repeated_option_of_other_commands_is_a_usage_error(tmp_path):
    assert_usage_error(run("info", SPHERE, "--series", "1", "--series", "2"),
                       "Option '--series' is given more than once (it takes one value).")
    assert_usage_error(run("render", SPHERE, "--size", "64x64", "--size", "32x32",
                           "-o", tmp_path / "x.png"),
                       "Option '--size' is given more than once (it takes one value).", tmp_path)
    assert_usage_error(run("theory", "--radius", "0.3", "--radius", "0.2"),
                       "Option '--radius' is given more than once (it takes one value).")


def test_a_repeated_plain_flag_means_the_same(tmp_path):
    assert run("extract", SPHERE, "-o", tmp_path / "s.ply", "-q", "-q").exit_code == 0


@pytest.mark.parametrize("name, args, message", [
    ("anatomical.nii", ["--volume-index", "1"],
     "3D image: --volume-index 1 applies only to 4D images"),
    ("anatomical.nii", ["--volume-index", "0"],
     "3D image: --volume-index 0 applies only to 4D images"),
    ("anatomical.nii", ["--shape", "2x2x2"], "option 'shape' does not apply to nifti input"),
    ("anatomical.nii", ["--dtype", "int16"], "option 'dtype' does not apply to nifti input"),
    ("example4d.nii.gz", ["--volume-index", "0", "--byte-order", "big"],
     "option 'byte_order' does not apply to nifti input"),
])
def test_an_option_that_does_not_apply_to_the_input_is_an_error(tmp_path, name, args, message):
    source = NIBABEL_DATA / name
    for command in (["extract", source, "-o", tmp_path / "x.ply"], ["info", source]):
        assert_fails(run(*command, *args), exitcodes.INPUT, f"Error: {source}: {message}",
                     tmp_path)


def test_volume_index_still_picks_a_volume_of_a_4d_image_with_one_volume(tmp_path):
    image = nib.Nifti1Image(mtiso.load(SPHERE).data[..., None], np.eye(4))
    image.to_filename(tmp_path / "one.nii")
    result = run("extract", tmp_path / "one.nii", "--volume-index", "0", "-l", "0", "-o",
                 tmp_path / "s.ply", "-q")
    assert result.exit_code == 0, result.output
    assert_fails(run("info", tmp_path / "one.nii", "--volume-index", "1"), exitcodes.INPUT,
                 f"Error: {tmp_path / 'one.nii'}: volume index 1 out of range 0..0")


def test_ascii_applies_only_to_ply_and_stl(tmp_path):
    for args in (["-o", tmp_path / "s.obj"], ["--report", tmp_path / "r.json"]):
        assert_usage_error(run("extract", SPHERE, "--ascii", *args),
                           "Option '--ascii' applies only to a .ply or .stl output (-o).",
                           tmp_path)


def test_scheme_aliases_are_shown_as_aliases_not_as_choices(tmp_path):
    names = "|".join(mtiso.SCHEMES)
    aliases = ", ".join(f"{a} = {s.name}" for s in mtiso.SCHEMES.values() for a in s.aliases)
    assert aliases == "5 = 5e, 24b = 24"
    for command in (["extract"], ["render"], ["compare"]):
        text = _help(*command)
        if command != ["compare"]:  # compare takes --schemes only
            assert f"-s, --scheme [{names}]" in text
            assert f"(aliases {aliases};" in text
    result = run("extract", SPHERE, "-s", "24b", "--json", "-q")
    assert json.loads(result.stdout)["scheme"] == "24"
    assert_usage_error(run("extract", SPHERE, "-s", "7", "-o", tmp_path / "s.ply"),
                       f"Invalid value for '-s' / '--scheme': '7' is not a scheme: choose one "
                       f"of {', '.join(mtiso.SCHEMES)} (aliases {aliases})", tmp_path)
    assert_usage_error(run("compare", SPHERE, "--schemes", "5,7"),
                       f"Invalid value for '--schemes': '7' is not a scheme: choose from "
                       f"{', '.join(mtiso.SCHEMES)} (aliases {aliases})")


def test_smooth_without_scipy_names_the_extra_that_has_it(tmp_path, monkeypatch):
    import importlib.util

    tomllib = pytest.importorskip("tomllib")
    from mtiso.analysis import meshops

    extras = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())[
        "project"]["optional-dependencies"]
    assert any(r.startswith("scipy") for r in extras["smooth"])
    assert any(r.startswith("fast-simplification") for r in extras["decimate"])
    real = importlib.util.find_spec
    for missing, option, message in (
            ("scipy", ["--smooth", "5"], "--smooth: needs scipy: pip install 'mtiso[smooth]'"),
            ("fast_simplification", ["--decimate", "0.5"],
             "--decimate: needs fast-simplification: pip install 'mtiso[decimate]'")):
        monkeypatch.setattr(meshops.importlib.util, "find_spec",
                            lambda name, *a, missing=missing: None if name == missing
                            else real(name, *a))
        result = run("extract", SPHERE, *option, "-o", tmp_path / "s.ply")
        assert_fails(result, exitcodes.UNAVAILABLE, f"Error: {message}", tmp_path)
        assert "[1/" not in result.stderr  # refused before any work


@pytest.mark.parametrize("args, message", [
    (["-o", "x.ply", "--report", "x.ply", "--force"],
     "--report 'x.ply' is the same file as -o 'x.ply': give different paths"),
    (["-o", "x.ply", "--report", "./sub/../x.ply"],
     "--report './sub/../x.ply' is the same file as -o 'x.ply': give different paths"),
    (["-o", "x.ply", "--report", "link.json", "--force"],
     "--report 'link.json' is the same file as -o 'x.ply': give different paths"),
    (["-o", "x.ply", "--report", "hard.json", "--force"],
     "--report 'hard.json' is the same file as -o 'x.ply': give different paths"),
    (["-o", "{stem}.ply", "--report", "sphere.ply", "--force"],
     "--report 'sphere.ply' is the same file as -o 'sphere.ply': give different paths"),
    (["-o", "x.ply", "--report", "in.npy", "--force"],
     "--report 'in.npy' is the same file as the input 'in.npy': give different paths"),
])
def test_two_outputs_that_are_the_same_file_are_a_usage_error(tmp_path, monkeypatch, args,
                                                              message):
    monkeypatch.chdir(tmp_path)
    os.mkdir("sub")
    np.save("in.npy", mtiso.load(SPHERE).data)
    with open("x.ply", "w") as handle:
        handle.write("mine")
    os.symlink("x.ply", "link.json")
    os.link("x.ply", "hard.json")
    before = sorted(os.listdir())
    source = "in.npy" if "in.npy" in args else SPHERE
    assert_usage_error(run("extract", source, "-l", "0", *args), message, tmp_path, before)
    assert open("x.ply").read() == "mine"


def test_an_output_level_template_that_meets_the_report_is_a_usage_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_usage_error(run("extract", SPHERE, "-o", "{level}.ply", "--report", "0.ply"),
                       "--report '0.ply' is the same file as -o '0.ply': give different paths",
                       tmp_path)


def test_compare_and_render_outputs_must_differ_from_each_other_and_the_inputs(tmp_path,
                                                                             monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_usage_error(run("compare", SPHERE, "-o", "c.png", "--render", "c.png"),
                       "--render 'c.png' is the same file as -o 'c.png': give different paths",
                       tmp_path)
    sphere = mtiso.extract(mtiso.load(SPHERE).data, 0.0)
    sphere.to_trimesh().export("m.ply")
    os.symlink("m.ply", "m.png")
    assert_usage_error(run("render", "m.ply", "-o", "m.png", "--force"),
                       "-o 'm.png' is the same file as the input 'm.ply': give different paths")


@pytest.mark.parametrize("template, shown", [
    ("{stem.__class__}.ply", "{stem.__class__}"),
    ("{stem.__class__.__init__.__globals__}.ply", "{stem.__class__.__init__.__globals__}"),
    ("{0}.ply", "{0}"), ("{}.ply", "{}"), ("{stem[0]}.ply", "{stem[0]}"),
    ("{stem!r}.ply", "{stem!r}"), ("{level:>8}.ply", "{level:>8}"), ("{name}.ply", "{name}"),
])
@pytest.mark.parametrize("option", ["-o", "--report"])
def test_output_templates_allow_only_the_documented_fields(tmp_path, monkeypatch, template,
                                                           shown, option):
    monkeypatch.chdir(tmp_path)
    if option == "--report":
        template = template.replace(".ply", ".json")
    hint = "'-o' / '--output'" if option == "-o" else "'--report'"
    assert_usage_error(run("extract", SPHERE, option, template),
                       f"Invalid value for {hint}: {template!r}: {shown} is not a field; use "
                       f"{{stem}}, {{scheme}}, {{level}}", tmp_path)


def test_a_broken_template_and_braces_in_a_folder_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_usage_error(run("extract", SPHERE, "-o", "{stem.ply"),
                       "Invalid value for '-o' / '--output': '{stem.ply': expected '}' before "
                       "end of string (write {{ and }} for braces)", tmp_path)
    result = run("extract", SPHERE, "--out-dir", "a{b}", "-o", "{stem}_{{x}}.ply", "-q")
    assert result.exit_code == 0, result.output
    assert os.listdir("a{b}") == ["sphere_{x}.ply"]


@pytest.mark.parametrize("args, message", [
    (["extract", SPHERE, "-o", "x.vtk"], "Error: Invalid value for '-o' / '--output': 'x.vtk': "
                                         "unknown mesh format '.vtk'; use .ply, .obj, .stl, "
                                         ".off, .glb, .gii"),
    (["extract", SPHERE, "-l", "30", "-l", "80", "-o", "x.ply"],
     "Error: Option '-l' / '--level' is given more than once (it takes one value)."),
    (["extract", SPHERE, "-o", "x.ply", "--report", "x.ply", "--force"],
     "Error: --report 'x.ply' is the same file as -o 'x.ply': give different paths"),
    (["extract", SPHERE, "-o", "{stem.__class__}.ply"],
     "Error: Invalid value for '-o' / '--output': '{stem.__class__}.ply': {stem.__class__} is "
     "not a field; use {stem}, {scheme}, {level}"),
])
def test_usage_errors_in_a_real_process(tmp_path, args, message):
    # run from an empty folder, importing the package under test wherever it is installed
    env = dict(os.environ, PYTHONPATH=str(Path(mtiso.__file__).parents[1]))
    done = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-m", "mtiso",
                           *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == exitcodes.USAGE, done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines[0].startswith("Usage: mtiso ") and lines[-1] == message, done.stderr
    assert done.stdout == "" and os.listdir(tmp_path) == []


def test_the_loader_options_of_the_command_line_are_those_of_load():
    from mtiso.cli.options import LOADER_FIELDS
    from mtiso.io.registry import LOAD_OPTIONS

    assert LOADER_FIELDS == LOAD_OPTIONS


# --- batch runs that lose nothing (issue 15, part 3) ---------------------------------

def _batch(tmp_path):
    """Two good inputs around a bad one (a text file posing as NIfTI)."""
    np.save(tmp_path / "a.npy", mtiso.load(SPHERE).data)
    np.save(tmp_path / "c.npy", mtiso.load("phantom:sphere:radius=4").data)
    (tmp_path / "b.nii").write_text("not an image")
    return [tmp_path / "a.npy", tmp_path / "b.nii", tmp_path / "c.npy"]


def test_keep_going_runs_every_input_and_reports_failures_as_json_lines(tmp_path):
    inputs = _batch(tmp_path)
    out = tmp_path / "out"
    result = run("extract", *inputs, "-l", "0", "--out-dir", out, "--json", "-q", "--keep-going")
    assert result.exit_code == exitcodes.INPUT
    assert sorted(os.listdir(out)) == ["a.ply", "c.ply"]  # every good result is there
    assert result.stderr.strip().splitlines() == [
        f"Error: {inputs[1]}: not a nifti file (its first bytes do not match)",
        "Error: 1 of 3 inputs failed"]
    lines = result.stdout.splitlines()
    assert len(lines) == 3  # JSON Lines: one object per input, in order
    first, failure, last = (json.loads(line) for line in lines)
    assert first["input"]["source"] == str(inputs[0]) and last["input"]["source"] == str(inputs[2])
    assert failure == {"input": str(inputs[1]), "exit_code": exitcodes.INPUT,
                       "error": f"{inputs[1]}: not a nifti file (its first bytes do not match)"}


def test_without_keep_going_a_batch_stops_but_keeps_what_was_done(tmp_path):
    inputs = _batch(tmp_path)
    result = run("extract", *inputs, "-l", "0", "--out-dir", tmp_path / "out", "--json", "-q")
    assert result.exit_code == exitcodes.INPUT
    assert os.listdir(tmp_path / "out") == ["a.ply"]
    (line,) = result.stdout.splitlines()
    assert json.loads(line)["input"]["source"] == str(inputs[0])


def test_inputs_from_a_list_file_or_stdin(tmp_path):
    inputs = _batch(tmp_path)
    listing = tmp_path / "inputs.txt"
    listing.write_text(f"# the good ones\n{inputs[0]}\n\n  {inputs[2]}  \n")
    result = run("extract", "--from-list", listing, "-l", "0", "--json", "-q")
    assert result.exit_code == 0, result.output
    sources = [json.loads(line)["input"]["source"] for line in result.stdout.splitlines()]
    assert sources == [str(inputs[0]), str(inputs[2])]
    piped = CliRunner().invoke(cli, ["extract", "--from-list", "-", "-l", "0", "--json", "-q"],
                               input=f"{inputs[2]}\n")
    assert piped.exit_code == 0, piped.output
    assert [json.loads(line)["input"]["source"] for line in piped.stdout.splitlines()] == [
        str(inputs[2])]
    assert_usage_error(run("extract", "--from-list", tmp_path / "missing.txt", "--json"),
                       f"Invalid value for '--from-list': '{tmp_path / 'missing.txt'}': "
                       f"No such file or directory")
    assert_usage_error(run("extract", "--json"), "Missing argument 'INPUT...' (or --from-list "
                                                 "FILE).")


def test_jobs_in_processes_give_the_bytes_and_lines_of_one_process(tmp_path):
    inputs = _batch(tmp_path)
    outputs = {}
    out = tmp_path / "out"
    for jobs in ("1", "2"):
        shutil.rmtree(out, ignore_errors=True)
        result = run("extract", *inputs, "-l", "0", "-s", "24", "--out-dir", out, "--json",
                     "-q", "--keep-going", "-j", jobs)
        assert result.exit_code == exitcodes.INPUT, result.output
        assert result.stderr.strip().splitlines()[-1] == "Error: 1 of 3 inputs failed"
        lines = [json.loads(line) for line in result.stdout.splitlines()]
        for line in lines:  # what differs from run to run, or says how it ran
            line.pop("timing", None)
            line.pop("command_line", None)
            line.get("components", {}).pop("calibration", None)  # shipped or in memory
        outputs[jobs] = lines, {name: (out / name).read_bytes() for name in os.listdir(out)}
    assert sorted(outputs["2"][1]) == ["a.ply", "c.ply"]
    assert outputs["2"] == outputs["1"]


@pytest.mark.parametrize("jobs", ["1"])  # -j 2 takes the same path (summaries returned)
def test_a_bar_over_inputs_on_a_terminal_with_the_summaries_above_it(tmp_path, monkeypatch,
                                                                     jobs):
    from mtiso.cli import extract as extract_command

    monkeypatch.setattr(extract_command, "on_terminal", lambda: True)
    inputs = _batch(tmp_path)
    result = run("extract", *inputs, "-l", "0", "--out-dir", tmp_path / "out", "--keep-going",
                 "-j", jobs)
    assert result.exit_code == exitcodes.INPUT
    text = result.stderr
    assert "3/3" in text and "input" in text  # tqdm's bar, to its end
    summaries = [line for line in text.splitlines() if "vertices," in line]
    assert [line.split(":")[0] for line in summaries] == [
        str(tmp_path / "out" / "a.ply"), str(tmp_path / "out" / "c.ply")]  # in input order
    assert "[1/" not in text  # no stage lines under the bar
    quiet = run("extract", *inputs, "-l", "0", "--out-dir", tmp_path / "q", "--keep-going",
                "-q", "-j", jobs)
    assert quiet.stderr.strip().splitlines() == [  # no bar
        f"Error: {inputs[1]}: not a nifti file (its first bytes do not match)",
        "Error: 1 of 3 inputs failed"]


def test_the_output_help_names_every_mesh_format():
    """`mtiso --help` imports no writer, so -o's help spells the formats out: all of them."""
    import re

    from mtiso.io.export import FORMATS

    help_text = " ".join(run("extract", "--help").output.split())
    listed = re.search(r"the suffix picks the format: (.*?)\. ", help_text).group(1)
    assert re.findall(r"(?<![\w.])\.[a-z]+", listed) == list(FORMATS)  # not e.g. x.surf.gii
