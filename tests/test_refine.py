"""Refined vertices (``extract(..., refine=True)``, mtiso.refine): on their edges, at the
tricubic reconstruction's crossing, the mesh otherwise unchanged, and closer to the truth."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from mtiso.analysis.mesh import mesh_topology
from mtiso.cli.main import cli
from mtiso.refine import edge_endpoints, interpolate, refined_positions
from naive import catmull_rom, doubled_grid

SCHEMES = list(mtiso.SCHEMES)


def test_the_reconstruction_is_the_cubic_aux_values_at_auxiliary_points():
    volume = np.random.default_rng(3).standard_normal((5, 6, 7))
    grid = doubled_grid(volume, "cubic")
    points = np.indices(grid.shape).reshape(3, -1).T / 2.0
    np.testing.assert_allclose(interpolate(volume, points), grid.ravel(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dtype, order", [(np.float64, "C"), (np.int16, "F"), (np.uint8, "C")])
def test_the_reconstruction_between_samples_against_its_definition(dtype, order):
    rng = np.random.default_rng(4)
    volume = np.asarray(rng.integers(0, 200, (4, 5, 6)), dtype=dtype, order=order)
    points = rng.uniform(0, 1, (200, 3)) * (np.array(volume.shape) - 1)
    np.testing.assert_allclose(interpolate(volume, points), catmull_rom(volume, points),
                               rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("radius", [3.0, 10.0])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_refined_spheres_are_closer_and_keep_their_mesh(radius, scheme):
    sphere = mtiso.load(f"phantom:sphere:radius={radius}")
    true = 4.0 / 3.0 * math.pi * radius ** 3
    plain = mtiso.extract(sphere, 0.0, scheme=scheme, aux="cubic")
    refined = mtiso.extract(sphere, 0.0, scheme=scheme, aux="cubic", refine=True)
    assert refined.refined and not plain.refined
    assert np.array_equal(refined.faces, plain.faces)
    assert abs(refined.volume / true - 1) < abs(plain.volume / true - 1)
    topology = mesh_topology(refined.vertices, refined.faces)
    assert topology["boundary_edges"] == topology["nonmanifold_edges"] == 0
    again = mtiso.extract(sphere, 0.0, scheme=scheme, aux="cubic", refine=True)
    assert again.vertices.tobytes() == refined.vertices.tobytes()


@pytest.mark.parametrize("scheme", ["6", "24", "48"])
def test_refined_vertices_stay_on_their_edges_at_the_crossing(scheme):
    # the edges along 1, 2 and 3 axes, from lattice and auxiliary points, in the first and
    # last cells (the linear rule) and inside: the root of the 64-tap reconstruction
    field = np.random.default_rng(5).standard_normal((7, 8, 9)).cumsum(axis=0)
    block = mtiso.extract_block(field, 0.3, (0, 0, 0), (6, 7, 8), scheme=scheme, aux="cubic")
    rows, moved = refined_positions(field, 0.3, block.edge_ids, scheme, block.vertices)
    assert len(rows) > 0.9 * np.count_nonzero(block.edge_ids >= 0)
    a, b = edge_endpoints(block.edge_ids[rows], scheme, field.shape)
    t = np.einsum("ij,ij->i", moved - a, b - a) / np.einsum("ij,ij->i", b - a, b - a)
    assert np.all((t >= 0) & (t <= 1))
    np.testing.assert_allclose(moved, a + t[:, None] * (b - a), atol=1e-12)  # on the segment
    assert np.abs(interpolate(field, moved) - 0.3).max() < 1e-11 * np.abs(field).max()


def test_the_command_refines_and_says_so(tmp_path):
    result = CliRunner().invoke(cli, ["extract", "phantom:sphere:radius=6", "-s", "48",
                                      "--aux", "cubic", "--refine", "-o", str(tmp_path / "s.ply"),
                                      "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["refined"] is True
    assert "scheme 48, aux cubic, refined" in result.stderr
    labels = CliRunner().invoke(cli, ["extract", "phantom:sphere:radius=6", "--labels", "all",
                                      "--refine", "-o", str(tmp_path / "{label}.ply")])
    assert labels.exit_code == 2 and "'--refine' does not apply with --labels" in labels.stderr


def test_nan_and_infinities_leave_their_vertices_where_they_were():
    rng = np.random.default_rng(8)
    volume = rng.standard_normal((6, 7, 8))
    volume[2, 3, 4], volume[4, 1, 5] = np.nan, np.inf
    for scheme in ("6", "48"):
        plain = mtiso.extract(volume, 0.2, scheme=scheme, aux="cubic", close=True)
        refined = mtiso.extract(volume, 0.2, scheme=scheme, aux="cubic", close=True, refine=True)
        assert np.array_equal(refined.faces, plain.faces)
        assert np.isfinite(refined.vertices).all()
        assert 0 < np.count_nonzero((refined.vertices != plain.vertices).any(axis=1)) \
            < len(plain.vertices)  # those near NaN and inf stay, the others move


def _face_normals(vertices, faces):
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.cross(b - a, c - a)


def test_the_intersection_check_finds_what_a_brute_force_finds():
    # two overlapping spheres as one mesh cross along a curve; each alone does not
    from mtiso.analysis.intersections import _crossing, self_intersections
    from mtiso.analysis.spheres import sphere_volume

    data, _ = sphere_volume(1.6, offset=(0.3, 0.1, 0.7))
    one = mtiso.extract(data.astype(np.float64), 0.0, scheme="6")
    vertices = np.vstack([one.vertices, one.vertices + [0.7, 0.4, 0.2]])
    faces = np.vstack([one.faces, one.faces + len(one.vertices)])
    pairs = np.array([(f, g) for f in range(len(faces)) for g in range(f + 1, len(faces))])
    corners = vertices[faces]
    brute = pairs[_crossing(corners[pairs[:, 0]], corners[pairs[:, 1]])]
    found = self_intersections(vertices, faces)
    assert len(found) > 20 and np.array_equal(found, brute)
    assert np.all((found[:, 0] < len(one.faces)) & (found[:, 1] >= len(one.faces)))
    assert len(self_intersections(one.vertices, one.faces)) == 0
    for bad_vertices, bad_faces, message in (
            (one.vertices[:, :2], one.faces, "vertices must be finite numbers of shape"),
            (np.full((3, 3), np.nan), [[0, 1, 2]], "vertices must be finite numbers"),
            (one.vertices, one.faces + len(one.vertices), "faces must be integers of shape"),
            (one.vertices, one.faces.astype(float), "faces must be integers of shape")):
        with pytest.raises(ValueError, match=message):
            self_intersections(bad_vertices, bad_faces)


@pytest.mark.parametrize("values", ["real", "int"])
def test_refined_study_spheres_stay_closed_outward_unfolded_and_deterministic(values):
    # the study's scenes, at and off the lattice, r = 3 to 6 (integer values: one): no face
    # flips against its unrefined self, none pierces another, the same bytes on every run
    from mtiso.analysis.intersections import self_intersections
    from mtiso.analysis.spheres import sphere_volume

    scenes = ((3.0, (0.0, 0.0, 0.0)), (4.5, (0.31, 0.72, 0.05)), (6.0, (0.5, 0.5, 0.5)))
    for radius, offset in scenes if values == "real" else scenes[1:2]:
        data = sphere_volume(radius, offset=offset, values=values)[0].astype(np.float64)
        for scheme in SCHEMES:
            plain = mtiso.extract(data, 0.0, scheme=scheme, aux="cubic")
            refined = mtiso.extract(data, 0.0, scheme=scheme, aux="cubic", refine=True)
            case = (radius, scheme)
            topology = mesh_topology(refined.vertices, refined.faces)
            assert topology == mesh_topology(plain.vertices, plain.faces), case
            assert topology["boundary_edges"] == 0, case
            if values == "real":  # integer values have ties: vertices at points, shared
                assert topology["nonmanifold_edges"] == 0, case
            assert refined.volume > 0, case
            turned = np.einsum("ij,ij->i", _face_normals(refined.vertices, refined.faces),
                               _face_normals(plain.vertices, plain.faces))
            assert np.all(turned > 0), case
            assert len(self_intersections(refined.vertices, refined.faces)) == 0, case
            again = mtiso.extract(data, 0.0, scheme=scheme, aux="cubic", refine=True)
            assert again.vertices.tobytes() == refined.vertices.tobytes(), case
