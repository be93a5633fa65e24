"""The error report: topology, measures, truth, components, normals, calibration cache."""

import json
import math
import warnings

import numpy as np
import pytest

import mtiso
from mtiso.analysis import build_report, calibration, format_report
from mtiso.analysis.mesh import edge_table, face_components
from mtiso.analysis.normals import gradient_normals
from mtiso.analysis.spheres import sphere_volume

REQUIRED_KEYS = {"input", "level", "level_method", "scheme", "aux", "mesh", "volume", "area",
                 "voxel_volume", "truth", "components", "normals", "quality", "timing",
                 "mtiso_version", "command_line"}
MESH_KEYS = {"vertices", "faces", "watertight", "boundary_edges", "nonmanifold_edges",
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
    meta = {"truth": {"volume": 4 / 3 * math.pi * radius ** 3, "area": 4 * math.pi * radius ** 2},
            "normal": lambda p: (p - centre) / np.linalg.norm(p - centre, axis=1, keepdims=True)}
    return mtiso.Volume(data=data, meta=meta, source=f"sphere r={radius}"), centre


def _unique_edge_reference(faces):
    """Edge multiplicities by sorting (the obvious, slow way)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return len(counts), int((counts == 1).sum()), int((counts > 2).sum())


@pytest.mark.parametrize("spec, euler", [("phantom:sphere:radius=6", 2),
                                         ("phantom:torus:major=6,minor=2.5", 0)])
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
    truth = volume.meta["truth"]
    assert report["truth"]["volume_rel_error"] == pytest.approx(surface.volume / truth["volume"] - 1)
    assert report["truth"]["area_rel_error"] == pytest.approx(surface.area / truth["area"] - 1)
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


def test_tiny_component_is_flagged_unreliable_and_big_one_not():
    n = 40
    axis = np.arange(n, dtype=np.float64)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    big = 10.0 - np.sqrt((x - 14.3) ** 2 + (y - 15.6) ** 2 + (z - 16.2) ** 2)
    tiny = 1.3 - np.sqrt((x - 32.4) ** 2 + (y - 31.7) ** 2 + (z - 30.5) ** 2)
    data = np.maximum(big, tiny).astype(np.float32)
    volume = mtiso.Volume(data=data, affine=np.diag([0.8, 0.8, 0.8, 1.0]), source="two blobs")
    surface = mtiso.extract(data, 0.0, scheme="6", affine=volume.affine)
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


def test_report_on_a_nibabel_file_uses_gradient_normals():
    from nibabel.testing import data_path

    from mtiso.cli.options import ExtractionOptions, run_extraction

    path = str(data_path / "anatomical.nii")
    result = run_extraction(path, ExtractionOptions())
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
    opened = run_extraction(path, ExtractionOptions(close=False))
    open_report = build_report(opened.volume, opened.surface, level=opened.level,
                               level_method=opened.level_method)
    assert open_report["normals"]["reference"] == "gradient"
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


def test_calibration_is_cached_in_memory_and_on_disk():
    calibration._memory.clear()
    first = calibration.calibration_table("5o", "linear")
    assert first["cached"] == "computed"
    assert calibration.calibration_table("5o", "linear")["cached"] == "memory"
    calibration._memory.clear()
    from_disk = calibration.calibration_table("5o", "linear")
    assert from_disk["cached"] == "disk"
    assert from_disk["volume_rms"] == first["volume_rms"]
    files = list(calibration.cache_dir().glob("calibration-*-5o-linear.json"))
    assert len(files) == 1
    # the table is the measured error of the spheres it claims to describe
    radius = first["radius"][4]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        errors = [mtiso.extract(sphere_volume(radius, offset=o)[0], 0.0, scheme="5o").volume
                  / (4 / 3 * math.pi * radius ** 3) - 1 for o in calibration.OFFSETS]
    assert first["volume_bias"][4] == pytest.approx(np.mean(errors), rel=1e-9)
    # beyond the table the error falls as 1 / r^2
    last = first["radius"][-1]
    far = calibration.estimate(first, 2 * last)
    assert far["volume_rms"] == pytest.approx(first["volume_rms"][-1] / 4)
