"""The error report: topology, measures, truth, components, normals, calibration cache."""

import dataclasses
import functools
import json
import math
import re

import numba
import numpy as np
import pytest

import mtiso
from mtiso.analysis import mesh
from mtiso.analysis import report as report_module
from mtiso.analysis.estimate import estimate_errors
from mtiso.analysis.report import build_report, format_report
from mtiso.analysis.mesh import (count_at_least, degrees_and_bin, edge_table, face_components,
                                 surface_statistics)
from mtiso.analysis.normals import gradient_normals
from mtiso.analysis.spheres import sphere_volume

REQUIRED_KEYS = {"input", "level", "level_method", "scheme", "aux", "mesh", "volume", "area",
                 "voxel_volume", "truth", "components", "normals", "quality", "timing",
                 "mtiso_version", "command_line"}
MESH_KEYS = {"vertices", "faces", "watertight", "manifold", "duplicate_vertices",
             "boundary_edges", "nonmanifold_edges", "misoriented_edges", "nonmanifold_vertices",
             "components", "euler_characteristic", "degenerate_faces"}


@pytest.fixture(autouse=True, scope="module")
def private_cache(tmp_path_factory):
    """Calibration tables go to a scratch folder, computed once for the module."""
    mp = pytest.MonkeyPatch()
    mp.setenv("MTISO_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def _sphere_scene(radius, offset):
    """A Volume of ``r - d`` about an off-lattice centre, with its analytic truth and normal."""
    data, centre = sphere_volume(radius, offset=offset)
    truth = mtiso.GroundTruth(
        level=0.0, volume=4 / 3 * math.pi * radius ** 3, area=4 * math.pi * radius ** 2,
        normal=lambda p: (p - centre) / np.linalg.norm(p - centre, axis=1, keepdims=True))
    return mtiso.Volume(data=data, truth=truth, source=f"sphere r={radius}"), centre


def _unique_edge_reference(faces):
    """Edge multiplicities by sorting (the obvious, slow way)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return len(counts), int((counts == 1).sum()), int((counts > 2).sum())


def _merged_topology_reference(vertices, faces):
    """The topology after merging vertices at equal positions, the slow way: positions
    made unique by sorting, edges counted by sorting, each vertex's fan walked."""
    _, merged = np.unique(vertices, axis=0, return_inverse=True)
    faces = merged.ravel()[faces]
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owner = np.tile(np.arange(len(faces)), 3)
    keep = half[:, 0] != half[:, 1]  # an edge joins two distinct positions
    half, owner = half[keep], owner[keep]
    edges, edge, count = np.unique(np.sort(half, axis=1), axis=0, return_inverse=True,
                                   return_counts=True)
    forward = np.bincount(edge.ravel(), half[:, 0] < half[:, 1], len(edges))
    misoriented = int(np.count_nonzero((count == 2) & (forward != 1)))
    pinched = 0
    for u in np.unique(faces):
        fan = set(np.flatnonzero((faces == u).any(axis=1)))
        seen, todo = set(), [min(fan)]
        while todo:  # faces around u joined across an edge (u, w)
            f = todo.pop()
            if f in seen:
                continue
            seen.add(f)
            ends = set(faces[f]) - {u}
            todo += [g for g in fan - seen if ends & (set(faces[g]) - {u})]
        pinched += seen != fan
    return {"edges": len(edges), "boundary_edges": int((count == 1).sum()),
            "nonmanifold_edges": int((count > 2).sum()) + misoriented,
            "misoriented_edges": misoriented, "nonmanifold_vertices": pinched,
            "used_vertices": len(np.unique(faces)), "merged_vertices": int(merged.max()) + 1}


TET_VERTICES = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
TET_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # outward


def _two_tets_at_a_vertex():
    """The second, mirrored through (0, 0, 1), meets the first only at that vertex."""
    mirrored = 2 * np.array([0, 0, 1.0]) - TET_VERTICES
    return np.vstack([TET_VERTICES, mirrored]), np.vstack([TET_FACES, TET_FACES[:, ::-1] + 4])


def _two_tets_along_an_edge():
    """The second, turned half a turn about the edge (1,0,0)-(0,1,0), shares that edge."""
    turned = np.column_stack([1 - TET_VERTICES[:, 1], 1 - TET_VERTICES[:, 0],
                              -TET_VERTICES[:, 2]])
    return np.vstack([TET_VERTICES, turned]), np.vstack([TET_FACES, TET_FACES + 4])


def _tet_with_duplicated_vertices():
    """Closed once merged: two faces use copies of the vertices at the same positions
    (-0.0 among them)."""
    copies = np.where(TET_VERTICES == 0, -0.0, TET_VERTICES)
    vertices = np.vstack([TET_VERTICES, copies])
    faces = TET_FACES.copy()
    faces[1] += 4
    faces[3, 0] += 4
    return vertices, faces


def _octahedron_with_a_zero_area_fan():
    """Index-closed, as extraction made it before crossings at level-valued points were
    merged: the top apex is two vertices at one position (faces around it split between
    them) and two zero-area faces join them, which, merged, put four faces on an edge."""
    vertices = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1],
                         [0, 0, 1], [0, 0, 1.0]])  # e0..e3, bottom, top twice (5, 6)
    top = [[5, 0, 1], [5, 1, 2], [6, 2, 3], [6, 3, 0]]
    bottom = [[4, 1, 0], [4, 2, 1], [4, 3, 2], [4, 0, 3]]
    degenerate = [[2, 6, 5], [0, 5, 6]]
    return vertices, np.array(top + bottom + degenerate)


HAND_MESHES = {  # name: (mesh, watertight, manifold, degenerate faces)
    "two tets at a vertex": (_two_tets_at_a_vertex(), True, False, 0),
    "two tets along an edge": (_two_tets_along_an_edge(), False, False, 0),
    "duplicated vertices": (_tet_with_duplicated_vertices(), True, True, 0),
    "zero-area fan": (_octahedron_with_a_zero_area_fan(), False, False, 2),
    "open": ((TET_VERTICES, TET_FACES[:3]), False, True, 0),
    "a flipped face": ((TET_VERTICES, np.vstack([TET_FACES[:3], TET_FACES[3, ::-1]])), False,
                       False, 0),
}


def _hand_report(vertices, faces):
    volume = mtiso.Volume(data=np.zeros((4, 4, 4)), source="hand-built")
    surface = mtiso.Surface(vertices=np.asarray(vertices, np.float64), faces=faces, level=0.0,
                            scheme="6", aux="linear")
    return build_report(volume, surface, level=0.0, level_method="given")


@pytest.mark.parametrize("name", list(HAND_MESHES))
def test_the_report_judges_the_mesh_after_merging_equal_positions(name):
    (vertices, faces), watertight, manifold, degenerate = HAND_MESHES[name]
    report = _hand_report(vertices, faces)
    mesh = report["mesh"]
    assert (mesh["watertight"], mesh["manifold"], mesh["degenerate_faces"]) == (
        watertight, manifold, degenerate)
    reference = _merged_topology_reference(vertices, faces)
    stats = surface_statistics(vertices, faces, reference=np.zeros((len(faces), 3)))
    assert {key: stats[key] for key in reference} == reference
    for key in ("boundary_edges", "nonmanifold_edges", "misoriented_edges",
                "nonmanifold_vertices"):
        assert mesh[key] == reference[key]
    assert mesh["duplicate_vertices"] == len(vertices) - reference["merged_vertices"]
    assert mesh["euler_characteristic"] == (reference["used_vertices"] - reference["edges"]
                                            + len(faces))
    assert mesh["components"] == 1
    text = format_report(report)
    assert ("NOT watertight" in text) != watertight and ("NOT manifold" in text) != manifold
    if name == "zero-area fan":  # closed by index: the old report called it watertight
        assert edge_table(faces, len(vertices))[1:3] == (0, 0)


def test_damage_names_what_a_step_broke():
    from mtiso.analysis import meshops
    from mtiso.analysis.mesh import mesh_topology

    tet = mesh_topology(TET_VERTICES, TET_FACES)
    assert meshops.damage(tet, tet) == []
    touching = mesh_topology(*_two_tets_at_a_vertex(), defects=True)
    assert meshops.damage(tet, touching) == ["1 more non-manifold vertices"]
    assert list(touching["defect_vertices"]) == [3, 7]  # the two at the shared position
    assert meshops.damage(tet, mesh_topology(TET_VERTICES, TET_FACES[:3])) == [
        "3 more boundary edges"]
    apart = mesh_topology(np.vstack([TET_VERTICES, TET_VERTICES + 5]),
                          np.vstack([TET_FACES, TET_FACES + 4]))
    assert meshops.damage(tet, apart) == ["1 components became 2"]
    assert meshops.damage(apart, tet, same_shape=False) == []  # as --largest does


@pytest.mark.parametrize("spec, euler", [  # off the lattice: no value equals the level
    ("phantom:sphere:radius=6,offset=0.31x0.17x0.23", 2),
    ("phantom:torus:major=6,minor=2.5,offset=0.31x0.17x0.23", 0)])
def test_report_on_phantoms_has_keys_and_analytic_truth(spec, euler):
    volume = mtiso.load(spec)
    surface = mtiso.extract(volume.data, 0.0, scheme="24", affine=volume.affine, close=True)
    argv = ["mtiso", "extract", spec, "--report", "r.json"]
    report = build_report(volume, surface, level=0.0, level_method="phantom",
                          timing={"extract": 0.5}, argv=argv)
    json.dumps(report)  # JSON-ready
    assert REQUIRED_KEYS <= set(report)
    assert MESH_KEYS <= set(report["mesh"])
    mesh = report["mesh"]
    assert mesh["watertight"] and mesh["boundary_edges"] == 0 and mesh["nonmanifold_edges"] == 0
    assert mesh["euler_characteristic"] == euler and mesh["components"] == 1
    assert mesh["faces"] == len(surface.faces)
    truth = volume.truth
    assert report["truth"]["volume_rel_error"] == pytest.approx(surface.volume / truth.volume - 1)
    assert report["truth"]["area_rel_error"] == pytest.approx(surface.area / truth.area - 1)
    assert abs(report["truth"]["volume_rel_error"]) < 0.05
    voxels = np.count_nonzero(volume.data >= 0.0) * np.prod(volume.spacing)
    assert report["voxel_volume"] == pytest.approx(voxels)
    assert report["input"]["format"] == "phantom" and report["input"]["shape"] == list(volume.shape)
    assert report["normals"]["reference"] == "analytic"
    assert 0 < report["normals"]["accuracy"]["mean_deg"] < report["normals"]["accuracy"]["p95_deg"]
    assert report["normals"]["accuracy"]["p95_deg"] < 15
    assert 0 <= report["quality"]["share_under_10deg"] <= 1
    assert report["command_line"] == "mtiso extract " + spec + " --report r.json"
    assert report["timing"]["extract"] == 0.5 and report["timing"]["report"] > 0
    assert report["mtiso_version"] == mtiso.__version__
    text = format_report(report)
    assert "truth" in text and "watertight" in text


def test_the_quick_start_report_says_what_a_merging_reader_sees(tmp_path):
    """On a lattice-centred sphere, points lie exactly at the level: were their crossings
    separate vertices, the zero-area faces between them (index-closed) would be
    non-manifold once an STL reader merges them. The report says what the reader sees,
    and since such crossings are one vertex, that is a closed, clean mesh."""
    trimesh = pytest.importorskip("trimesh")
    volume = mtiso.load("phantom:sphere:radius=10")
    surface = mtiso.extract(volume.data, 0.0, affine=volume.affine, close=True)
    mesh = build_report(volume, surface, level=0.0, level_method="phantom")["mesh"]
    path = tmp_path / "sphere.stl"
    trimesh.Trimesh(surface.vertices, surface.faces, process=False).export(path)
    read = trimesh.load(path)  # merges vertices by position, as every STL reader does
    assert mesh["watertight"] == read.is_watertight
    assert mesh["watertight"] and mesh["manifold"] and mesh["degenerate_faces"] == 0
    edges = np.sort(read.edges, axis=1)
    _, count = np.unique(edges[edges[:, 0] != edges[:, 1]], axis=0, return_counts=True)
    assert mesh["boundary_edges"] == np.count_nonzero(count == 1)
    assert mesh["nonmanifold_edges"] - mesh["misoriented_edges"] == np.count_nonzero(count > 2)


def test_tiny_component_is_flagged_unreliable_and_big_one_not():
    n = 40
    axis = np.arange(n, dtype=np.float64)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    big = 10.0 - np.sqrt((x - 14.3) ** 2 + (y - 15.6) ** 2 + (z - 16.2) ** 2)
    tiny = 1.3 - np.sqrt((x - 32.4) ** 2 + (y - 31.7) ** 2 + (z - 30.5) ** 2)
    data = np.maximum(big, tiny)  # float64: the estimate's one build in the suite
    volume = mtiso.Volume(data=data, affine=np.diag([0.8, 0.8, 0.8, 1.0]), source="two blobs")
    surface = mtiso.extract(data, 0.0, scheme="6", affine=volume.affine)
    estimate_errors(data, surface)  # compiled, if this run has not yet: reports then use it
    report = build_report(volume, surface, level=0.0, level_method="given")
    comps = report["components"]
    assert comps["count"] == 2 and comps["rest"] == 0 and report["mesh"]["components"] == 2
    first, second = comps["listed"]
    assert first["volume"] > second["volume"] > 0
    assert first["volume"] + second["volume"] == pytest.approx(report["volume"], rel=1e-9)
    assert first["equivalent_radius_voxels"] == pytest.approx(10.0, rel=0.02)
    assert second["equivalent_radius_voxels"] == pytest.approx(1.3, rel=0.3)
    assert not first["unreliable"] and second["unreliable"]
    # the estimate is of the right size: the tiny sphere's actual error is tens of percent
    actual = second["volume"] / (4 / 3 * math.pi * (1.3 * 0.8) ** 3) - 1
    assert actual < -0.1 and second["estimated_volume_rel_error"] < -0.1
    assert abs(first["estimated_volume_rel_error"]) < 0.02
    assert "unreliable" in format_report(report)
    # the big one's figure is the data estimate's, within 25 % of its true error; the tiny
    # one, below the sampling, takes the calibration's, and the data estimate says so
    assert (first["estimate_source"], second["estimate_source"]) == ("data", "calibration")
    assert not second["data_trustworthy"]
    true_error = first["volume"] / (4 / 3 * math.pi * (10.0 * 0.8) ** 3) - 1
    assert first["estimated_volume_rel_error"] == first["data_volume_rel_error"]
    assert abs(first["data_volume_rel_error"] - true_error) <= 0.25 * abs(true_error)
    assert second["estimated_volume_rel_error"] == second["calibration_volume_rel_error"]
    assert report["estimate"]["computed"] and report["estimate"]["points"] == 6 * len(
        surface.faces)
    assert re.search(r"^estimate +from the data: volume [-+]", format_report(report), re.M)


def test_normals_on_data_are_measured_as_on_the_phantom():
    """On data the normals' reference is the reconstruction the estimate uses: a sphere
    sampled on a rotated, anisotropic lattice, given as plain data, measures its normals
    as it does against its analytic normals (a slip in the world transform of the
    gradient would tilt the reference by degrees)."""
    from mtiso.analysis.estimate import reconstruction_normals
    from mtiso.volume import GroundTruth

    q, _ = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))
    affine = np.eye(4)
    affine[:3, :3] = q * np.sign(np.linalg.det(q)) @ np.diag([0.6, 1.0, 1.5])
    affine[:3, 3] = (-20.0, 3.0, 7.0)
    index = np.indices((40, 40, 40)).reshape(3, -1).T.astype(float)
    centre = affine[:3, :3] @ np.full(3, 19.3) + affine[:3, 3]
    world = index @ affine[:3, :3].T + affine[:3, 3]
    data = (11.0 - np.linalg.norm(world - centre, axis=1)).reshape(40, 40, 40)
    truth = GroundTruth(level=0.0, normal=lambda p: (p - centre) / np.linalg.norm(
        p - centre, axis=1, keepdims=True))
    phantom = mtiso.Volume(data=data, affine=affine, source="tilted sphere", truth=truth)
    surface = mtiso.extract(phantom, 0.0, scheme="24", aux="cubic")
    estimate_errors(data, surface)  # compiled, if this run has not yet
    reconstruction_normals(data, surface, surface.vertices[:1])
    analytic = build_report(phantom, surface, level=0.0, level_method="given")["normals"]
    plain = dataclasses.replace(phantom, truth=None)
    measured = build_report(plain, surface, level=0.0, level_method="given")["normals"]
    assert (analytic["reference"], measured["reference"]) == ("analytic", "reconstruction")
    assert measured["accuracy"]["mean_deg"] == pytest.approx(
        analytic["accuracy"]["mean_deg"], rel=0.03)
    normals = reconstruction_normals(data, surface, surface.vertices)
    assert np.degrees(np.arccos(np.clip((normals * truth.normal(surface.vertices)).sum(1),
                                        -1, 1))).max() < 0.5


def test_report_on_a_nibabel_file_uses_gradient_normals():
    from nibabel.testing import data_path

    from mtiso import pipeline

    path = str(data_path / "anatomical.nii")
    result = pipeline.run(path, pipeline.Options())
    report = build_report(result.volume, result.surface, level=result.level,
                          level_method=result.level_method, timing=result.timing, argv=["x"])
    json.dumps(report)
    assert report["input"]["format"] == "nifti" and report["input"]["shape"] == [33, 41, 25]
    assert report["level_method"] == "otsu" and report["truth"] is None
    assert report["volume"] == pytest.approx(result.surface.volume)
    assert report["area"] == pytest.approx(result.surface.area)
    assert report["mesh"]["watertight"]  # closed at the border by default
    assert report["volume"] == pytest.approx(report["voxel_volume"], rel=0.2)
    # without the closing faces (whose direction the data does not define), the faces
    # agree with minus the gradient of this noisy scan: a sign slip would give ~140 degrees
    opened = pipeline.run(path, pipeline.Options(close=False))
    open_report = build_report(opened.volume, opened.surface, level=opened.level,
                               level_method=opened.level_method)
    assert open_report["normals"]["reference"] in ("gradient", "reconstruction")
    assert open_report["normals"]["accuracy"]["mean_deg"] < 50
    assert open_report["mesh"]["boundary_edges"] > 0 and not open_report["mesh"]["watertight"]
    sizes = [c["volume"] for c in report["components"]["listed"]]
    assert sizes == sorted(sizes, key=abs, reverse=True)
    assert report["components"]["count"] == report["mesh"]["components"]


def test_normal_accuracy_cubic_48_beats_6_on_off_lattice_sphere():
    offset = np.random.default_rng(7).random(3)
    volume, _ = _sphere_scene(10.0, offset)
    angle = {}
    for scheme in ("6", "48"):
        for aux in ("linear", "cubic"):
            surface = mtiso.extract(volume.data, 0.0, scheme=scheme, aux=aux)
            report = build_report(volume, surface, level=0.0, level_method="given")
            angle[scheme, aux] = report["normals"]["accuracy"]["mean_deg"]
            smoothness = report["normals"]["smoothness"]["mean_deg"]
            angle[scheme, aux, "smooth"] = smoothness
    assert angle["6", "cubic"] >= 1.5 * angle["48", "cubic"]
    # the finding: with linear aux, 48 is not more accurate than 6 (only smoother)
    assert angle["48", "linear"] >= 0.9 * angle["6", "linear"]
    assert angle["48", "linear", "smooth"] < angle["6", "linear", "smooth"]


def test_edge_table_and_components_match_sorting_reference():
    data, _ = sphere_volume(4.0, offset=(0.3, 0.1, 0.6))
    # cut the sphere open at the border (no closing) and add a second, separate piece
    opened = np.concatenate([data, np.full((2,) + data.shape[1:], -5, np.float32), data[:8]], 0)
    surface = mtiso.extract(opened, 0.0, scheme="12")
    n_edges, boundary, nonmanifold, pairs = edge_table(surface.faces, len(surface.vertices))
    assert (n_edges, boundary, nonmanifold) == _unique_edge_reference(surface.faces)
    assert boundary > 0 and len(pairs) == n_edges - boundary - nonmanifold
    # each pair's two faces really share two vertices
    shared = [len(set(surface.faces[a]) & set(surface.faces[b])) for a, b in pairs[:200]]
    assert set(shared) == {2}
    labels, count = face_components(surface.faces, len(surface.vertices))
    assert count == 2
    for label in range(count):  # no vertex is used by two components
        inside = np.unique(surface.faces[labels == label])
        outside = np.unique(surface.faces[labels != label])
        assert len(np.intersect1d(inside, outside)) == 0


def test_gradient_normals_of_a_linear_field_under_a_flipping_affine():
    affine = np.array([[0.0, -1.5, 0.0, 3.0], [0.7, 0.0, 0.0, -2.0], [0.0, 0.0, -2.0, 1.0],
                       [0, 0, 0, 1.0]])
    direction = np.array([0.3, -0.5, 0.8])  # the field decreases along it in world space
    idx = np.stack(np.meshgrid(*[np.arange(8.0)] * 3, indexing="ij"), axis=-1)
    world = idx @ affine[:3, :3].T + affine[:3, 3]
    data = -(world @ direction)
    points = np.random.default_rng(1).random((50, 3)) * 7 @ affine[:3, :3].T + affine[:3, 3]
    normals = gradient_normals(data, affine, points)
    np.testing.assert_allclose(normals, np.tile(direction / np.linalg.norm(direction), (50, 1)),
                               atol=1e-12)


def _test_mesh():
    """An extracted mesh with boundary edges and two components, plus a zero-area face
    and a face glued onto an edge (three faces on it: non-manifold)."""
    data, _ = sphere_volume(4.0, offset=(0.3, 0.1, 0.6))
    opened = np.concatenate([data, np.full((2,) + data.shape[1:], -5, np.float32), data[:8]], 0)
    surface = mtiso.extract(opened, 0.0, scheme="12")
    vertices, faces = surface.vertices, surface.faces
    a, b, c = faces[0]
    extra = np.array([[a, b, b], [b, a, len(vertices)]])
    vertices = np.vstack([vertices, vertices[c] + [0.1, 0.2, 0.3]])
    return np.ascontiguousarray(vertices), np.vstack([faces, extra]), opened


def _angle_stats(angles, weights, quantiles):
    """Weighted mean and upper-edge quantiles of 0.01-degree bins, the slow way."""
    keep = weights > 0
    angles, weights = angles[keep], weights[keep]
    bins = np.minimum((angles / 0.01).astype(np.int64), 18000)
    cumulative = np.cumsum(np.bincount(bins, weights, minlength=18001))
    total = weights.sum()
    return (np.sum(weights * angles) / total,
            [(np.searchsorted(cumulative, q * total) + 1) * 0.01 for q in quantiles])


KERNELS, NUMPY = -1, 10 ** 9  # mesh.SMALL_MESH: every mesh takes the kernels; numpy


@pytest.mark.parametrize("small_mesh", [KERNELS, NUMPY])
@pytest.mark.parametrize("piece_min", [None, 100])  # one piece; 16 of them
def test_surface_statistics_match_a_slow_numpy_reference(piece_min, small_mesh, monkeypatch):
    monkeypatch.setattr(mesh, "SMALL_MESH", small_mesh)
    if piece_min:
        monkeypatch.setattr(mesh, "PIECE_MIN", piece_min)
    vertices, faces, data = _test_mesh()
    stats = surface_statistics(vertices, faces, data=data, affine=np.eye(4),
                               degenerate_area=1e-12)
    # topology: edge multiplicities by sorting, components by repeated relabelling
    reference = _merged_topology_reference(vertices, faces)
    assert {key: stats[key] for key in reference} == reference
    assert reference["nonmanifold_edges"] == 1 and reference["boundary_edges"] > 0
    label = np.arange(len(vertices))
    while True:  # each vertex takes the smallest label of its faces, until nothing moves
        face_label = label[faces].min(axis=1)
        new = label.copy()
        np.minimum.at(new, faces.ravel(), np.repeat(face_label, 3))
        if np.array_equal(new, label):
            break
        label = new
    roots, first_face, face_component = np.unique(face_label, return_index=True,
                                                  return_inverse=True)
    order = np.argsort(first_face)  # components numbered in order of their first face
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    face_component = rank[face_component]
    assert stats["components"] == len(roots) == 2
    # measures
    p, q, r = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(q - p, r - p)
    areas = 0.5 * np.linalg.norm(cross, axis=1)
    assert stats["area"] == pytest.approx(areas.sum(), rel=1e-12)
    assert stats["degenerate_faces"] == 1
    np.testing.assert_array_equal(stats["component_faces"],
                                  np.bincount(face_component))
    origin = vertices[faces[first_face[order], 0]][face_component]
    cone = np.einsum("ij,ij->i", p - origin, cross) / 6.0
    np.testing.assert_allclose(stats["component_volume"], np.bincount(face_component, cone),
                               rtol=1e-12)
    np.testing.assert_allclose(stats["component_area"], np.bincount(face_component, areas),
                               rtol=1e-12)
    # angles: accuracy against minus the gradient at the centroid, smoothness over the
    # two faces of each 2-face edge, smallest angle of each face
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = np.where(areas[:, None] > 0, cross / (2 * areas[:, None]), 0.0)
    reference = gradient_normals(data, np.eye(4), (p + q + r) / 3.0)

    def dot(u, v):  # in the kernels' order: near 0 degrees an ulp of the cosine matters
        return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1] + u[:, 2] * v[:, 2]

    accuracy = np.degrees(np.arccos(np.clip(dot(normals, reference), -1, 1)))
    weight = np.where(np.einsum("ij,ij->i", reference, reference) > 0.25, areas, 0.0)
    mean, (p95,) = _angle_stats(accuracy, weight, (0.95,))
    assert stats["accuracy"][0] == pytest.approx(mean, rel=1e-12)
    assert stats["accuracy"][1] == [pytest.approx(p95)]
    half = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    owner = np.tile(np.arange(len(faces)), 3)
    _, edge, multiplicity = np.unique(half, axis=0, return_inverse=True, return_counts=True)
    edge = edge.ravel()
    shared = np.flatnonzero(multiplicity[edge] == 2)
    shared = shared[np.argsort(edge[shared], kind="stable")].reshape(-1, 2)
    a, b = owner[shared[:, 0]], owner[shared[:, 1]]
    smooth = np.degrees(np.arccos(np.clip(dot(normals[a], normals[b]), -1, 1)))
    mean, (p95,) = _angle_stats(smooth, np.minimum(areas[a], areas[b]), (0.95,))
    assert stats["smoothness"][0] == pytest.approx(mean, rel=1e-12)
    assert stats["smoothness"][1] == [pytest.approx(p95)]
    sides = np.sort(np.stack([np.linalg.norm(r - q, axis=1), np.linalg.norm(r - p, axis=1),
                              np.linalg.norm(q - p, axis=1)], axis=1), axis=1)
    short, mid, long_ = sides.T
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = (mid ** 2 + long_ ** 2 - short ** 2) / (2 * mid * long_)
    smallest = np.where(mid * long_ > 0, np.degrees(np.arccos(np.clip(cosine, -1, 1))), 0.0)
    _, quantiles = _angle_stats(smallest, np.ones(len(faces)), (0.05, 0.5, 0.95))
    share, values = stats["quality"]
    assert values == [pytest.approx(v) for v in quantiles]
    assert share == np.count_nonzero(smallest < 10.0) / len(faces)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_surface_statistics_do_not_depend_on_the_thread_count(monkeypatch):
    monkeypatch.setattr(mesh, "SMALL_MESH", KERNELS)
    monkeypatch.setattr(mesh, "PIECE_MIN", 100)  # 16 pieces of this small mesh
    vertices, faces, data = _test_mesh()
    assert len(mesh.piece_bounds(len(faces))) == mesh.PIECES
    results = []
    before = numba.get_num_threads()
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            results.append(surface_statistics(vertices, faces, data=data, affine=np.eye(4)))
    finally:
        numba.set_num_threads(before)
    _assert_same_statistics(*results)


def _assert_same_statistics(one, two):
    assert one.keys() == two.keys()
    for key in one:
        if isinstance(one[key], np.ndarray):
            np.testing.assert_array_equal(one[key], two[key])
        else:
            assert one[key] == two[key], key  # the same bits, not just close


@functools.cache  # each case runs for two piece sizes
def _damaged_extracted_mesh():
    vertices, faces, data = _test_mesh()
    data[3, 4, 5] = np.nan  # a few faces without a gradient
    return vertices, faces, {"data": data, "affine": np.eye(4), "degenerate_area": 1e-12}


@functools.cache
def _sphere_with_analytic_normals():
    scene, centre = _sphere_scene(6.0, (0.31, 0.17, 0.42))
    surface = mtiso.extract(scene.data, 0.0, scheme="24")
    reference = scene.truth.normal(mesh.face_centroids(surface.vertices, surface.faces))
    return surface.vertices, surface.faces, {"reference": reference}


def _numpy_and_kernel_cases():
    """name: (vertices, faces, keyword arguments) of surface_statistics, or a function
    that makes them (the extracted meshes: extracting while pytest collects would compile
    kernels in every test process before tests/conftest.py's warm-up). Every hand-built
    mesh, under a random volume and a skewed affine (gradient normals) and with zero
    reference normals; the damaged extracted mesh; an off-lattice sphere with its
    analytic normals; a mesh without faces."""
    rng = np.random.default_rng(11)
    skewed = np.array([[0.9, 0.2, 0, -1.5], [0, 1.1, -0.3, 0.5], [0.1, 0, -1.2, 2.0],
                       [0, 0, 0, 1]])
    cases = {}
    for name, ((vertices, faces), *_) in HAND_MESHES.items():
        data = rng.integers(-50, 50, size=(5, 4, 6)).astype(np.int16)
        cases[f"{name}, gradient"] = (vertices, faces, {"data": data, "affine": skewed})
        cases[f"{name}, zero reference"] = (vertices, faces,
                                            {"reference": np.zeros((len(faces), 3))})
    cases["damaged extracted mesh"] = _damaged_extracted_mesh
    cases["sphere, analytic normals"] = _sphere_with_analytic_normals
    cases["no faces"] = (TET_VERTICES, np.empty((0, 3), np.int64),
                         {"data": np.zeros((3, 3, 3)), "affine": np.eye(4)})
    return cases


NUMPY_AND_KERNEL_CASES = _numpy_and_kernel_cases()


@pytest.mark.parametrize("piece_min", [None, 7])  # one piece; several
@pytest.mark.parametrize("case", list(NUMPY_AND_KERNEL_CASES))
def test_small_meshes_in_numpy_give_the_kernels_results(case, piece_min, monkeypatch):
    case = NUMPY_AND_KERNEL_CASES[case]
    vertices, faces, options = case() if callable(case) else case
    if piece_min:
        monkeypatch.setattr(mesh, "PIECE_MIN", piece_min)
    results = []
    for small_mesh in (KERNELS, NUMPY):
        monkeypatch.setattr(mesh, "SMALL_MESH", small_mesh)
        results.append(surface_statistics(vertices, faces, **options))
    _assert_same_statistics(*results)


def test_the_quick_start_mesh_calls_no_kernel(monkeypatch):
    """Nothing for numba to compile in the mesh statistics of the README's quick start's
    report (a first run skips the a-posteriori estimate's kernels rather than compile
    them: test_interpreted's cold quick start)."""
    def kernel(*args):
        raise AssertionError("a kernel was called")

    volume = mtiso.load("phantom:sphere:radius=10")
    surface = mtiso.extract(volume, 0.0)
    for name in ("_merge_positions", "_vertex_fans", "_merged_components", "_measure_faces",
                 "_measure_fans", "_sort_edges", "_match_buckets"):
        monkeypatch.setattr(mesh, name, kernel)
    monkeypatch.setattr(report_module, "ESTIMATE_FACES", 0)
    report = build_report(volume, surface, level=0.0, level_method="phantom")
    assert report["mesh"]["watertight"] and report["normals"]["reference"] == "analytic"


def test_angle_bins_are_those_of_the_library_arccos():
    @numba.njit
    def library(cosines):  # the C library's acos, as the report used to call it
        out = np.empty(len(cosines))
        for i in range(len(cosines)):
            out[i] = np.degrees(np.arccos(min(1.0, max(-1.0, cosines[i]))))
        return out

    @numba.njit
    def fast(cosines):
        angles, bins = np.empty(len(cosines)), np.empty(len(cosines), np.int64)
        for i in range(len(cosines)):
            angles[i], bins[i] = degrees_and_bin(cosines[i])
        return angles, bins

    rng = np.random.default_rng(3)
    edges = np.cos(np.radians(np.arange(0, 18001) * 0.01))  # cosines of the bin edges ...
    near = [edges + k * np.spacing(edges) for k in range(-3, 4)]  # ... and a few ulps off
    cosines = np.concatenate([rng.uniform(-1, 1, 100_000), 1 - rng.uniform(0, 1e-4, 100_000),
                              -1 + rng.uniform(0, 1e-4, 10_000), [-1.5, -1, 0, 0.5, 1, 1.5],
                              *near])
    expected = library(cosines)
    angles, bins = fast(cosines)
    np.testing.assert_array_equal(bins, np.minimum((expected / 0.01).astype(np.int64), 18000))
    np.testing.assert_allclose(angles, expected, rtol=1e-15, atol=1e-13)
    # the plain numpy one of small meshes: the kernel's bits
    from mtiso.analysis import smallmesh

    numpy_angles, numpy_bins = smallmesh.degrees_and_bin(np.clip(cosines, -1, 1))
    np.testing.assert_array_equal(numpy_bins, bins)
    np.testing.assert_array_equal(numpy_angles, angles)


def test_count_at_least_is_numpys_count_without_the_mask(monkeypatch):
    monkeypatch.setattr(mesh, "PIECE_MIN", 1000)  # 16 pieces
    rng = np.random.default_rng(5)
    data = rng.normal(size=(20, 30, 40)).astype(np.float32)
    data[rng.random(data.shape) < 0.1] = np.nan  # NaN is not >= anything
    level = 0.1  # not a float32: compared in float64, as extract decides inside
    expected = np.count_nonzero(data.astype(np.float64) >= level)
    for array in (data, np.asfortranarray(data), data[:, ::2, 1:]):
        assert count_at_least(array, level) == np.count_nonzero(
            array.astype(np.float64) >= level)
    assert count_at_least(data, level) == expected
    ints = rng.integers(-1000, 1000, size=(9, 8, 7)).astype(np.int16)
    assert count_at_least(ints, -300.5) == np.count_nonzero(ints >= -300.5)
