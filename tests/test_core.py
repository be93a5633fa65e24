"""The core: every scheme x aux is watertight, outward and exact against tests/naive.py."""

import itertools
import math
import re
import warnings

import numpy as np
import pytest

import mtiso
from mtiso import SCHEMES
from mtiso.extract import pad_with_background
from naive import at_level, edge_uses, enclosed_volume, mesh_edges_ok

SCHEME_NAMES = list(SCHEMES)
CASES = list(itertools.product(SCHEME_NAMES, ("linear", "cubic")))


def smooth_field(shape, seed):
    """A random smooth field: a few random Gaussian bumps."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij"), -1)
    field = np.zeros(shape)
    for _ in range(5):
        centre = rng.uniform(0, np.array(shape) - 1)
        width = rng.uniform(1.0, 3.0)
        field += rng.uniform(-1, 1) * np.exp(-((grid - centre) ** 2).sum(-1) / (2 * width**2))
    return field


def sphere_field(n, radius, centre, dtype=np.float64):
    grid = np.stack(np.meshgrid(*[np.arange(n, dtype=float)] * 3, indexing="ij"), -1)
    return (radius - np.linalg.norm(grid - np.asarray(centre, dtype=float), axis=-1)).astype(dtype)


def assert_closed_outward(surface, volume, level, scheme, aux):
    two_faces_per_edge, consistent = mesh_edges_ok(surface.faces)
    assert two_faces_per_edge, "an edge is not shared by exactly two faces"
    assert consistent, "winding is not consistent"
    expected = enclosed_volume(volume, level, scheme, aux) * surface.spacing[0] ** 3
    assert surface.volume > 0, "winding is inward"
    assert surface.volume == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("scheme,aux", CASES)
def test_random_smooth_field_closed_and_exact(scheme, aux):
    volume = smooth_field((7, 8, 9), seed=len(scheme) + (aux == "cubic"))
    level = float(np.median(volume))
    surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, close=True)
    padded = pad_with_background(volume, level)
    assert len(surface.faces) > 50
    assert_closed_outward(surface, padded, level, scheme, aux)


@pytest.mark.parametrize("scheme,aux", CASES)
def test_integer_field_level_on_voxel_values(scheme, aux):
    # scikit-image issue 8116: holes where the level equals voxel values
    rng = np.random.default_rng(7)
    volume = rng.integers(0, 4, size=(7, 6, 8)).astype(np.int16)
    volume[0], volume[-1], volume[:, 0], volume[:, -1], volume[:, :, 0], volume[:, :, -1] = (0,) * 6
    surface = mtiso.extract(volume, 2, scheme=scheme, aux=aux)
    assert len(surface.faces) > 20
    edges, counts, balance = edge_uses(surface.faces)
    assert (balance == 0).all(), "not closed or not consistently wound"
    touching = edges[counts != 2]  # index space is world here
    assert at_level(surface.vertices, volume, 2.0, aux)[touching].all(), \
        "a non-manifold edge away from the points at the level"
    expected = enclosed_volume(volume, 2.0, scheme, aux)
    assert surface.volume == pytest.approx(expected, rel=1e-9)


def test_close_matches_explicit_background_padding():
    volume = smooth_field((6, 7, 8), seed=3).astype(np.float32)
    level = float(np.median(volume))
    closed = mtiso.extract(volume, level, scheme="24", close=True)
    padded = np.pad(volume, 1, constant_values=volume.min())
    explicit = mtiso.extract(padded, level, scheme="24", affine=np.eye(4) @ _shift(-1))
    np.testing.assert_array_equal(closed.faces, explicit.faces)
    np.testing.assert_allclose(closed.vertices, explicit.vertices, rtol=0, atol=1e-12)
    assert closed.closed and not explicit.closed


def _shift(offset):
    t = np.eye(4)
    t[:3, 3] = offset
    return t


# --- the paper's closed-form cases (SCHEMES.md, Fig. 7) -----------------------------------

@pytest.mark.parametrize("scheme,expected_low", [("5o", 1 - 1 / math.pi), ("5e", None), ("24a", None)])
def test_single_voxel_sphere_closed_forms(scheme, expected_low):
    radius = 0.6  # below sqrt(2)/2: only the centre is inside
    volume = sphere_field(5, radius, (2, 2, 2))  # centre (2, 2, 2) is an even lattice point
    surface = mtiso.extract(volume, 0.0, scheme=scheme)
    relative_error = surface.volume / (4 / 3 * math.pi * radius**3) - 1
    paper = {"5o": -0.682, "5e": -0.297, "24a": -0.544}[scheme]
    assert relative_error == pytest.approx(paper, abs=0.0005)
    if expected_low is not None:  # the octahedron of case a: volume 4/3 r^3
        assert -relative_error == pytest.approx(expected_low, rel=1e-12)


def test_five_tet_cases_swap_with_centre_parity():
    odd_centre = sphere_field(5, 0.6, (2, 2, 1))
    even_centre = sphere_field(5, 0.6, (2, 2, 2))
    for scheme_a, scheme_b in (("5e", "5o"), ("5o", "5e")):
        assert mtiso.extract(odd_centre, 0.0, scheme=scheme_a).volume == pytest.approx(
            mtiso.extract(even_centre, 0.0, scheme=scheme_b).volume, rel=1e-12)


def test_48_equals_24_with_linear_aux():
    volume = sphere_field(24, 8.3, (11.2, 11.7, 10.9))
    s24 = mtiso.extract(volume, 0.0, scheme="24")
    s48 = mtiso.extract(volume, 0.0, scheme="48")
    assert s48.volume == pytest.approx(s24.volume, rel=1e-12)
    assert s48.area == pytest.approx(s24.area, rel=1e-12)
    # each 24-tet is cut in two; both halves usually carry surface
    assert 1.5 < len(s48.faces) / len(s24.faces) < 2.5
    cubic24 = mtiso.extract(volume, 0.0, scheme="24", aux="cubic")
    cubic48 = mtiso.extract(volume, 0.0, scheme="48", aux="cubic")
    assert cubic48.volume != pytest.approx(cubic24.volume, rel=1e-6)


@pytest.mark.parametrize("radius", [5.0, 8.5, 13.0, 20.0])
def test_sphere_volume_errors(radius):
    rng = np.random.default_rng(int(radius * 10))
    n = int(2 * radius) + 5
    centre = (n - 1) / 2 + rng.uniform(-0.5, 0.5, 3)
    volume = sphere_field(n, radius, centre, np.float32)
    truth = 4 / 3 * math.pi * radius**3
    errors = {}
    for scheme, aux in CASES:
        errors[scheme, aux] = mtiso.extract(volume, 0.0, scheme=scheme, aux=aux).volume / truth - 1
    for (scheme, aux), error in errors.items():
        if aux == "linear":  # r - |x| is concave: its linear interpolant lies below it
            assert -0.025 <= error < 0, (scheme, error)
        else:
            assert abs(error) <= 0.025, (scheme, aux, error)
    assert abs(errors["48", "cubic"]) * 3 <= abs(errors["6", "linear"])


# --- world coordinates -------------------------------------------------------------------

def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_spacing_and_reflected_affine_transform_the_index_mesh():
    volume = sphere_field(16, 5.5, (7.3, 7.6, 8.1))
    index = mtiso.extract(volume, 0.0, scheme="12")
    spacing = (0.5, 1.25, 2.0)
    scaled = mtiso.extract(volume, 0.0, scheme="12", spacing=spacing)
    np.testing.assert_allclose(scaled.vertices, index.vertices * spacing, atol=1e-12)
    assert scaled.volume == pytest.approx(index.volume * np.prod(spacing), rel=1e-12)

    linear = _rotation(1) @ np.diag(spacing) @ np.diag([1.0, -1.0, 1.0])  # a reflection
    affine = np.eye(4)
    affine[:3, :3], affine[:3, 3] = linear, (10.0, -20.0, 5.0)
    world = mtiso.extract(volume, 0.0, scheme="12", affine=affine)
    np.testing.assert_allclose(world.vertices, index.vertices @ linear.T + affine[:3, 3], atol=1e-9)
    assert world.volume == pytest.approx(index.volume * abs(np.linalg.det(linear)), rel=1e-9)
    # outward: face normals point away from the sphere's centre
    centre = affine[:3, :3] @ np.array([7.3, 7.6, 8.1]) + affine[:3, 3]
    v = world.vertices[world.faces]
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (np.einsum("ij,ij->i", normals, v.mean(axis=1) - centre) > 0).all()


# --- input handling ----------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.uint16, np.int32, np.float32, np.float64])
def test_dtypes_read_in_place_give_the_float64_mesh(dtype):
    rng = np.random.default_rng(2)
    volume = rng.integers(0, 50, size=(6, 7, 8)).astype(dtype)
    reference = mtiso.extract(volume.astype(np.float64), 20.5, scheme="24")
    surface = mtiso.extract(volume, 20.5, scheme="24")
    np.testing.assert_array_equal(surface.faces, reference.faces)
    np.testing.assert_array_equal(surface.vertices, reference.vertices)


@pytest.mark.parametrize("dtype", [np.int16, np.float32])
def test_fortran_order_gives_the_same_mesh(dtype):
    volume = (smooth_field((9, 8, 7), seed=5) * 100).astype(dtype)
    level = float(np.median(volume))
    c_order = mtiso.extract(np.ascontiguousarray(volume), level, scheme="48", aux="cubic")
    f_order = mtiso.extract(np.asfortranarray(volume), level, scheme="48", aux="cubic")
    np.testing.assert_array_equal(c_order.faces, f_order.faces)
    np.testing.assert_array_equal(c_order.vertices, f_order.vertices)


@pytest.mark.parametrize("scheme", ["6", "24"])
def test_fortran_order_over_many_layers_chunks_and_blocks(scheme):
    """Fortran-ordered volumes keep the inside flags of 32 layers at a time: deep enough
    to refill them, big enough to be split between threads, and as a block."""
    rng = np.random.default_rng(12)
    volume = np.round(smooth_field((75, 40, 41), seed=12) * 40).astype(np.int16)
    volume[rng.random(volume.shape) < 0.01] += 1  # level-valued voxels scattered around
    level = float(np.median(volume))
    c_order, f_order = np.ascontiguousarray(volume), np.asfortranarray(volume)
    c_mesh = mtiso.extract(c_order, level, scheme=scheme)
    f_mesh = mtiso.extract(f_order, level, scheme=scheme)
    assert len(c_mesh.faces) > 1000
    assert c_mesh.faces.tobytes() == f_mesh.faces.tobytes()
    assert c_mesh.vertices.tobytes() == f_mesh.vertices.tobytes()
    assert mtiso.measure(f_order, level, scheme=scheme) == mtiso.measure(c_order, level,
                                                                         scheme=scheme)
    lo, hi = np.array([33, 5, 7]), np.array([70, 31, 40])
    c_block, f_block = [mtiso.extract_block(v, level, lo, hi, scheme=scheme)
                        for v in (c_order, f_order)]
    for part in ("vertices", "faces", "edge_ids"):
        np.testing.assert_array_equal(getattr(c_block, part), getattr(f_block, part))


@pytest.mark.parametrize("order", ["C", "F"])
@pytest.mark.parametrize("close", [False, True])
def test_inside_points_are_the_values_at_or_above_the_level(order, close):
    """The activity scan counts the inside values as it reads them: every lattice layer
    once, over chunks on threads (75 layers), and in a Fortran-ordered volume's
    32-layer flag columns; NaN and padding are outside, the level itself inside."""
    rng = np.random.default_rng(21)
    volume = np.round(smooth_field((75, 40, 41), seed=21) * 40).astype(np.float32)
    volume[rng.random(volume.shape) < 0.01] = np.nan
    level = float(np.nanmedian(volume))
    volume = np.asarray(volume, order=order)
    for scheme in ("6", "24"):
        surface = mtiso.extract(volume, level, scheme=scheme, close=close)
        assert surface.inside_points == np.count_nonzero(volume >= level)
        assert np.count_nonzero(volume == level) > 0


def test_nan_counts_as_outside():
    volume = sphere_field(14, 5.0, (6.5, 6.5, 6.5))
    volume[6, 6, 6] = np.nan  # a hole in the middle of the ball
    surface = mtiso.extract(volume, 0.0, scheme="24", aux="cubic")
    two_faces, consistent = mesh_edges_ok(surface.faces)
    assert two_faces and consistent
    solid = mtiso.extract(np.nan_to_num(volume, nan=1.0), 0.0, scheme="24", aux="cubic")
    assert surface.volume < solid.volume
    # NaN edges are cut at their midpoint, so a cut quad need not be planar and the mesh's
    # diagonal choice moves the volume slightly away from the per-tet prism sum
    assert surface.volume == pytest.approx(enclosed_volume(volume, 0.0, "24", "cubic"), rel=1e-3)


@pytest.mark.parametrize("scheme,aux", CASES)
def test_float32_values_give_the_mesh_of_their_float64_copy(scheme, aux):
    # the kernels read float32 volumes in place; their arithmetic is float64 all the same
    volume = np.random.default_rng(0).standard_normal((6, 7, 8)).astype(np.float32)
    single = mtiso.extract(volume, 0.1, scheme=scheme, aux=aux, close=True)
    double = mtiso.extract(volume.astype(np.float64), 0.1, scheme=scheme, aux=aux, close=True)
    assert single.vertices.tobytes() == double.vertices.tobytes()
    assert single.faces.tobytes() == double.faces.tobytes()


ISSUE_11_NAN_VOLUME = np.array([[[-0.67739886, np.nan], [-1.0, 0.48005384]],
                                [[0.47001874, -1.0958383], [1.6194421, 0.53025603]]], np.float32)


def test_nan_corner_under_cubic_aux_keeps_count_emit_and_measure_in_step():
    # issue 11: a NaN corner made the cubic activity bound's gap NaN, so every pass skipped
    # a cell that cubic values cut, and emit took vertex ids from a cell it never numbered
    level = 0.551470671053063
    surface = mtiso.extract(ISSUE_11_NAN_VOLUME, level, scheme="48", aux="cubic", close=True)
    assert surface.faces.min() >= 0 and surface.faces.max() < len(surface.vertices)
    assert mesh_edges_ok(surface.faces) == (True, True)
    measures = mtiso.measure(ISSUE_11_NAN_VOLUME, level, scheme="48", aux="cubic", close=True)
    assert measures.faces == len(surface.faces)
    assert measures.volume == pytest.approx(surface.volume, rel=1e-12)
    assert measures.area == pytest.approx(surface.area, rel=1e-12)


@pytest.mark.parametrize("column,message", [
    (0, "emit found a different number of cut edges than count in layer 2"),
    (1, "emit found a different number of triangles than count in layer 2")])
def test_emit_refuses_counts_it_does_not_find(monkeypatch, column, message):
    from mtiso.kernels import march

    count_layers = march.count_layers

    def wrong_count(*args):  # count_layers, then layer 2's vertices or triangles one short
        found = count_layers(*args)
        args[-1][2, column] -= 1
        return found

    monkeypatch.setattr(march, "count_layers", wrong_count)
    volume = sphere_field(6, 1.6, (2.5, 2.5, 2.5))
    expected = re.escape(f"(scheme 24, aux linear, float64): {message}")
    with pytest.raises(RuntimeError, match=expected):
        mtiso.extract(volume, 0.0, scheme="24")


def test_same_bytes_for_one_or_two_threads():
    import numba

    volume = smooth_field((20, 18, 16), seed=9)
    level = float(np.median(volume))
    before = numba.get_num_threads()
    try:
        meshes = []
        for threads in (1, 2):
            numba.set_num_threads(threads)
            meshes.append(mtiso.extract(volume, level, scheme="24a", aux="cubic"))
    finally:
        numba.set_num_threads(before)
    assert meshes[0].vertices.tobytes() == meshes[1].vertices.tobytes()
    assert meshes[0].faces.tobytes() == meshes[1].faces.tobytes()


@pytest.mark.parametrize("scheme", ["5e", "5o", "6"])
def test_corner_case_counts_equal_the_per_cell_counts(scheme):
    """Schemes that read only corners count from a table; it must agree with the walk."""
    from mtiso.kernels import march
    from mtiso.kernels.lattice import lattice
    from mtiso.schemes import scheme_tables

    t = scheme_tables(scheme)
    volume = np.random.default_rng(3).integers(0, 4, size=(9, 8, 7)).astype(np.int16)
    for lo, hi in (((0, 0, 0), (8, 7, 6)), ((2, 1, 3), (6, 5, 6))):  # whole, and a block
        lo, hi = np.array(lo, np.int64), np.array(hi, np.int64)
        results = []
        for aux in (None, 0):  # by corner case, and by the per-cell walk of linear aux
            counts = np.zeros((hi[0] - lo[0] + 1, 5), np.int64)
            cells = march.count_layers(lattice(volume), 2.0, aux, lo, hi, int(lo[0]),
                                       int(hi[0]) + 1, t, np.zeros((0, 0, 0), bool), counts)
            results.append((counts, cells))
        assert results[0][0][:, 1].sum() > 0
        np.testing.assert_array_equal(results[0][0], results[1][0])
        np.testing.assert_array_equal(results[0][1], results[1][1])


def test_no_duplicate_vertices_for_distinct_edges():
    volume = smooth_field((10, 10, 10), seed=4)
    level = float(np.median(volume))
    block = mtiso.extract_block(volume, level, (0, 0, 0), np.array(volume.shape) - 1,
                                scheme="48")
    vertices, faces, edge_ids = block.vertices, block.faces, block.edge_ids
    assert len(np.unique(edge_ids)) == len(vertices)
    assert len(np.unique(faces)) == len(vertices)  # every vertex is used
    surface = mtiso.extract(volume, level, scheme="48")
    np.testing.assert_array_equal(surface.vertices, vertices)
    np.testing.assert_array_equal(surface.faces, faces)


@pytest.mark.parametrize("scheme,aux", [("5e", "linear"), ("24", "cubic"), ("48", "cubic")])
def test_blocks_join_by_edge_ids(scheme, aux):
    volume = smooth_field((11, 12, 13), seed=8)
    level = float(np.median(volume))
    shape = np.array(volume.shape) - 1
    whole = mtiso.extract_block(volume, level, (0, 0, 0), shape, scheme=scheme, aux=aux)
    whole_vertices, whole_faces, whole_ids = whole.vertices, whole.faces, whole.edge_ids
    cuts = [(0, 5, shape[0]), (0, 4, shape[1]), (0, 7, shape[2])]  # 8 blocks
    joined, position = set(), {}
    for corner in itertools.product((0, 1), repeat=3):
        lo = [cuts[axis][c] for axis, c in enumerate(corner)]
        hi = [cuts[axis][c + 1] for axis, c in enumerate(corner)]
        block = mtiso.extract_block(volume, level, lo, hi, scheme=scheme, aux=aux)
        vertices, faces, ids = block.vertices, block.faces, block.edge_ids
        # join by global edge id: triangles as sets of ids, one position per id
        joined |= {tuple(sorted(ids[f])) for f in faces}
        for vid, key in enumerate(ids):
            position.setdefault(key, vertices[vid])
            np.testing.assert_array_equal(position[key], vertices[vid])
    assert joined == {tuple(sorted(whole_ids[f])) for f in whole_faces}
    np.testing.assert_array_equal(np.array([position[k] for k in whole_ids]), whole_vertices)


def test_a_block_of_all_cells_is_the_extracted_surface():
    """extract_block over every cell is extract's mesh, world mapping and winding included
    (a mirroring affine flips it), with a Volume's affine and space taken from it."""
    volume = smooth_field((9, 10, 8), seed=6)
    level = float(np.median(volume))
    affine = np.eye(4)
    affine[:3, :3] = _rotation(2) @ np.diag([0.8, -1.2, 1.1])
    affine[:3, 3] = (4.0, -2.0, 7.0)
    cells = np.array(volume.shape) - 1
    for scheme, aux in (("6", "linear"), ("24a", "cubic")):
        surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, affine=affine)
        block = mtiso.extract_block(volume, level, (0, 0, 0), cells, scheme=scheme, aux=aux,
                                    affine=affine)
        assert block.vertices.tobytes() == surface.vertices.tobytes()
        assert block.faces.tobytes() == surface.faces.tobytes()
        assert len(np.unique(block.edge_ids)) == len(block.vertices)
    wrapped = mtiso.Volume(data=volume, affine=affine, space="RAS")
    block = mtiso.extract_block(wrapped, level, (0, 0, 0), cells)
    assert block.space == "RAS"
    np.testing.assert_array_equal(block.affine, affine)
    assert block.vertices.tobytes() == mtiso.extract(volume, level, affine=affine).vertices.tobytes()


@pytest.mark.parametrize("lo,hi,message", [
    ((0, 0), (2, 2, 2), "lo must be 3 integers"),
    ((0, 0, 0), (2, 2, 2.5), "hi must be 3 integers"),
    ((0, 0, 0), "abc", "hi must be 3 integers"),
    ((0, -1, 0), (2, 2, 2), r"lo and hi must satisfy 0 <= lo < hi <= \(3, 4, 5\)"),
    ((0, 2, 0), (2, 2, 2), "lo and hi must satisfy"),
    ((0, 0, 0), (3, 4, 6), "lo and hi must satisfy"),
])
def test_bad_blocks_raise_value_errors(lo, hi, message):
    with pytest.raises(ValueError, match=message):
        mtiso.extract_block(np.zeros((4, 5, 6)), 0.5, lo, hi)


def test_blocks_refuse_what_extract_refuses():
    with pytest.raises(ValueError, match="unknown scheme '7'"):
        mtiso.extract_block(np.zeros((3, 3, 3)), 0.5, (0, 0, 0), (2, 2, 2), scheme="7")
    with pytest.raises(ValueError, match="volume must be 3D"):
        mtiso.extract_block(np.zeros((3, 3)), 0.5, (0, 0, 0), (2, 2, 2))


def test_import_builds_no_scheme_tables():
    """The tables are built on first use, per scheme (building all seven was most of the
    import time), and then shared."""
    import subprocess
    import sys

    code = ("import sys\n"
            "built = []\n"
            "def count(frame, event, arg):\n"
            "    if event == 'call' and frame.f_code.co_name == 'build_tables':\n"
            "        built.append(frame.f_code.co_filename)\n"
            "sys.setprofile(count)\n"
            "import mtiso, mtiso.schemes as s\n"
            "print(len(built))\n"
            "t = s.scheme_tables('24b')\n"
            "print(len(built), t is mtiso.SCHEMES['24'].tables, len(built))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["0", "1", "True", "1"]


def test_the_kernel_tables_are_one_typed_object():
    """One object carries every table the kernels read, the marching table's ``kind``
    among them, as int64 arrays numba can take without copies."""
    from mtiso.schemes import scheme_tables
    from mtiso.schemes.tables import marching_table

    for name in SCHEMES:
        tables = scheme_tables(name)
        assert isinstance(tables, tuple) and tables._fields
        for field in tables._fields:
            array = getattr(tables, field)
            assert array.dtype == np.int64 and array.flags.c_contiguous, (name, field)
        np.testing.assert_array_equal(tables.kind, marching_table()[0])


@pytest.mark.parametrize("kwargs,message", [
    (dict(volume=np.zeros((4, 4))), "volume must be 3D, got 2D"),
    (dict(volume=np.zeros((4, 1, 4))), "volume must be at least 2x2x2"),
    (dict(volume=np.zeros((3, 3, 3), dtype=complex)), "volume must be numeric"),
    (dict(level=float("nan")), "level must be finite"),
    (dict(level="high"), "level must be a real number"),
    (dict(scheme="7"), "unknown scheme '7'"),
    (dict(aux="quintic"), "unknown aux 'quintic'"),
    (dict(spacing=(1, 0, 1)), "spacing must be 3 positive numbers"),
    (dict(spacing=(1, 1)), "spacing must be 3 positive numbers"),
    (dict(affine=np.eye(3)), "affine must be a 4x4 matrix"),
    (dict(affine=np.diag([1.0, 0.0, 1.0, 1.0])), "affine is singular"),
])
def test_bad_arguments_raise_value_errors(kwargs, message):
    args = dict(volume=np.zeros((3, 3, 3)), level=0.5)
    args.update(kwargs)
    volume, level = args.pop("volume"), args.pop("level")
    with pytest.raises(ValueError, match=message):
        mtiso.extract(volume, level, **args)


@pytest.mark.parametrize("volume,level,message", [
    (np.arange(27.0).reshape(3, 3, 3), 100.0, "nothing crosses level 100 (data range 0 to 26)"),
    (np.arange(27.0).reshape(3, 3, 3), -5.0, "nothing crosses level -5"),
    (np.full((3, 3, 3), np.nan), 0.0, "the volume holds only NaN"),
])
def test_empty_results_warn_and_return_empty(volume, level, message):
    with pytest.warns(UserWarning, match=re.escape(message)):
        surface = mtiso.extract(volume, level)
    assert surface.is_empty and surface.vertices.shape == (0, 3) and surface.faces.shape == (0, 3)
    assert surface.volume == 0.0 and surface.area == 0.0


def test_everything_inside_with_close_gives_the_box():
    volume = np.ones((3, 4, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        surface = mtiso.extract(volume, 0.5, close=True)
    assert mesh_edges_ok(surface.faces) == (True, True)
    padded = pad_with_background(volume, 0.5)
    assert surface.volume == pytest.approx(enclosed_volume(padded, 0.5, "6", "linear"), rel=1e-9)


@pytest.mark.parametrize("threads", [1, 2])
def test_close_pads_one_slab_per_chunk_not_the_whole_volume(threads):
    """``close`` meshes the padded volume without a padded copy of it (which would add the
    input's size to the peak memory): each chunk of layers gets its slab, with the halo
    the cubic taps read, with one thread as with several. tracemalloc sees numpy's and
    the kernels' allocations; the mesh is the same as that of the padded volume given
    whole, so the peaks differ by the slabs alone."""
    import tracemalloc

    import numba

    from mtiso.arguments import translation

    grid = np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in (160, 48, 48)],
                                indexing="ij"), -1)
    volume = 30.0 - np.linalg.norm(grid - (60, 10, 20), axis=-1)  # leaves the volume
    padded = pad_with_background(volume, 0.0)
    options = dict(scheme="12", aux="cubic")
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        mtiso.measure(volume, 0.0, **options, close=True)  # the kernels loaded: not traced
        results, peaks = [], []
        for args in ((volume, 0.0), (padded, 0.0)):
            extra = dict(close=True) if args[0] is volume else dict(affine=translation(-1.0))
            tracemalloc.start()
            results.append((mtiso.extract(*args, **options, **extra),
                            mtiso.measure(*args, **options, **extra)))
            peaks.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
    finally:
        numba.set_num_threads(before)
    (closed, closed_measures), (whole, whole_measures) = results
    assert closed.faces.tobytes() == whole.faces.tobytes()
    assert closed.vertices.tobytes() == whole.vertices.tobytes()
    assert closed_measures == whole_measures
    # a copy would be 1.04 volumes; each slab is an eighth of them and its halo
    assert peaks[0] - peaks[1] < 0.6 * volume.nbytes, (peaks, volume.nbytes)


@pytest.mark.parametrize("scheme,aux", CASES)
def test_measure_equals_the_extracted_mesh(scheme, aux):
    volume = smooth_field((9, 8, 10), seed=11)
    level = float(np.median(volume))
    affine = np.eye(4)
    affine[:3, :3] = _rotation(3) @ np.diag([0.7, -1.1, 1.3])
    surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, affine=affine, close=True)
    measures = mtiso.measure(volume, level, scheme=scheme, aux=aux, affine=affine, close=True)
    assert measures.faces == len(surface.faces)
    assert measures.volume == pytest.approx(surface.volume, rel=1e-12)
    assert measures.area == pytest.approx(surface.area, rel=1e-12)


def test_measure_validates_like_extract():
    with pytest.raises(ValueError, match="unknown scheme"):
        mtiso.measure(np.zeros((3, 3, 3)), 0.5, scheme="13")
    assert mtiso.measure(np.zeros((3, 3, 3)), 0.5) == (0.0, 0.0, 0)


def test_surface_measures_equal_trimesh_far_from_the_origin():
    """Area and volume come from one jitted pass; trimesh computes them independently."""
    trimesh = pytest.importorskip("trimesh")
    affine = np.diag([0.7, 1.1, 1.3, 1.0])
    affine[:3, 3] = (1e4, -2e4, 3e4)  # far away: the centroid origin keeps the volume exact
    surface = mtiso.extract(smooth_field((12, 11, 10), seed=4), 0.1, scheme="24",
                            affine=affine, close=True)
    mesh = trimesh.Trimesh(surface.vertices - surface.vertices.mean(axis=0), surface.faces,
                           process=False)
    assert surface.area == pytest.approx(mesh.area, rel=1e-12)
    assert surface.volume == pytest.approx(mesh.volume, rel=1e-9)
    assert surface.volume > 0


def test_a_volume_is_extracted_and_measured_with_its_own_affine_and_space():
    volume = mtiso.load("phantom:sphere:radius=4,offset=0.3x-0.2x0.1,spacing=0.9x1x1.1")
    surface = mtiso.extract(volume, 0.0, scheme="24", close=True)
    from_array = mtiso.extract(volume.data, 0.0, scheme="24", affine=volume.affine, close=True)
    assert surface.vertices.tobytes() == from_array.vertices.tobytes()
    assert surface.faces.tobytes() == from_array.faces.tobytes()
    assert surface.space == "RAS" and from_array.space is None
    assert mtiso.measure(volume, 0.0, scheme="24") == mtiso.measure(
        volume.data, 0.0, scheme="24", affine=volume.affine)
    for function in (mtiso.extract, mtiso.measure):
        with pytest.raises(ValueError, match="^affine must not be given with a Volume: its own "
                                             "affine is used$"):
            function(volume, 0.0, affine=np.eye(4))


@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_scheme_properties_hold_for_the_extracted_surfaces(scheme):
    # corners_only: the aux rule changes no byte; mirror_axes: a volume mirrored about an
    # even lattice point (the centre of an odd-length axis of even half-length) gives the
    # mirrored surface, measured the same, for each axis (3) or for all at once (1)
    s = SCHEMES[scheme]
    assert s.corners_only == (s.points == "corners")
    rng = np.random.default_rng(5)
    data = rng.standard_normal((9, 9, 9))
    linear, cubic = (mtiso.extract(data, 0.1, scheme=scheme, aux=a) for a in ("linear", "cubic"))
    same = (linear.vertices.tobytes() == cubic.vertices.tobytes()
            and linear.faces.tobytes() == cubic.faces.tobytes())
    assert same == s.corners_only

    def mirrors(flipped):
        m = mtiso.measure(flipped, 0.1, scheme=scheme, aux="cubic", close=True)
        return m.faces == whole.faces and np.allclose(m[:2], whole[:2], rtol=1e-12, atol=0)

    whole = mtiso.measure(data, 0.1, scheme=scheme, aux="cubic", close=True)
    by_axis = [mirrors(np.flip(data, axis)) for axis in range(3)]
    inverted = mirrors(np.flip(data))
    assert s.mirror_axes == (3 if all(by_axis) else 1 if inverted else 0)
    assert s.mirror_axes in (1, 3)


@pytest.mark.parametrize("voxel", [1e-5, 1e5])
def test_any_voxel_size_is_accepted_and_scales_the_mesh(voxel):
    """The singular-affine check is relative: micrometre or kilometre voxels are not
    'singular' (an absolute determinant test refused spacing 1e-5)."""
    field = smooth_field((9, 8, 7), seed=2)
    unit = mtiso.extract(field, 0.1, scheme="24", close=True)
    scaled = mtiso.extract(field, 0.1, scheme="24", close=True,
                           affine=np.diag([voxel, voxel, voxel, 1.0]))
    np.testing.assert_array_equal(scaled.faces, unit.faces)
    np.testing.assert_allclose(scaled.vertices, unit.vertices * voxel, rtol=1e-12)
