"""Offscreen renders: image size, framing, shared camera, anatomical views, and the
documented failures (no VTK, no OpenGL) through the library and the CLI.

Images are small (a few hundred pixels) so the whole file runs in seconds.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("vtkmodules")
pytest.importorskip("PIL")
trimesh = pytest.importorskip("trimesh")

from click.testing import CliRunner  # noqa: E402
from PIL import Image  # noqa: E402

from mtiso.cli import exitcodes  # noqa: E402
from mtiso.cli.main import cli  # noqa: E402
from mtiso.errors import OutputError, UnavailableError  # noqa: E402
from mtiso.io import render as render_module  # noqa: E402
from mtiso.io.render import panel_layout, render_image, render_meshes  # noqa: E402

SIZE = (320, 160)
WHITE = 255


@pytest.fixture(scope="session")
def opengl():
    """Skip (with the reason) where this machine has no offscreen OpenGL at all; the
    failure path itself is tested below by simulation."""
    square = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))
    try:
        render_image([square], size=(16, 16), captions=[""])
    except UnavailableError as err:
        pytest.skip(f"no offscreen OpenGL here: {err}")


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=3, radius=1.0)


@pytest.fixture(scope="module")
def torus():
    # axis along z, so seen from the top it shows its hole
    return trimesh.creation.torus(major_radius=1.0, minor_radius=0.4)


@pytest.fixture(scope="module")
def mesh_file(tmp_path_factory, sphere):
    path = tmp_path_factory.mktemp("meshes") / "sphere.ply"
    sphere.export(path)
    return str(path)


def mesh_areas(image, count):
    """The mesh part (caption strip cut off) of each panel of ``image``."""
    height, width, _ = image.shape
    rows, cols, panel_width, cell_height, caption_height = panel_layout(count, (width, height))
    areas = []
    for index in range(count):
        row, col = divmod(index, cols)
        areas.append(image[row * cell_height:(row + 1) * cell_height - caption_height,
                           col * panel_width:(col + 1) * panel_width])
    return areas


def foreground(area):
    return (area != WHITE).any(axis=2)


def centroid(mask):
    rows, cols = np.nonzero(mask)
    return rows.mean(), cols.mean()


def test_png_has_requested_size_and_the_sphere_fills_the_expected_disk(opengl, tmp_path, sphere):
    path = tmp_path / "sphere.png"
    render_meshes([sphere], path, size=SIZE, captions=["sphere"])
    with Image.open(path) as png:
        assert png.size == SIZE and png.mode == "RGB"
        image = np.asarray(png)
    (area,) = mesh_areas(image, 1)
    # zoom 1 frames the sphere's height with the 5 % margin: a disk of this radius
    radius_px = area.shape[0] / 2 / render_module.MARGIN
    expected = np.pi * radius_px ** 2 / (area.shape[0] * area.shape[1])
    assert foreground(area).mean() == pytest.approx(expected, rel=0.05)
    # nothing drawn outside the disk's bounding box (the camera is centred on the mesh)
    rows, cols = np.nonzero(foreground(area))
    centre_row, centre_col = (area.shape[0] - 1) / 2, (area.shape[1] - 1) / 2
    assert np.abs(rows - centre_row).max() <= radius_px + 1
    assert np.abs(cols - centre_col).max() <= radius_px + 1


def test_sphere_and_torus_panels_differ_where_the_meshes_differ(opengl, sphere, torus):
    image = render_image([sphere, torus], size=SIZE, view="top", captions=["a", "a"])
    sphere_mask, torus_mask = (foreground(a) for a in mesh_areas(image, 2))
    middle = tuple(s // 2 for s in sphere_mask.shape)
    assert sphere_mask[middle] and not torus_mask[middle]  # the hole of the torus
    overlap = (sphere_mask & torus_mask).sum() / (sphere_mask | torus_mask).sum()
    assert overlap < 0.7


def test_identical_meshes_render_identical_panels(opengl, sphere, torus):
    image = render_image([torus, sphere, torus], size=(480, 160), captions=["x"] * 3,
                         edges=True)
    first, middle, last = mesh_areas(image, 3)
    assert np.array_equal(first, last)
    assert not np.array_equal(first, middle)


@pytest.mark.parametrize("space, patient_right_on_image_left", [("RAS", True), ("LPS", False)])
def test_front_view_is_anatomical_and_the_camera_is_shared(opengl, sphere, space,
                                                           patient_right_on_image_left):
    # the second sphere sits at +x: the patient's right in RAS, the left in LPS
    moved = (sphere.vertices + [3.0, 0.0, 0.0], sphere.faces)
    image = render_image([sphere, moved], size=SIZE, view="front", space=space,
                         captions=["a", "b"])
    _, col_still = centroid(foreground(mesh_areas(image, 2)[0]))
    _, col_moved = centroid(foreground(mesh_areas(image, 2)[1]))
    assert abs(col_moved - col_still) > 20  # the shared camera shows the offset
    assert (col_moved < col_still) == patient_right_on_image_left


def test_top_view_puts_anterior_up(opengl, sphere):
    forward = (sphere.vertices + [0.0, 3.0, 0.0], sphere.faces)  # +y is anterior in RAS
    image = render_image([sphere, forward], size=SIZE, view="top", space="RAS",
                         captions=["a", "b"])
    row_still, _ = centroid(foreground(mesh_areas(image, 2)[0]))
    row_forward, _ = centroid(foreground(mesh_areas(image, 2)[1]))
    assert row_forward < row_still - 20


def test_focus_centres_the_point_and_zoom_magnifies(opengl, sphere):
    moved = (sphere.vertices + [3.0, 0.0, 0.0], sphere.faces)
    whole = render_image([sphere, moved], size=SIZE, view="front", captions=["a", "b"])
    detail = render_image([sphere, moved], size=SIZE, view="front", captions=["a", "b"],
                          focus=(3.0, 0.0, 0.0), zoom=2.0)
    area = mesh_areas(detail, 2)[1]
    row, col = centroid(foreground(area))
    assert abs(row - (area.shape[0] - 1) / 2) < 2 and abs(col - (area.shape[1] - 1) / 2) < 2
    ratio = foreground(area).sum() / foreground(mesh_areas(whole, 2)[1]).sum()
    assert ratio == pytest.approx(4.0, rel=0.1)


def test_edges_and_smooth_shading_change_the_picture(opengl, sphere):
    flat = mesh_areas(render_image([sphere], size=SIZE, captions=["a"]), 1)[0]
    edged = mesh_areas(render_image([sphere], size=SIZE, captions=["a"], edges=True), 1)[0]
    smooth = mesh_areas(render_image([sphere], size=SIZE, captions=["a"], flat=False), 1)[0]
    mask = foreground(flat)
    assert edged[mask].mean() < flat[mask].mean() - 5  # dark edge lines
    assert not np.array_equal(flat, smooth)
    # flat shading: few distinct tones (one per facet); smooth: a gradient of many
    assert len(np.unique(smooth[mask], axis=0)) > len(np.unique(flat[mask], axis=0))


@pytest.mark.parametrize("kwargs, message", [
    ({"view": "sideways"}, "view"),
    ({"zoom": 0}, "zoom"),
    ({"focus": (1, 2)}, "focus"),
    ({"size": (8, 8)}, "size"),
    ({"captions": ["a", "b"]}, "captions"),
    ({"background": "chartreuse-ish"}, "background"),
    ({"space": "MNI"}, "space"),
])
def test_bad_arguments_raise_one_clear_value_error(sphere, kwargs, message):
    with pytest.raises(ValueError, match=message):
        render_image([sphere], **kwargs)


def test_empty_meshes_are_refused():
    empty = (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="empty"):
        render_image([empty], size=SIZE)


def test_missing_opengl_gives_exit_code_6_and_one_line(tmp_path, mesh_file, monkeypatch):
    monkeypatch.setattr(render_module, "opengl_problem",
                        lambda window: "no OpenGL available for offscreen rendering")
    out = tmp_path / "out.png"
    result = CliRunner().invoke(cli, ["render", mesh_file, "-o", str(out), "-q"])
    assert result.exit_code == exitcodes.UNAVAILABLE
    assert exitcodes.code_for(UnavailableError(out, "no OpenGL")) == exitcodes.UNAVAILABLE
    assert result.stderr == f"Error: {out}: no OpenGL available for offscreen rendering\n"
    assert not out.exists() and not list(tmp_path.iterdir())


def test_missing_vtk_names_the_extra(tmp_path, mesh_file, monkeypatch):
    monkeypatch.setitem(sys.modules, "vtkmodules.vtkRenderingOpenGL2", None)
    out = tmp_path / "out.png"
    result = CliRunner().invoke(cli, ["render", mesh_file, "-o", str(out), "-q"])
    assert result.exit_code == exitcodes.UNAVAILABLE
    assert "mtiso[render]" in result.stderr and result.stderr.count("\n") == 1
    assert not out.exists()


def test_broken_egl_without_osmesa_fails_cleanly_instead_of_crashing(tmp_path, mesh_file):
    # No EGL vendor: VTK falls back to OSMesa, which crashes the process on Render()
    # when libOSMesa is absent; mtiso must catch that first. (Where OSMesa is
    # installed the render simply succeeds.)
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES=os.devnull,
               VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    env.pop("DISPLAY", None)
    out = tmp_path / "out.png"
    done = subprocess.run([sys.executable, "-m", "mtiso", "render", mesh_file, "-o", str(out),
                           "-q", "--size", "64x64"], env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode in (exitcodes.OK, exitcodes.UNAVAILABLE), done.stderr
    if done.returncode == exitcodes.UNAVAILABLE:
        assert done.stderr.startswith(f"Error: {out}: no OpenGL")
        assert done.stderr.count("\n") == 1 and not out.exists()
    else:
        assert out.exists()


def test_cli_renders_a_volume_per_scheme_and_refuses_to_overwrite(opengl, tmp_path):
    out = tmp_path / "schemes.png"
    args = ["render", "phantom:sphere:radius=4", "--schemes", "6,24", "-o", str(out), "-q"]
    result = CliRunner().invoke(cli, args + ["--size", "200x100"])
    assert result.exit_code == 0, result.output
    with Image.open(out) as png:
        assert png.size == (200, 100)
        image = np.asarray(png)
    six, twenty_four = mesh_areas(image, 2)
    assert foreground(six).mean() > 0.2 and foreground(twenty_four).mean() > 0.2

    before = out.read_bytes()
    again = CliRunner().invoke(cli, args + ["--size", "100x100"])
    assert again.exit_code == exitcodes.OUTPUT
    assert again.stderr == f"Error: {out}: exists (use --force to overwrite)\n"
    assert out.read_bytes() == before
    forced = CliRunner().invoke(cli, args + ["--size", "100x100", "--force"])
    assert forced.exit_code == 0
    with Image.open(out) as png:
        assert png.size == (100, 100)


def test_cli_reports_bad_mesh_and_empty_surface_without_output(tmp_path, mesh_file):
    bad = tmp_path / "bad.ply"
    bad.write_text("not a mesh")
    out = tmp_path / "out.png"
    result = CliRunner().invoke(cli, ["render", mesh_file, str(bad), "-o", str(out), "-q"])
    assert result.exit_code == exitcodes.INPUT
    assert result.stderr.startswith(f"Error: {bad}: ") and result.stderr.count("\n") == 1

    empty = CliRunner().invoke(cli, ["render", "phantom:sphere:radius=4", "--level", "100",
                                     "-o", str(out), "-q"])
    assert empty.exit_code == exitcodes.EMPTY
    assert empty.stderr.startswith("Error: phantom:sphere:radius=4: ")
    assert not out.exists()


def test_cli_progress_goes_to_stderr_and_quiet_silences_it(opengl, tmp_path, mesh_file):
    def run(*flags):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}.png"
        result = CliRunner().invoke(cli, ["render", mesh_file, "-o", str(out),
                                          "--size", "64x64", *flags])
        assert result.exit_code == 0 and result.stdout == ""
        return result.stderr, out

    verbose, out = run("-v")
    assert "[1/2] load" in verbose and "[2/2] render" in verbose
    summary, out = run()
    assert summary == f"wrote {out}\n"
    quiet, _ = run("-q")
    assert quiet == ""


def test_library_refuses_existing_output_and_missing_directory(opengl, tmp_path, sphere):
    existing = tmp_path / "keep.png"
    existing.write_bytes(b"user's file")
    with pytest.raises(OutputError, match="exists"):
        render_meshes([sphere], existing, size=SIZE)
    assert existing.read_bytes() == b"user's file"
    with pytest.raises(OutputError, match="does not exist"):
        render_meshes([sphere], tmp_path / "missing" / "out.png", size=SIZE)
    render_meshes([sphere], existing, size=SIZE, force=True)
    with Image.open(existing) as png:
        assert png.size == SIZE
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.png"]  # no temp files left


def test_stl_vertices_are_merged_so_smooth_shading_matches_ply(opengl, tmp_path, sphere,
                                                              mesh_file):
    # STL stores three vertices per face; unmerged, smooth shading would still look faceted
    stl = tmp_path / "sphere.stl"
    sphere.export(stl)
    out = tmp_path / "out.png"
    result = CliRunner().invoke(cli, ["render", str(stl), mesh_file, "--shading", "smooth", "-q",
                                      "--size", "240x120", "-o", str(out)])
    assert result.exit_code == 0, result.stderr
    with Image.open(out) as png:
        from_stl, from_ply = mesh_areas(np.asarray(png), 2)
    assert np.array_equal(from_stl, from_ply)


def test_paper_fig8_example_renders_whole_and_detail_rows(opengl, tmp_path):
    import importlib.util

    script = os.path.join(os.path.dirname(__file__), "..", "examples", "paper_fig8.py")
    spec = importlib.util.spec_from_file_location("paper_fig8", script)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    out = tmp_path / "fig8.png"
    assert example.main(["--size", "240x200", "-o", str(out)]) == 0
    with Image.open(out) as png:
        assert png.size == (240, 200)
        image = np.asarray(png)
    whole, detail = image[:100], image[100:]
    for row in (whole, detail):
        six, twenty_four = mesh_areas(row, 2)
        assert foreground(six).mean() > 0.2
        assert not np.array_equal(six, twenty_four)  # the schemes look different
    assert example.main(["--size", "240x200", "-o", str(out)]) == exitcodes.OUTPUT
