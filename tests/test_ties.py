"""Ties (issue 13): levels equal to values of the data give no zero-area triangles, and
the mesh stays closed after a reader merges vertices at equal positions.

Everything is checked against references built here from the scheme's tets alone
(tests/naive.py's doubled lattice, no kernel code): the volume and area of the
per-tet linear interpolant, and, for every edge between two tet points at the level,
how many faces the spec puts on it (a genuine touch of two inside parts along a line
puts 4 or more; everywhere else an edge is in exactly 2 faces).
"""

import functools
import itertools
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import mtiso
from mtiso import SCHEMES
from mtiso.extract import pad_with_background
from naive import doubled_grid, enclosed_volume

SCHEME_NAMES = list(SCHEMES)
CASES = list(itertools.product(SCHEME_NAMES, ("linear", "cubic")))
# volumes and areas are sums of a few thousand tet terms, each exact to rounding:
# 1e-9 relative leaves room for the summation order and nothing else
REL = 1e-9
ABS = 1e-9  # index units: the volumes here are 1 to 1000
# the tet edges, each with the tet's two other points
EDGE_PAIRS = [((a, b), tuple(c for c in range(4) if c not in (a, b)))
              for a, b in itertools.combinations(range(4), 2)]


# --- references from the scheme's tets --------------------------------------------------

@functools.lru_cache(maxsize=16)
def all_tets(shape, scheme):
    """Every tet of every cell of a volume of ``shape``: doubled-lattice points, (n, 4, 3)."""
    cells = np.stack(np.meshgrid(*[np.arange(n - 1) for n in shape], indexing="ij"),
                     -1).reshape(-1, 3)
    parity = cells.sum(axis=1) % 2
    parts = []
    for p in (0, 1):
        tets = np.asarray(SCHEMES[scheme].tet_points(p), dtype=np.int64)
        parts.append((2 * cells[parity == p][:, None, None, :] + tets[None]).reshape(-1, 4, 3))
    tets = np.concatenate(parts)
    tets.flags.writeable = False  # shared between calls
    return tets


def _cut(pa, pb, fa, fb, level):
    """The spec's crossing, from the inside endpoint ``a``; NaN ``b``: the midpoint."""
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (level - fa) / (fb - fa)
    t = np.where((t >= 0) & (t <= 1), t, 0.5)
    return pa + t[:, None] * (pb - pa)


def _tet_volume(p0, p1, p2, p3):
    return np.abs(np.einsum("ij,ij->i", p1 - p0, np.cross(p2 - p0, p3 - p0))) / 6.0


def _triangle_area(a, b, c):
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


class Reference:
    """The tets of ``volume`` (already padded when the mesh is closed) and what the spec
    says about them: enclosed volume, area, and faces at each edge between level points."""

    def __init__(self, volume, level, scheme, aux):
        self.level = level
        self.grid = doubled_grid(volume, aux)
        self.tets = all_tets(tuple(np.shape(volume)), scheme)
        self.values = self.grid[self.tets[..., 0], self.tets[..., 1], self.tets[..., 2]]
        self.is_point = np.zeros(self.grid.shape, bool)  # doubled points that are tet corners
        self.is_point[self.tets[..., 0], self.tets[..., 1], self.tets[..., 2]] = True

    def flat(self, doubled):
        return np.ravel_multi_index(tuple(np.moveaxis(doubled, -1, 0)), self.grid.shape)

    def measures(self):
        """(volume low, volume high, area low, area high): the spec splits a cut quad along
        its shorter diagonal; a quad made non-planar by a NaN midpoint with diagonals of
        equal length may go either way, and widens the interval by what that changes."""
        level, inside = self.level, self.values >= self.level
        k = inside.sum(axis=1)
        points = self.tets / 2.0
        whole = _tet_volume(*(points[:, m] for m in range(4)))
        full = whole[k == 4].sum()
        cut_tets = (k > 0) & (k < 4)
        inside, k, whole = inside[cut_tets], k[cut_tets], whole[cut_tets]
        order = np.argsort(~inside, axis=1, kind="stable")  # inside points first
        p = np.take_along_axis(points[cut_tets], order[..., None], axis=1)
        f = np.take_along_axis(self.values[cut_tets], order, axis=1)

        def cut(sel, a, b):
            return _cut(p[sel, a], p[sel, b], f[sel, a], f[sel, b], level)

        one, three, two = k == 1, k == 3, k == 2
        corners = [cut(one, 0, m) for m in (1, 2, 3)]
        v, a = _tet_volume(p[one, 0], *corners).sum(), _triangle_area(*corners).sum()
        corners = [cut(three, m, 3) for m in (0, 1, 2)]
        v += (whole[three] - _tet_volume(p[three, 3], *corners)).sum()
        a += _triangle_area(*corners).sum()
        pa, pb = p[two, 0], p[two, 1]
        ac, ad, bc, bd = cut(two, 0, 2), cut(two, 0, 3), cut(two, 1, 2), cut(two, 1, 3)
        # the prism (a, ac, ad)-(b, bc, bd) in 3 tets whose quad diagonal is ad-bc, or ac-bd
        v1 = _tet_volume(pa, ac, ad, pb) + _tet_volume(ac, ad, pb, bc) + _tet_volume(ad, pb, bc, bd)
        v2 = _tet_volume(pa, ad, ac, pb) + _tet_volume(ad, ac, pb, bd) + _tet_volume(ac, pb, bd, bc)
        a1 = _triangle_area(ac, ad, bc) + _triangle_area(ad, bd, bc)
        a2 = _triangle_area(ac, ad, bd) + _triangle_area(ac, bd, bc)
        l1, l2 = ((ad - bc) ** 2).sum(axis=1), ((ac - bd) ** 2).sum(axis=1)
        tied = np.abs(l1 - l2) <= 1e-12 * np.maximum(l1, l2)
        first = (l1 < l2) & ~tied
        second = (l2 < l1) & ~tied
        v += v1[first].sum() + v2[second].sum()
        a += a1[first].sum() + a2[second].sum()
        v_tied, a_tied = np.stack([v1, v2])[:, tied], np.stack([a1, a2])[:, tied]
        return (full + v + v_tied.min(axis=0).sum(), full + v + v_tied.max(axis=0).sum(),
                a + a_tied.min(axis=0).sum(), a + a_tied.max(axis=0).sum())

    def level_edge_faces(self):
        """{flat key of a tet edge with both ends at the level: faces the spec puts on it}.

        In tet (p, q, r, s) with p, q at the level, the edge pq is a side of the tet's
        triangle when one of r, s is inside and the other below (triangle p q cut(r, s),
        or p q r when r is at the level too), or when one is below and the other NaN
        (the quad p, mid(p s), mid(q s), q); two below: its polygon collapses to pq
        (nothing), two inside or inside and NaN: pq is not on its polygon.
        """
        level, f = self.level, self.values
        n = self.grid.size
        keys, emits = [], []
        for (a, b), (c, d) in EDGE_PAIRS:
            both = (f[:, a] == level) & (f[:, b] == level)
            fc, fd = f[both, c], f[both, d]
            in_c, in_d = fc >= level, fd >= level
            below_c, below_d = fc < level, fd < level
            nan_c, nan_d = np.isnan(fc), np.isnan(fd)
            emits.append((in_c & below_d) | (below_c & in_d) | (below_c & nan_d)
                         | (nan_c & below_d))
            ka, kb = self.flat(self.tets[both, a]), self.flat(self.tets[both, b])
            keys.append(np.minimum(ka, kb) * n + np.maximum(ka, kb))
        keys, emits = np.concatenate(keys), np.concatenate(emits)
        unique, inverse = np.unique(keys, return_inverse=True)
        counts = np.bincount(inverse.reshape(-1), weights=emits, minlength=len(unique))
        return dict(zip(unique.tolist(), counts.astype(int).tolist()))

    def nan_midpoint_keys(self):
        """Keys (in quarter-cell units) of the midpoints of tet edges from an inside point to
        NaN: where a NaN cut lies."""
        f, keys = self.values, []
        for (a, b), _ in EDGE_PAIRS:
            cut = ((np.isnan(f[:, a]) & (f[:, b] >= self.level))
                   | (np.isnan(f[:, b]) & (f[:, a] >= self.level)))
            quarter = self.tets[cut, a] + self.tets[cut, b]
            keys.append(np.ravel_multi_index(tuple(quarter.T), 2 * np.array(self.grid.shape)))
        return np.unique(np.concatenate(keys))

    def quarter_keys(self, positions):
        """Keys of ``positions`` (index space of the volume given) in quarter-cell units."""
        quarter = 4.0 * positions
        keys = np.full(len(positions), -1, dtype=np.int64)
        on = ((quarter == np.round(quarter)).all(axis=1) & (quarter >= 0).all(axis=1)
              & (quarter < 2 * np.array(self.grid.shape)).all(axis=1))
        keys[on] = np.ravel_multi_index(tuple(quarter[on].astype(np.int64).T),
                                        2 * np.array(self.grid.shape))
        return keys

    def level_point_keys(self, positions):
        """Flat doubled-lattice key of each position that is a tet point at the level, else -1
        (``positions`` in the index space of the volume given)."""
        doubled = 2.0 * positions
        keys = np.full(len(positions), -1, dtype=np.int64)
        on = ((doubled == np.round(doubled)).all(axis=1) & (doubled >= 0).all(axis=1)
              & (doubled < np.array(self.grid.shape)).all(axis=1))
        g = doubled[on].astype(np.int64)
        at_level = self.is_point[g[:, 0], g[:, 1], g[:, 2]] & (
            self.grid[g[:, 0], g[:, 1], g[:, 2]] == self.level)
        keys[np.flatnonzero(on)[at_level]] = self.flat(g[at_level])
        return keys


# --- mesh properties, computed from the mesh alone -------------------------------------

def degenerate_faces(vertices, faces):
    """Faces with two corners at one position or with zero area."""
    corners = vertices[faces]
    same = ((corners[:, 0] == corners[:, 1]).all(axis=1)
            | (corners[:, 1] == corners[:, 2]).all(axis=1)
            | (corners[:, 2] == corners[:, 0]).all(axis=1))
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    return int(np.count_nonzero(same | ~(normal != 0).any(axis=1)))


def merge_by_position(vertices, faces):
    """What an STL reader makes of the mesh: (unique positions, faces indexing them)."""
    positions, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return positions, inverse.reshape(-1)[faces]


def edge_face_counts(faces):
    """(undirected edges (e, 2), faces on each, winding balanced): balanced when each
    edge is used as often in one direction as in the other (consistent winding)."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    m = int(faces.max()) + 1
    forward = np.sort(directed[:, 0] * m + directed[:, 1])
    backward = np.sort(directed[:, 1] * m + directed[:, 0])
    undirected = directed.min(axis=1) * m + directed.max(axis=1)
    keys, counts = np.unique(undirected, return_counts=True)
    edges = np.stack([keys // m, keys % m], axis=1)
    return edges, counts, bool(np.array_equal(forward, backward))


def check_tie_mesh(surface, volume, level, scheme, aux):
    """Assert everything issue 13 asks of ``surface``, extracted with ``close=True``;
    return the number of genuine non-manifold edges (inside parts touching along a line
    at the level: their faces are those the spec puts there, checked here)."""
    padded = pad_with_background(np.asarray(volume), level)
    ref = Reference(padded, level, scheme, aux)
    vertices, faces = surface.vertices, surface.faces
    assert len(faces) > 0
    assert degenerate_faces(vertices, faces) == 0, (
        f"{degenerate_faces(vertices, faces)} of {len(faces)} faces are degenerate")
    assert np.unique(faces).size == len(vertices), "a vertex is on no face"
    positions, merged = merge_by_position(vertices, faces)
    assert len(positions) == len(vertices), (
        f"{len(vertices) - len(positions)} vertices repeat a position")

    edges, counts, balanced = edge_face_counts(merged)
    assert balanced, "winding is not consistent after merging by position"
    keys = ref.level_point_keys(positions + 1.0)  # close=True: padded index = world + 1
    ka, kb = keys[edges[:, 0]], keys[edges[:, 1]]
    level_edge = (ka >= 0) & (kb >= 0)
    # a NaN endpoint cuts at the midpoint whatever the values: next to level points the
    # tets on both sides of a face (p, mid, q) can both emit it, a zero-thickness sheet
    # whose edges may be in 4 faces; balanced winding above still holds there
    nan_cut = np.isin(ref.quarter_keys(positions + 1.0), ref.nan_midpoint_keys())
    exempt = level_edge | nan_cut[edges[:, 0]] | nan_cut[edges[:, 1]]
    assert (counts[~exempt] == 2).all(), (
        f"{np.count_nonzero(counts[~exempt] != 2)} edges off the level points are not "
        f"in exactly 2 faces")
    n = ref.grid.size
    found = dict(zip((np.minimum(ka, kb) * n + np.maximum(ka, kb))[level_edge].tolist(),
                     counts[level_edge].tolist()))
    expected = {key: c for key, c in ref.level_edge_faces().items() if c}
    assert found == expected, "faces on the edges between level points differ from the spec"

    v_low, v_high, a_low, a_high = ref.measures()
    # ABS: a level at the maximum leaves only zero-thickness sheets, enclosing 0 (their
    # cancelling cones leave ~1e-15)
    assert v_low * (1 - REL) - ABS <= surface.volume <= v_high * (1 + REL) + ABS
    assert a_low * (1 - REL) <= surface.area <= a_high * (1 + REL)
    measures = mtiso.measure(volume, level, scheme=scheme, aux=aux, close=True)
    assert measures.faces == len(faces)
    assert measures.volume == pytest.approx(surface.volume, rel=REL, abs=ABS)
    assert measures.area == pytest.approx(surface.area, rel=REL)
    return int(np.count_nonzero(counts > 2))


# --- inputs with ties -------------------------------------------------------------------

def random_ints(seed=7, shape=(7, 6, 8), high=4):
    return np.random.default_rng(seed).integers(0, high, size=shape).astype(np.uint8)


def grid_points(shape):
    return np.stack(np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij"), -1)


def ball_mask(shape=(10, 9, 10), centre=(4.0, 4.0, 5.0), radius=3.3):
    return (np.linalg.norm(grid_points(shape) - centre, axis=-1) <= radius).astype(np.uint8)


def label_map(shape=(10, 9, 9), seed=3):
    """Background 0 and labels 1..3 filling a ball by nearest seed: regions that touch."""
    grid = grid_points(shape)
    centre = (np.array(shape) - 1) / 2
    seeds = centre + np.random.default_rng(seed).uniform(-2.5, 2.5, size=(3, 3))
    nearest = np.linalg.norm(grid[..., None, :] - seeds, axis=-1).argmin(axis=-1)
    inside = np.linalg.norm(grid - centre, axis=-1) <= 3.8
    return np.where(inside, nearest + 1, 0).astype(np.int16)


def lattice_sphere(radius=5, n=13):
    """r - |x - c| with c a lattice point: (5, 0, 0), (3, 4, 0), ... lie at the level 0."""
    c = (n - 1) // 2
    return radius - np.linalg.norm(grid_points((n, n, n)) - c, axis=-1)


# ties at lattice points (ints, labels, sphere), or at aux points only (masks at 0.5)
INPUTS = {
    "random-ints": lambda: [(random_ints(), lv) for lv in (1.0, 2.0, 3.0)],
    "random-binary": lambda: [(random_ints(seed=5, high=2), 0.5)],
    "ball-mask": lambda: [(ball_mask(), 0.5)],
    "label-map": lambda: [(label_map(), lv) for lv in (1.0, 2.0, 3.0)],
    "lattice-sphere": lambda: [(lattice_sphere(), 0.0)],
}


@pytest.mark.parametrize("kind", list(INPUTS))
@pytest.mark.parametrize("scheme,aux", CASES)
def test_ties_give_no_degenerate_faces_and_close_after_merging(scheme, aux, kind):
    for volume, level in INPUTS[kind]():
        assert (volume == level).any() or kind in ("random-binary", "ball-mask")
        surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, close=True)
        check_tie_mesh(surface, volume, level, scheme, aux)


@pytest.mark.parametrize("scheme,aux", [("5o", "linear"), ("24", "cubic"), ("48", "linear")])
def test_the_reference_volume_is_naive_enclosed_volume(scheme, aux):
    """The vectorized per-tet reference here is tests/naive.py's oracle."""
    small_mask = ball_mask(shape=(7, 6, 7), centre=(3, 2.5, 3), radius=2.4)
    for volume, level in ((random_ints(shape=(5, 6, 4)), 2.0), (small_mask, 0.5)):
        padded = pad_with_background(volume, level)
        low, high, _, _ = Reference(padded, level, scheme, aux).measures()
        assert low == high
        assert low == pytest.approx(enclosed_volume(padded, level, scheme, aux), rel=REL)


@pytest.mark.parametrize("corner", [(2, 2, 2), (0, 0, 0)])
@pytest.mark.parametrize("scheme,aux", CASES)
def test_a_lone_point_at_the_level_leaves_an_empty_surface(scheme, aux, corner):
    """Only one value reaches the level (inside the volume, or at its corner, next to the
    padding of close=True), and the aux values around it stay below: every polygon
    collapses onto the point, so there is no triangle and no vertex."""
    volume = np.zeros((5, 4, 6), np.int16)
    volume[corner] = 1
    padded = pad_with_background(volume, 1.0)
    low, high, _, area = Reference(padded, 1.0, scheme, aux).measures()
    assert low == high == area == 0.0
    with pytest.warns(UserWarning, match="empty surface"):
        surface = mtiso.extract(volume, 1.0, scheme=scheme, aux=aux, close=True)
    assert surface.faces.shape == (0, 3) and surface.vertices.shape == (0, 3)
    assert mtiso.measure(volume, 1.0, scheme=scheme, aux=aux, close=True) == (0.0, 0.0, 0)


# --- a genuine touch: two boxes meeting along a line at the level -----------------------

def touching_boxes():
    """Level 1: values 2 in two boxes that face each other across a line of values 1
    (x = y = 4, z = 1..5), 0 elsewhere; the boxes are diagonal neighbours of the line."""
    volume = np.zeros((9, 9, 7), np.int16)
    volume[4, 4, 1:6] = 1
    volume[5:7, 5:7, 1:6] = 2
    volume[2:4, 2:4, 1:6] = 2
    return volume


@pytest.mark.parametrize("scheme,aux", CASES)
def test_boxes_touching_along_a_line_keep_exactly_those_non_manifold_edges(scheme, aux):
    volume = touching_boxes()
    surface = mtiso.extract(volume, 1.0, scheme=scheme, aux=aux, close=True)
    touching = check_tie_mesh(surface, volume, 1.0, scheme, aux)
    positions, merged = merge_by_position(surface.vertices, surface.faces)
    edges, counts, _ = edge_face_counts(merged)
    on_line = (positions[edges][:, :, :2] == 4).all(axis=(1, 2))
    assert on_line[counts > 2].all(), "a non-manifold edge off the touching line"
    if scheme == "6":
        # Kuhn tets: in the cells on the boxes' side, the tets (0,0,0)->+z->+x|+y->(1,1,1)
        # put a face on the line's segment, 2 per box; the two other cells' tets around
        # it hold only the line (nothing): each of the 4 segments is in 4 faces
        assert touching == 4
        assert sorted(counts[counts > 2].tolist()) == [4] * 4
        z = np.sort(positions[edges[counts > 2]][:, :, 2], axis=1)
        assert sorted(map(tuple, z.tolist())) == [(1, 2), (2, 3), (3, 4), (4, 5)]


# --- STL round trip ---------------------------------------------------------------------

def _round_trip(surface, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    from mtiso.io.export import save

    path = tmp_path / "mesh.stl"
    save(surface, path)
    mesh = trimesh.load(path)  # process=True: merges vertices at equal positions
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert len(mesh.faces) == len(surface.faces)
    assert len(mesh.vertices) == len(surface.vertices)  # no two vertices at one position
    assert degenerate_faces(surface.vertices, surface.faces) == 0
    # STL stores float32 coordinates: a relative error of ~6e-8 per coordinate, a few
    # times that in the volume
    assert mesh.volume == pytest.approx(surface.volume, rel=1e-6)


def test_stl_round_trip_of_the_quick_start_sphere(tmp_path):
    volume = mtiso.load("phantom:sphere:radius=10")
    surface = mtiso.extract(volume, 0.0)  # the quick start's defaults
    assert np.count_nonzero(volume.data == 0.0) > 0  # it has ties
    _round_trip(surface, tmp_path)


def test_stl_round_trip_of_a_binary_mask_with_scheme_24(tmp_path):
    mask = ball_mask(shape=(20, 22, 21), centre=(9.5, 10.0, 10.2), radius=7.4)
    surface = mtiso.extract(mask, 0.5, scheme="24", close=True)
    _round_trip(surface, tmp_path)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_close_at_the_minimum_of_a_float_volume_keeps_crossings_off_the_padding(dtype):
    """At a level equal to a float volume's minimum, close=True pads with the next float
    below the level: a crossing from a value well above it must still lie strictly
    inside its edge, not round onto the padding point (where the crossings of the
    point's other edges would land too: one position, many vertices)."""
    volume = random_ints(seed=2, shape=(5, 4, 6), high=3).astype(dtype)
    surface = mtiso.extract(volume, float(volume.min()), scheme="6", close=True)
    # the padding points are at index -1 and n; every crossing is between them and the data
    on_padding = ((surface.vertices == -1) | (surface.vertices == volume.shape)).any(axis=1)
    assert not on_padding.any(), f"{np.count_nonzero(on_padding)} vertices on padding points"


# --- random ties: a property ------------------------------------------------------------

DTYPES = [np.uint8, np.int16, np.uint16, np.int32, np.float32, np.float64]


@st.composite
def tie_volumes(draw):
    """(volume, level, scheme, aux): few distinct values (ties everywhere), the level one
    of them, NaN sprinkled in float volumes."""
    dtype = np.dtype(draw(st.sampled_from(DTYPES)))
    shape = draw(st.tuples(*[st.integers(2, 12)] * 3))
    low = 0 if dtype.kind == "u" else -2
    palette = draw(st.lists(st.integers(low, low + 5), min_size=1, max_size=4, unique=True))
    if dtype.kind == "f" and draw(st.booleans()):
        palette = [v / 2 for v in palette]  # halves: ties at aux points of other values
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    volume = rng.choice(np.array(palette, dtype=dtype), size=shape)
    if dtype.kind == "f":
        volume[rng.random(shape) < draw(st.sampled_from([0.0, 0.05, 0.2]))] = np.nan
    if draw(st.booleans()):
        volume = np.asfortranarray(volume)
    present = sorted(set(volume[np.isfinite(volume)].astype(float).tolist()))
    if dtype.kind == "f":  # the minimum of a float volume: test_close_at_the_minimum_...
        present = present[1:]
    assume(present)
    level = draw(st.sampled_from(present))
    return volume, level, draw(st.sampled_from(SCHEME_NAMES)), draw(st.sampled_from(["linear",
                                                                                      "cubic"]))


@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(tie_volumes())
def test_random_ties_close_after_merging_and_match_the_reference(case):
    volume, level, scheme, aux = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # empty: only points at the level inside
        surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, close=True)
    if surface.is_empty:  # every polygon collapsed: nothing encloses or covers anything
        assert surface.vertices.shape == (0, 3), "vertices of an empty surface"
        padded = pad_with_background(volume, level)
        low, high, area_low, area_high = Reference(padded, level, scheme, aux).measures()
        assert abs(low) <= ABS and abs(high) <= ABS and area_high <= ABS
        assert mtiso.measure(volume, level, scheme=scheme, aux=aux, close=True).faces == 0
        return
    check_tie_mesh(surface, volume, level, scheme, aux)


# --- determinism ------------------------------------------------------------------------

def tie_field(shape, seed):
    """Rounded smooth bumps: large surfaces through many level-valued voxels."""
    grid = grid_points(shape)
    rng = np.random.default_rng(seed)
    field = np.zeros(shape)
    for _ in range(6):
        centre = rng.uniform(0, np.array(shape) - 1)
        width = rng.uniform(3.0, 8.0)
        field += rng.uniform(-1, 1) * np.exp(-((grid - centre) ** 2).sum(-1) / (2 * width**2))
    return np.round(field * 6).astype(np.int16)


def _same_bytes(first, second):
    assert first.vertices.tobytes() == second.vertices.tobytes()
    assert first.faces.tobytes() == second.faces.tobytes()


@pytest.mark.parametrize("scheme,aux", [("6", "linear"), ("48", "cubic")])
def test_ties_give_the_same_bytes_for_one_or_two_threads(scheme, aux):
    import numba

    field = tie_field((60, 40, 45), seed=4)  # over 100k cells: split between threads
    mask = (field > 0).astype(np.uint8)
    before = numba.get_num_threads()
    for volume, level in ((field, float(np.median(field))), (mask, 0.5)):
        assert level in field or volume is mask
        meshes = []
        try:
            for threads in (1, 2):
                numba.set_num_threads(threads)
                meshes.append(mtiso.extract(volume, level, scheme=scheme, aux=aux, close=True))
        finally:
            numba.set_num_threads(before)
        assert len(meshes[0].faces) > 1000
        _same_bytes(*meshes)


@pytest.mark.parametrize("scheme,aux", CASES)
def test_ties_give_the_same_bytes_in_c_and_fortran_order(scheme, aux):
    field = tie_field((70, 20, 21), seed=6)  # over 32 layers: the flag columns refill
    for volume, level in ((field, float(np.median(field))), ((field > 0).astype(np.uint8), 0.5)):
        c_mesh, f_mesh = (mtiso.extract(v, level, scheme=scheme, aux=aux, close=True)
                          for v in (np.ascontiguousarray(volume), np.asfortranarray(volume)))
        assert len(c_mesh.faces) > 500
        _same_bytes(c_mesh, f_mesh)


def oriented(triangles):
    """Triangles (of ids) rotated to start at their least corner, sorted: a face set."""
    shift = triangles.argmin(axis=1)[:, None]
    rotated = np.take_along_axis(triangles, (shift + np.arange(3)) % 3, axis=1)
    return rotated[np.lexsort(rotated.T[::-1])]


@pytest.mark.parametrize("scheme,aux", [("5e", "linear"), ("12", "linear"), ("24", "cubic"),
                                        ("48", "cubic"), ("24a", "linear")])
def test_ties_blocks_join_by_ids(scheme, aux):
    """Points at the level are vertices of their own; blocks still join by matching ids,
    one position per id, to the whole volume's triangles."""
    for volume, level in ((random_ints(seed=8, shape=(11, 12, 13), high=3), 1.0),
                          (ball_mask(shape=(11, 12, 13), centre=(5, 6, 6), radius=4.2), 0.5)):
        shape = np.array(volume.shape) - 1
        whole = mtiso.extract_block(volume, level, (0, 0, 0), shape, scheme=scheme, aux=aux)
        whole_vertices, whole_faces, whole_ids = whole.vertices, whole.faces, whole.edge_ids
        assert len(np.unique(whole_ids)) == len(whole_vertices)
        assert degenerate_faces(whole_vertices, whole_faces) == 0
        cuts = [(0, 5, shape[0]), (0, 4, shape[1]), (0, 7, shape[2])]  # 8 blocks
        joined, ids, vertices = [], [], []
        for corner in itertools.product((0, 1), repeat=3):
            lo = [cuts[axis][c] for axis, c in enumerate(corner)]
            hi = [cuts[axis][c + 1] for axis, c in enumerate(corner)]
            block = mtiso.extract_block(volume, level, lo, hi, scheme=scheme, aux=aux)
            block_vertices, faces, block_ids = block.vertices, block.faces, block.edge_ids
            assert len(np.unique(block_ids)) == len(block_vertices)
            assert np.unique(faces).size == len(block_vertices)
            joined.append(block_ids[faces])
            ids.append(block_ids)
            vertices.append(block_vertices)
        ids, vertices = np.concatenate(ids), np.concatenate(vertices)
        # one position per id, from every block that has it
        unique, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
        np.testing.assert_array_equal(vertices, vertices[first][inverse.reshape(-1)])
        # the same oriented triangles, each once: as id triples rotated to start at the least
        np.testing.assert_array_equal(oriented(np.concatenate(joined)),
                                      oriented(whole_ids[whole_faces]))
        np.testing.assert_array_equal(vertices[first][np.searchsorted(unique, whole_ids)],
                                      whole_vertices)
        assert set(unique.tolist()) == set(whole_ids.tolist())
        # and points at the level on the cuts are among them, one vertex from both sides
        shared = unique[np.bincount(inverse.reshape(-1)) > 1]
        doubled = 2 * vertices[first][np.searchsorted(unique, shared)]
        on_point = (doubled == np.round(doubled)).all(axis=1)
        g = doubled[on_point].astype(np.int64)
        grid = doubled_grid(volume, aux)
        assert (grid[g[:, 0], g[:, 1], g[:, 2]] == level).any()
