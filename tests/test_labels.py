"""Label maps (issue 14): one surface per label, the regions partitioning the box and
adjacent labels sharing their interface exactly.

References come from tests/naive.py, per tet and per label, from the rule in
docs/SCHEMES.md ("Label maps") alone: the aux-point votes, each label's region volume
from tets, and its triangles as exact positions.
"""

import itertools
import os
import warnings
from collections import Counter

import numpy as np
import pytest

import mtiso
from mtiso import SCHEMES
from naive import label_triangles, label_volumes, mesh_edges_ok

SCHEME_NAMES = list(SCHEMES)
CORNER_SCHEMES = [name for name, s in SCHEMES.items() if s.corners_only]
SEEDS = range(2)  # random maps per scheme: the CI budget (10 min) is tight


def voronoi_map(seed, max_side=12, dtype=np.int16):
    """A random label map: 3 to 6 labels (0 among them) on nearest-seed cells, each axis
    5 to ``max_side`` long, with a sprinkle of single voxels of random labels so that
    cells with 3 and 4 labels are common."""
    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(5, max_side + 1, size=3))
    n_labels = int(rng.integers(3, 7))
    seeds = rng.uniform(0, shape, size=(n_labels, 3))
    points = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1)
    nearest = np.argmin(((points[..., None, :] - seeds) ** 2).sum(axis=-1), axis=-1)
    values = rng.permutation(np.arange(n_labels) * 3)  # labels 0, 3, 6, ...: not 0..k-1
    labels = values[nearest]
    sprinkle = rng.random(shape) < 0.05
    labels[sprinkle] = rng.choice(values, size=int(sprinkle.sum()))
    return labels.astype(dtype)


def triangles_by_position(surface, scale=24):
    """The surface's triangles as a multiset of position triples (``scale`` times the
    index coordinates rounded to ints; the identity affine), each rotated to start at its
    smallest corner (so that equal oriented triangles compare equal)."""
    scaled = surface.vertices * scale
    positions = np.rint(scaled).astype(np.int64)
    assert np.abs(positions - scaled).max() < 1e-9, "a vertex off the 1/24 lattice"
    keys = [tuple(p) for p in positions.tolist()]
    return Counter(_rotated(tuple(keys[v] for v in face)) for face in surface.faces.tolist())


def _rotated(triangle):
    first = triangle.index(min(triangle))
    return triangle[first:] + triangle[:first]


def _reversed(triangle):
    return _rotated((triangle[0], triangle[2], triangle[1]))


@pytest.mark.parametrize("scheme", SCHEME_NAMES)
def test_triangles_are_the_reference_ones(scheme):
    """Every label's triangles are those of the per-tet, per-label reference, exactly."""
    labels = voronoi_map(10, max_side=7)
    reference = label_triangles(labels, scheme)
    surfaces = mtiso.extract_labels(labels, list(np.unique(labels)), scheme=scheme)
    assert set(reference) == set(surfaces)
    for label, surface in surfaces.items():
        expected = Counter(_rotated(t) for t in reference[label])
        assert triangles_by_position(surface) == expected, f"label {label}"


@pytest.mark.parametrize("scheme, seed", list(itertools.product(SCHEME_NAMES, SEEDS)))
def test_regions_partition_the_box_and_meshes_enclose_them(scheme, seed):
    labels = voronoi_map(seed)
    padded = np.pad(labels, 1)  # what close=True does: outside is label 0
    regions = label_volumes(padded, scheme)
    box = float(np.prod(np.array(padded.shape) - 1))
    assert sum(regions.values()) == pytest.approx(box, rel=0, abs=1e-9)
    surfaces = mtiso.extract_labels(labels, scheme=scheme, close=True)
    assert set(surfaces) == set(np.unique(labels).tolist()) - {0}
    for label, surface in surfaces.items():
        assert surface.volume == pytest.approx(regions[label], rel=0, abs=1e-9), f"label {label}"
        assert surface.inside_points == np.count_nonzero(labels == label)


@pytest.mark.parametrize("scheme, seed", list(itertools.product(SCHEME_NAMES, SEEDS)))
def test_meshes_closed_and_interfaces_shared(scheme, seed):
    """Each label's mesh is closed and consistently wound once vertices at equal positions
    are merged, has no zero-area face, and every one of its triangles is another
    label's, reversed: the shared triangles of two labels are the same vertex triples
    with opposite orientation."""
    labels = voronoi_map(seed)
    everything = [int(label) for label in np.unique(labels)]
    surfaces = mtiso.extract_labels(labels, everything, scheme=scheme, close=True)
    triangles = {}
    for label, surface in surfaces.items():
        if label == 0:  # open at the padding
            continue
        _, merged = np.unique(surface.vertices, axis=0, return_inverse=True)
        merged = merged.ravel()[surface.faces]
        assert mesh_edges_ok(merged) == (True, True), f"label {label}"
        corners = surface.vertices[surface.faces]
        twice_areas = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                              corners[:, 2] - corners[:, 0]), axis=1)
        assert twice_areas.min() > 1e-6
    for label, surface in surfaces.items():
        triangles[label] = triangles_by_position(surface)
    for label, own in triangles.items():
        if label == 0:
            continue
        shared = Counter()
        for other, theirs in triangles.items():
            if other == label:
                continue
            reversed_theirs = Counter({_reversed(t): n for t, n in theirs.items()})
            common = own & reversed_theirs
            assert not (own & theirs), f"labels {label} and {other} share a same-way triangle"
            shared += common
        assert shared == own, f"label {label} has triangles no other label has, reversed"


def separated_two_label_map(seed):
    """Labels 1 and 2 on random cells for x < 6, a slab of 1 for 6 <= x < 9 and 3
    beyond: no cell holds 3 labels (2 is at least 3 voxels from 3)."""
    rng = np.random.default_rng(seed)
    labels = np.where(rng.random((12, 7, 8)) < 0.5, 1, 2).astype(np.uint8)
    labels[6:9] = 1
    labels[9:] = 3
    labels[9:, 2:5, 3:6] = 1  # label 1 reaches into 3, so that their interface bends
    return labels


@pytest.mark.parametrize("scheme", CORNER_SCHEMES)
@pytest.mark.parametrize("affine", [np.diag([1.0, 1.0, 1.0, 1.0]),
                                    np.diag([0.7, 1.3, 2.0, 1.0]),
                                    np.array([[0.0, -1.2, 0.3, 4.0], [0.9, 0.0, 0.0, -2.0],
                                              [0.0, 0.4, 1.1, 1.0], [0.0, 0.0, 0.0, 1.0]])])
def test_two_labels_equal_the_mask_extraction(scheme, affine):
    """Where every tet sees at most 2 labels, each label's mesh is extract(mask, 0.5):
    the same vertex positions (bit for bit) and faces up to order. Only for the corner
    schemes: with auxiliary points the mask's values there are means (cut off the
    midpoints) where the labels are votes."""
    labels = separated_two_label_map(5)
    surfaces = mtiso.extract_labels(labels, scheme=scheme, affine=affine)
    assert set(surfaces) == {1, 2, 3}
    for label, surface in surfaces.items():
        binary = mtiso.extract((labels == label).astype(np.uint8), 0.5, scheme=scheme,
                               affine=affine)
        assert _oriented_triangles(surface) == _oriented_triangles(binary), f"label {label}"
        assert len(surface.vertices) == len(binary.vertices)


def _oriented_triangles(surface):
    keys = [tuple(p) for p in surface.vertices.tolist()]
    return Counter(_rotated(tuple(keys[v] for v in face)) for face in surface.faces.tolist())


@pytest.mark.parametrize("scheme", ["6", "24"])
def test_close_without_background_in_the_map(scheme):
    """close=True adds label 0 around a map that has none: every label's mesh still
    encloses its region, and label 0 (asked for) bounds the padding."""
    labels = voronoi_map(7, max_side=8) + 1
    regions = label_volumes(np.pad(labels, 1), scheme)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # label 0 is not absent: the padding holds it
        surfaces = mtiso.extract_labels(labels, [0] + sorted(set(labels.ravel().tolist())),
                                        scheme=scheme, close=True)
    assert set(surfaces) == set(regions)
    for label, surface in surfaces.items():
        if label != 0:
            assert surface.volume == pytest.approx(regions[label], rel=0, abs=1e-9)
    assert surfaces[0].inside_points == 0 and not surfaces[0].is_empty


def test_mirrored_affine_keeps_normals_outward():
    labels = voronoi_map(1, max_side=8)
    mirror = np.diag([-1.0, 2.0, 1.0, 1.0])
    plain = mtiso.extract_labels(labels, close=True)
    mirrored = mtiso.extract_labels(labels, close=True, affine=mirror)
    for label in plain:
        assert mirrored[label].volume == pytest.approx(2 * plain[label].volume, rel=1e-12)
        assert plain[label].volume > 0


@pytest.mark.parametrize("scheme", ["6", "48"])
def test_deterministic_bytes_in_every_layout(scheme):
    """Same bytes on a rerun, in Fortran order, and from another integer dtype."""
    labels = voronoi_map(2)
    first = mtiso.extract_labels(labels, scheme=scheme, close=True)
    for variant in (labels, np.asfortranarray(labels), labels.astype(np.int32),
                    labels.astype(np.float32)):
        again = mtiso.extract_labels(variant, scheme=scheme, close=True)
        assert list(again) == list(first)
        for label in first:
            assert again[label].vertices.tobytes() == first[label].vertices.tobytes()
            assert again[label].faces.tobytes() == first[label].faces.tobytes()


def test_same_bytes_however_the_layers_are_split(monkeypatch):
    """The layers split into chunks for threads (numbered across chunk borders) give the
    same bytes as one chunk; so do labels far apart (renumbered before the kernels)."""
    import mtiso.labels as label_module

    labels = voronoi_map(5)
    whole = mtiso.extract_labels(labels, scheme="12", close=True)
    far = mtiso.extract_labels(labels.astype(np.int32) * 40_000, scheme="12", close=True)
    monkeypatch.setattr(label_module, "_chunks", lambda n, cells: [
        (a, b) for a, b in zip([0, 1, 3, n // 2], [1, 3, n // 2, n])])
    split = mtiso.extract_labels(labels, scheme="12", close=True)
    assert list(far) == [40_000 * label for label in whole]
    for label, surface in whole.items():
        for other in (split[label], far[40_000 * label]):
            assert other.vertices.tobytes() == surface.vertices.tobytes()
            assert other.faces.tobytes() == surface.faces.tobytes()


def test_volume_input_uses_its_affine_and_space():
    labels = voronoi_map(3, max_side=7)
    affine = np.diag([2.0, 1.0, 0.5, 1.0])
    affine[:3, 3] = (10.0, -5.0, 1.0)
    volume = mtiso.Volume(data=labels, affine=affine, space="RAS", source="test", format="array")
    from_volume = mtiso.extract_labels(volume)
    from_array = mtiso.extract_labels(labels, affine=affine)
    for label, surface in from_volume.items():
        assert surface.space == "RAS"
        assert np.array_equal(surface.vertices, from_array[label].vertices)


def test_absent_label_gives_an_empty_surface_and_a_warning():
    labels = voronoi_map(4, max_side=6)
    absent = int(labels.max()) + 1
    with pytest.warns(UserWarning, match=str(absent)):
        surfaces = mtiso.extract_labels(labels, [absent, int(labels.max())])
    assert surfaces[absent].is_empty and not surfaces[int(labels.max())].is_empty


def test_uniform_map_without_close_has_no_triangles():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        surfaces = mtiso.extract_labels(np.full((4, 4, 4), 7, dtype=np.uint8))
    assert list(surfaces) == [7] and surfaces[7].is_empty


@pytest.mark.parametrize("kwargs, match", [
    (dict(volume=np.zeros((3, 3))), "3D"),
    (dict(volume=np.zeros((1, 3, 3))), "2x2x2"),
    (dict(volume=np.full((3, 3, 3), 0.5)), "integer labels"),
    (dict(volume=np.full((3, 3, 3), np.nan)), "integer labels"),
    (dict(volume=np.full((3, 3, 3), 2 ** 60, dtype=np.int64)), "2\\*\\*53"),
    (dict(labels=[]), "non-empty"),
    (dict(labels=[1, True]), "integers"),
    (dict(labels=[1.0]), "integers"),
    (dict(labels="1"), "iterable"),
    (dict(labels=[2, 2]), "repeat"),
    (dict(scheme="7"), "unknown scheme"),
    (dict(spacing=(1.0, 0.0, 1.0)), "spacing"),
    (dict(affine=np.eye(3)), "4x4"),
])
def test_bad_arguments(kwargs, match):
    arguments = dict(volume=np.arange(27).reshape(3, 3, 3) % 3)
    arguments.update(kwargs)
    volume = arguments.pop("volume")
    with pytest.raises(ValueError, match=match):
        mtiso.extract_labels(volume, **arguments)


def test_affine_with_a_volume_is_refused():
    volume = mtiso.Volume(data=np.zeros((3, 3, 3), dtype=np.uint8), affine=np.eye(4),
                          space="voxel", source="test", format="array")
    with pytest.raises(ValueError, match="affine"):
        mtiso.extract_labels(volume, affine=np.eye(4))


# --- the command: mtiso extract --labels ----------------------------------------------

def _run(*args):
    from click.testing import CliRunner

    from mtiso.cli.main import cli

    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture
def label_file(tmp_path):
    path = tmp_path / "seg.npy"
    np.save(path, voronoi_map(6, max_side=9))
    return path


def test_command_writes_one_mesh_per_label(label_file, tmp_path):
    from mtiso.io.meshread import load_mesh

    out = tmp_path / "meshes"
    result = _run("extract", label_file, "--labels", "all", "--out-dir", out, "-o",
                  "{stem}_{label}.ply")
    assert result.exit_code == 0, result.output
    expected = mtiso.extract_labels(mtiso.load(str(label_file)), close=True)
    assert sorted(os.listdir(out)) == sorted(f"seg_{label}.ply" for label in expected)
    for label, surface in expected.items():
        mesh, _ = load_mesh(str(out / f"seg_{label}.ply"))
        assert len(mesh.faces) == len(surface.faces)
        assert np.allclose(mesh.vertices, surface.vertices, atol=1e-5)


def test_command_takes_a_list_and_ranges(label_file, tmp_path, monkeypatch):
    labels = sorted(set(np.load(label_file).ravel().tolist()))
    chosen = f"{labels[1]},{labels[2]}-{labels[2] + 1},999"
    unique_sizes = []  # the labels present come from the count pass, not a pass of their own
    unique = np.unique
    monkeypatch.setattr(np, "unique", lambda a, *args, **kwargs: (
        unique_sizes.append(np.size(a)), unique(a, *args, **kwargs))[1])
    result = _run("extract", label_file, "--labels", chosen, "-o", tmp_path / "{label}.stl")
    assert result.exit_code == 0, result.output
    assert np.load(label_file).size not in unique_sizes
    assert sorted(p.name for p in tmp_path.glob("*.stl")) == sorted(
        f"{label}.stl" for label in labels[1:3])
    assert "not in the volume: 999" in result.stderr


def test_command_meshes_background_when_asked_with_any_scheme(label_file, tmp_path):
    from mtiso.io.meshread import load_mesh

    label = sorted(set(np.load(label_file).ravel().tolist()) - {0})[0]
    result = _run("extract", label_file, "--labels", f"0,{label}", "-s", "12", "-o",
                  tmp_path / "{label}.ply")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.glob("*.ply")) == sorted(["0.ply", f"{label}.ply"])
    expected = mtiso.extract_labels(mtiso.load(str(label_file)), [0, label], scheme="12",
                                    close=True)
    for value, surface in expected.items():
        mesh, _ = load_mesh(str(tmp_path / f"{value}.ply"))
        assert len(mesh.faces) == len(surface.faces) > 0
        assert np.allclose(mesh.vertices, surface.vertices, atol=1e-5)


@pytest.mark.parametrize("args, code, pattern", [
    (("--labels", "all", "-l", "1"), 2, "'--level' does not apply"),
    (("--labels", "all", "--aux", "linear"), 2, "'--aux' does not apply"),
    (("--labels", "1-3", "-o", "one.ply"), 2, "need {label}"),
    (("--labels", "1-x"), 2, "not a label or a range"),
    (("--labels", "5-2"), 2, "ends before it starts"),
    (("--labels", "999"), 4, "none of the labels"),
])
def test_command_refuses(label_file, tmp_path, args, code, pattern):
    if "-o" not in args:
        args = args + ("-o", tmp_path / "{label}.ply")
    result = _run("extract", label_file, *args)
    assert result.exit_code == code, result.output
    assert pattern in result.stderr and "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seg.npy"]


def test_command_names_files_from_a_lookup_table_and_reports_each_label(label_file, tmp_path):
    import json

    labels = sorted(set(np.load(label_file).ravel().tolist()) - {0})
    lut = tmp_path / "lut.csv"  # the first label unnamed: its number stands in
    lut.write_text("label,name,r,g,b\n" + "".join(f"{label},tissue/{label},{label},2,3\n"
                                                  for label in labels[1:]))
    out = tmp_path / "meshes"
    result = _run("extract", label_file, "--labels", "all", "--lut", lut, "--out-dir", out,
                  "-o", "{name}.ply", "--report", tmp_path / "labels.json", "--json")
    assert result.exit_code == 0, result.output
    assert sorted(os.listdir(out)) == sorted([f"{labels[0]}.ply"] + [
        f"tissue_{label}.ply" for label in labels[1:]])
    report = json.loads((tmp_path / "labels.json").read_text())
    assert json.loads(result.stdout) == report
    expected = mtiso.extract_labels(mtiso.load(str(label_file)), close=True)
    data = np.load(label_file)
    assert [entry["label"] for entry in report["labels"]] == labels
    for entry in report["labels"]:
        label = entry["label"]
        named = label != labels[0]
        assert entry["name"] == (f"tissue/{label}" if named else str(label))
        assert entry["color"] == ([label, 2, 3] if named else None)
        assert entry["path"] == str(out / (f"tissue_{label}.ply" if named else f"{label}.ply"))
        assert entry["voxels"] == entry["voxel_volume"] == np.count_nonzero(data == label)
        assert entry["volume"] == pytest.approx(expected[label].volume, rel=1e-12)
        assert entry["area"] == pytest.approx(expected[label].area, rel=1e-12)
        assert entry["mesh"]["watertight"] and entry["mesh"]["faces"] == len(
            expected[label].faces)
    assert f"label {labels[1]} (tissue/{labels[1]})," in result.stderr


def test_min_voxels_drops_islands_and_fills_their_cavities(tmp_path):
    import json

    seg = np.zeros((16, 12, 12), np.uint8)
    seg[1:9, 1:11, 1:11] = 1
    seg[4, 5, 5] = 2      # an island of label 2 in a cavity of label 1
    seg[12:14, 5, 5] = 1  # an island of label 1, two voxels
    path = tmp_path / "seg.npy"
    np.save(path, seg)
    runs = {}
    for name, extra in (("all", ()), ("kept", ("--min-voxels", "3"))):
        result = _run("extract", path, "--labels", "all", "-o", tmp_path / f"{name}_{{label}}.ply",
                      "--json", *extra)
        assert result.exit_code == 0, result.output
        runs[name] = {e["label"]: e for e in json.loads(result.stdout)["labels"]}
    assert runs["all"][1]["mesh"]["components"] == 3  # outside, cavity, island
    assert runs["kept"][1]["mesh"]["components"] == 1
    assert runs["kept"][2]["mesh"] is None and not (tmp_path / "kept_2.ply").exists()
    assert "labels with an empty surface (not written): 2" in result.stderr
    solid = seg.copy()
    solid[4, 5, 5], solid[12:14, 5, 5] = 1, 0  # the islands given to their surroundings
    assert runs["kept"][1]["volume"] == pytest.approx(
        mtiso.extract_labels(solid, [1], close=True)[1].volume, rel=1e-12)


def _face_keys(surface):
    """Each face as the set of its corners' positions (bytes), by face index."""
    corners = surface.vertices[surface.faces]
    return [frozenset(c.tobytes() for c in face) for face in corners]


def test_joint_smoothing_keeps_shared_interfaces_shared():
    pytest.importorskip("scipy")
    from mtiso.analysis.meshops import smooth_jointly, smooth_taubin, topology

    seg = np.zeros((14, 14, 14), np.uint8)
    seg[2:12, 2:12, 2:7], seg[2:12, 2:12, 7:12], seg[5:9, 5:9, 5:9] = 1, 2, 3
    surfaces = mtiso.extract_labels(seg, close=True)
    smoothed = smooth_jointly(surfaces, iterations=10)
    for a, b in itertools.combinations(surfaces, 2):
        before_b = {key: f for f, key in enumerate(_face_keys(surfaces[b]))}
        shared = [(f, before_b[key]) for f, key in enumerate(_face_keys(surfaces[a]))
                  if key in before_b]
        assert shared, f"labels {a} and {b} share no face"
        after_a, after_b = _face_keys(smoothed[a]), _face_keys(smoothed[b])
        assert all(after_a[fa] == after_b[fb] for fa, fb in shared)
    for label, surface in smoothed.items():
        assert np.array_equal(surface.faces, surfaces[label].faces)
        assert not np.array_equal(surface.vertices, surfaces[label].vertices)
        assert topology(surface)["boundary_edges"] == 0
        assert surface.volume == pytest.approx(surfaces[label].volume, rel=0.01)
    # alone, a label is smoothed as --smooth smooths a surface
    alone = smooth_jointly({1: surfaces[1]}, iterations=10)[1]
    assert np.array_equal(alone.vertices, smooth_taubin(surfaces[1], iterations=10).vertices)


def test_command_smooths_labels_jointly(label_file, tmp_path):
    import json

    pytest.importorskip("scipy")
    runs = {}
    for name, extra in (("plain", ()), ("smooth", ("--smooth", "5"))):
        result = _run("extract", label_file, "--labels", "all", "-o",
                      tmp_path / f"{name}_{{label}}.ply", "--json", *extra)
        assert result.exit_code == 0, result.output
        runs[name] = json.loads(result.stdout)["labels"]
    for plain, smooth in zip(runs["plain"], runs["smooth"]):
        assert smooth["mesh"]["watertight"] and smooth["volume"] != plain["volume"]


def test_a_slicer_segmentation_names_its_segments(tmp_path):
    import json

    nrrd = pytest.importorskip("nrrd")
    seg = np.zeros((8, 8, 8), np.uint8)
    seg[1:4, 1:7, 1:7], seg[4:7, 1:7, 1:7] = 1, 2
    path = tmp_path / "liver.seg.nrrd"
    nrrd.write(str(path), seg, {
        "space": "right-anterior-superior", "space directions": np.eye(3),
        "space origin": np.zeros(3),
        "Segment0_ID": "Segment_1", "Segment0_Name": "liver", "Segment0_LabelValue": "1",
        "Segment0_Color": "0.8 0.4 0.2",
        "Segment1_ID": "Segment_2", "Segment1_Name": "tumour", "Segment1_LabelValue": "2",
        "Segment1_Color": "not a colour"})
    result = _run("extract", path, "--labels", "all", "-o", tmp_path / "{name}.stl", "--json")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.glob("*.stl")) == ["liver.stl", "tumour.stl"]
    entries = json.loads(result.stdout)["labels"]
    assert [(e["name"], e["color"]) for e in entries] == [("liver", [204, 102, 51]),
                                                          ("tumour", None)]


def test_a_glb_scene_holds_every_label_named_and_coloured(label_file, tmp_path):
    import trimesh

    labels = sorted(set(np.load(label_file).ravel().tolist()) - {0})
    lut = tmp_path / "lut.txt"  # two labels share a name: their nodes get the label too
    lut.write_text(f"{labels[0]} same 10 20 30 0\n{labels[1]} same 40 50 60 0\n"
                   f"{labels[2]} third 70 80 90 0\n")
    result = _run("extract", label_file, "--labels", "all", "--lut", lut, "--scene",
                  tmp_path / "atlas.glb")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atlas.glb", "lut.txt", "seg.npy"]
    scene = trimesh.load_scene(str(tmp_path / "atlas.glb"))
    expected = mtiso.extract_labels(mtiso.load(str(label_file)), close=True)
    names = {labels[0]: f"same_{labels[0]}", labels[1]: f"same_{labels[1]}",
             labels[2]: "third"} | {label: str(label) for label in labels[3:]}
    assert sorted(scene.geometry) == sorted(names.values())
    for label, name in names.items():  # a .npy has no anatomical space: only mm -> metres
        mesh = scene.geometry[name]
        np.testing.assert_allclose(mesh.vertices * 1000, expected[label].vertices, atol=1e-6)
        assert np.array_equal(mesh.faces, expected[label].faces)
    colour = scene.geometry["third"].visual.material.baseColorFactor
    assert list(colour) == [70, 80, 90, 255]


def test_an_obj_scene_has_an_object_per_label(label_file, tmp_path):
    result = _run("extract", label_file, "--labels", "all", "--scene", tmp_path / "a.obj",
                  "-o", tmp_path / "{label}.ply")
    assert result.exit_code == 0, result.output
    expected = mtiso.extract_labels(mtiso.load(str(label_file)), close=True)
    objects, faces = [], {}
    for line in (tmp_path / "a.obj").read_text().splitlines():
        if line.startswith("o "):
            objects.append(line[2:])
            faces[objects[-1]] = 0
        elif line.startswith("f "):
            faces[objects[-1]] += 1
    assert objects == [str(label) for label in expected]
    assert faces == {str(label): len(s.faces) for label, s in expected.items()}
    assert len(list(tmp_path.glob("*.ply"))) == len(expected)  # and a file per label


def test_a_scene_of_another_format_is_a_usage_error(label_file, tmp_path):
    result = _run("extract", label_file, "--labels", "all", "--scene", tmp_path / "a.stl")
    assert result.exit_code == 2
    assert f"'{tmp_path / 'a.stl'}': unknown scene format '.stl'; use .glb, .obj" in \
        result.stderr


@pytest.mark.parametrize("args, message", [
    (("-l", "1", "--lut", "x.txt"), "Option '--lut' applies only with --labels."),
    (("-l", "1", "--min-voxels", "3"), "Option '--min-voxels' applies only with --labels."),
    (("-l", "1", "--scene", "a.glb"), "Option '--scene' applies only with --labels."),
])
def test_label_options_without_labels(label_file, tmp_path, args, message):
    result = _run("extract", label_file, *args, "-o", tmp_path / "x.ply")
    assert result.exit_code == 2
    assert result.stderr.splitlines()[-1] == f"Error: {message}"


def test_a_bad_lookup_table_is_one_line_and_writes_nothing(label_file, tmp_path):
    lut = tmp_path / "lut.txt"
    lut.write_text("1 grey 0 0 0 0\n1 white 1 1 1 0\n")
    result = _run("extract", label_file, "--labels", "all", "--lut", lut, "-o",
                  tmp_path / "{label}.ply")
    assert result.exit_code == 3
    assert result.stderr == f"Error: {lut}: line 2: label 1 is given twice\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lut.txt", "seg.npy"]


def test_command_refuses_a_map_that_is_not_labels(tmp_path):
    path = tmp_path / "intensity.npy"
    np.save(path, np.linspace(0, 1, 64).reshape(4, 4, 4))
    result = _run("extract", path, "--labels", "all", "-o", tmp_path / "{label}.ply")
    assert result.exit_code == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "integer labels" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["intensity.npy"]


# --- a label map given a level (issue 14) ---------------------------------------------

def test_label_map_values_counts_slab_by_slab():
    from mtiso.analysis.levels import label_map_values

    labels = voronoi_map(3, max_side=9)
    values = np.unique(labels)
    for slab in (1, 40, 1 << 22):  # a row, a few rows, the whole volume per slab
        assert label_map_values(labels, float(values[1]), slab=slab) == len(values)
        assert label_map_values(labels, values[1] + 0.5, slab=slab) is None  # between labels
        assert label_map_values(labels, float(values[1]), most=len(values) - 1,
                                slab=slab) is None
    extremes = np.zeros((3, 3, 3), np.int16)
    extremes[0, 0, 0], extremes[2, 2, 2] = -32768, 32767  # no overflow in the offsets
    assert label_map_values(extremes, 32767.0) == 3
    assert label_map_values(labels.astype(np.float32), float(values[1])) is None
    intensities = np.arange(1000, dtype=np.int16).reshape(10, 10, 10)
    assert label_map_values(intensities, 5.0) is None


def test_a_level_equal_to_a_label_warns_and_points_to_labels(label_file, tmp_path):
    label = sorted(set(np.load(label_file).ravel().tolist()))[1]
    count = len(np.unique(np.load(label_file)))
    result = _run("extract", label_file, "-l", label, "-o", tmp_path / "one.ply", "-q")
    assert result.exit_code == 0, result.output
    assert result.stderr == (
        f"Warning: {label_file}: level {label} is one of the {count} values of this integer "
        f"volume: if it is a label map, this meshes label {label} together with every label "
        f"above it; --labels {label} meshes that label alone\n")
    result = _run("extract", label_file, "-l", label + 0.5, "-o", tmp_path / "two.ply", "-q")
    assert result.exit_code == 0 and result.stderr == ""
