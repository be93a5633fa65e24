"""``mask``: only the cells whose 8 corners are all in the mask make triangles (issue 15)."""

import itertools
import warnings
from collections import Counter

import numpy as np
import pytest

import mtiso
from mtiso.arguments import translation
from mtiso.extract import pad_with_background

SCHEME_AUX = [(scheme, aux) for scheme in mtiso.SCHEMES for aux in ("linear", "cubic")]


def _triangles(surface):
    """The surface's triangles as a multiset of vertex-position triples, each rotated to
    start at its smallest corner (winding kept)."""
    out = Counter()
    for face in surface.vertices[surface.faces]:
        corners = [tuple(p) for p in face.tolist()]
        first = corners.index(min(corners))
        out[tuple(corners[first:] + corners[:first])] += 1
    return out


def _gated_cells_triangles(volume, level, scheme, aux, mask, close):
    """The triangles of the cells whose corners are all in ``mask``, each cell extracted
    on its own by ``extract_block`` (which knows nothing of masks): with ``close``, in the
    padded volume, its padding in the mask."""
    affine = None
    if close:
        volume = pad_with_background(volume, level)
        mask = np.pad(mask, 1, constant_values=True)
        affine = translation(-1.0)
    expected = Counter()
    for cell in itertools.product(*(range(n - 1) for n in volume.shape)):
        if mask[tuple(slice(c, c + 2) for c in cell)].all():
            block = mtiso.extract_block(volume, level, cell, np.add(cell, 1), scheme=scheme,
                                        aux=aux, affine=affine)
            expected += _triangles(block)
    return expected


@pytest.mark.parametrize("scheme, aux", SCHEME_AUX)
def test_masked_surface_is_that_of_the_cells_in_the_mask(scheme, aux):
    rng = np.random.default_rng(7)
    # small integers: levels tie with lattice and auxiliary values (the tie cells' path)
    volume = rng.integers(0, 4, size=(5, 6, 5)).astype(np.float64)
    mask = rng.random(volume.shape) < 0.8
    for level, close in ((1.5, False), (2.0, False), (2.0, True)):
        surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, close=close, mask=mask)
        assert len(surface.faces) > 0
        assert _triangles(surface) == _gated_cells_triangles(volume, level, scheme, aux, mask,
                                                             close)
        assert np.unique(surface.faces).size == len(surface.vertices), "a vertex is on no face"
        measures = mtiso.measure(volume, level, scheme=scheme, aux=aux, close=close, mask=mask)
        assert measures.faces == len(surface.faces)
        assert measures.area == pytest.approx(surface.area, rel=1e-12)


@pytest.mark.parametrize("scheme", ["6", "48"])
def test_a_mask_of_every_point_changes_nothing(scheme):
    volume = np.random.default_rng(2).integers(0, 5, size=(7, 6, 8)).astype(np.int16)
    for close in (False, True):
        plain = mtiso.extract(volume, 2, scheme=scheme, close=close)
        masked = mtiso.extract(volume, 2, scheme=scheme, close=close,
                               mask=np.ones(volume.shape, np.uint8))
        assert masked.faces.tobytes() == plain.faces.tobytes()
        assert masked.vertices.tobytes() == plain.vertices.tobytes()


def test_a_mask_cuts_a_sphere_along_its_border():
    """The upper half of a sphere: open exactly along the mask's border plane z = 12, the
    rest closed, half the sphere's area."""
    import trimesh

    x = np.arange(25) - 12.0
    volume = 9.5 - np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + x[None, None, :] ** 2)
    mask = np.zeros(volume.shape, bool)
    mask[:, :, 12:] = True
    whole = mtiso.extract(volume, 0.0)
    half = mtiso.extract(volume, 0.0, mask=mask)
    assert half.vertices[:, 2].min() == 12.0
    mesh = trimesh.Trimesh(half.vertices, half.faces, process=True)
    border = mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]
    assert len(border) > 0
    assert (mesh.vertices[border.ravel(), 2] == 12.0).all(), "open away from the mask's border"
    assert half.area == pytest.approx(whole.area / 2, rel=1e-3)  # symmetric about z = 12


def test_mask_errors():
    volume = np.zeros((4, 4, 4))
    with pytest.raises(ValueError, match=r"^mask must have the volume's shape \(4, 4, 4\), "
                                         r"got \(4, 4, 3\)$"):
        mtiso.extract(volume, 0.5, mask=np.ones((4, 4, 3), bool))
    with pytest.raises(ValueError, match=r"^mask must be boolean or numeric, got dtype <U1$"):
        mtiso.measure(volume, 0.5, mask=np.full((4, 4, 4), "a"))


def test_an_empty_masked_surface_says_why():
    volume = np.zeros((6, 6, 6))
    volume[1:3, 1:3, 1:3] = 1.0
    mask = np.zeros(volume.shape, bool)
    mask[3:] = True
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        surface = mtiso.extract(volume, 0.5, mask=mask)
    assert surface.is_empty
    assert [str(w.message) for w in caught] == [
        "empty surface: no cell inside the mask crosses level 0.5"]


def _ball(tmp_path):
    x = np.arange(16) - 7.5
    volume = (6.0 - np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2
                            + x[None, None, :] ** 2)).astype(np.float32)
    mask = np.zeros(volume.shape, np.uint8)
    mask[:, :, 8:] = 1
    np.save(tmp_path / "ball.npy", volume)
    np.save(tmp_path / "mask.npy", mask)
    return volume, mask != 0


def test_extract_mask_option(tmp_path):
    import json

    import trimesh
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    volume, mask = _ball(tmp_path)
    out, report = tmp_path / "half.ply", tmp_path / "half.json"
    result = CliRunner().invoke(cli, ["extract", str(tmp_path / "ball.npy"), "-l", "0", "-q",
                                      "--mask", str(tmp_path / "mask.npy"), "-o", str(out),
                                      "--report", str(report)])
    assert result.exit_code == 0, result.output
    expected = mtiso.extract(volume, 0.0, close=True, mask=mask)  # the command closes
    written = trimesh.load(out, process=False)
    np.testing.assert_allclose(written.vertices, expected.vertices, atol=1e-5)  # float32 file
    np.testing.assert_array_equal(written.faces, expected.faces)
    assert json.loads(report.read_text())["mask"] == {
        "file": str(tmp_path / "mask.npy"), "points": volume.size,
        "points_in_mask": int(mask.sum())}


@pytest.mark.parametrize("mask_shape, message", [
    ((16, 16, 15), "mask has shape (16, 16, 15), the volume (16, 16, 16)"),
    (None, "no such file or directory")])
def test_extract_mask_errors(tmp_path, mask_shape, message):
    from click.testing import CliRunner

    from mtiso.cli import exitcodes
    from mtiso.cli.main import cli

    _ball(tmp_path)
    path = tmp_path / "other.npy"
    if mask_shape is not None:
        np.save(path, np.ones(mask_shape, np.uint8))
    out = tmp_path / "half.ply"
    result = CliRunner().invoke(cli, ["extract", str(tmp_path / "ball.npy"), "-l", "0",
                                      "--mask", str(path), "-o", str(out)])
    assert result.exit_code == exitcodes.INPUT
    assert result.output.splitlines()[-1] == f"Error: {path}: {message}"
    assert not out.exists()
    labels = CliRunner().invoke(cli, ["extract", str(tmp_path / "ball.npy"), "--labels", "all",
                                      "--mask", str(path), "-o", str(tmp_path / "{label}.ply")])
    assert labels.exit_code == exitcodes.USAGE
    assert labels.output.splitlines()[-1] == "Error: Option '--mask' does not apply with --labels."


def test_extract_mask_on_another_grid(tmp_path):
    import nibabel
    from click.testing import CliRunner

    from mtiso.cli import exitcodes
    from mtiso.cli.main import cli

    volume, mask = _ball(tmp_path)
    nibabel.save(nibabel.Nifti1Image(volume, np.eye(4)), tmp_path / "ball.nii")
    nibabel.save(nibabel.Nifti1Image(mask.astype(np.uint8), np.diag([1.0, 1.0, 2.0, 1.0])),
                 tmp_path / "mask.nii")
    result = CliRunner().invoke(cli, ["extract", str(tmp_path / "ball.nii"), "-l", "0",
                                      "--mask", str(tmp_path / "mask.nii"),
                                      "-o", str(tmp_path / "half.ply")])
    assert result.exit_code == exitcodes.INPUT
    assert result.output.splitlines()[-1] == (
        f"Error: {tmp_path / 'mask.nii'}: mask is not on the volume's grid: its affine "
        f"differs from the volume's")


def test_step_size_takes_every_nth_point():
    """As scikit-image's step_size: the surface of the subsampled lattice, in place."""
    x = np.arange(23) - 11.3
    volume = 8.0 - np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2
                           + x[None, None, :] ** 2)
    for step in (2, 3):
        coarse = mtiso.extract(volume, 0.0, step_size=step, spacing=(0.5, 1.0, 2.0))
        spacing = (0.5 * step, 1.0 * step, 2.0 * step)
        subsampled = mtiso.extract(volume[::step, ::step, ::step], 0.0, spacing=spacing)
        assert coarse.vertices.tobytes() == subsampled.vertices.tobytes()
        assert coarse.faces.tobytes() == subsampled.faces.tobytes()
        assert mtiso.measure(volume, 0.0, step_size=step).faces == len(coarse.faces)
        # where scikit-image puts it: the extreme crossings lie on the same lattice edges
        from skimage.measure import marching_cubes

        anchor, _, _, _ = marching_cubes(volume, 0.0, step_size=step, spacing=(0.5, 1.0, 2.0))
        np.testing.assert_allclose(coarse.vertices.min(axis=0), anchor.min(axis=0), atol=1e-5)
        np.testing.assert_allclose(coarse.vertices.max(axis=0), anchor.max(axis=0), atol=1e-5)
    mask = np.ones(volume.shape, bool)
    mask[:, :, 12:] = False
    assert mtiso.extract(volume, 0.0, step_size=2, mask=mask).faces.tobytes() == mtiso.extract(
        volume[::2, ::2, ::2], 0.0, mask=mask[::2, ::2, ::2]).faces.tobytes()
    with pytest.raises(ValueError, match=r"^step_size must be a positive integer, got 1\.5$"):
        mtiso.extract(volume, 0.0, step_size=1.5)
    with pytest.raises(ValueError, match=r"^step_size 23 leaves fewer than 2 points along an "
                                         r"axis of the volume's shape \(23, 23, 23\)$"):
        mtiso.measure(volume, 0.0, step_size=23)


def test_extract_step_size_option(tmp_path):
    import json

    import trimesh
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    volume, _ = _ball(tmp_path)
    out, report = tmp_path / "coarse.ply", tmp_path / "coarse.json"
    result = CliRunner().invoke(cli, ["extract", str(tmp_path / "ball.npy"), "-l", "0", "-q",
                                      "--step-size", "2", "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    expected = mtiso.extract(volume, 0.0, close=True, step_size=2)
    np.testing.assert_array_equal(trimesh.load(out, process=False).faces, expected.faces)
    assert json.loads(report.read_text())["step_size"] == 2
