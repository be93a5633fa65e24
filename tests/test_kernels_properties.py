"""Properties of the kernels on small random volumes, in a bounds-checked build.

Every scheme x aux x kernel dtype, C or F order, 1 to 4 cells an axis, values with ties,
NaN and infinities, open or closed: no index past an array (numba's bounds checks, under
MTISO_BOUNDSCHECK=1, raise IndexError), faces index the vertices, ``measure`` agrees with
the mesh, no face repeats a vertex, and closed surfaces are closed and consistently wound, and
2-manifold except where parts touch along points at exactly the level (or where NaN
cuts edges at their midpoints); closed surfaces are the same bytes when every cell layer
is a chunk of its own (``close`` pads a slab per chunk: its halo must hold what the
kernels read) and when the padded volume is given whole; open or closed, the chunked
extraction with one slab per cell layer (each read alone from its source, with its
halo) gives the same bytes. With a random ``mask``: the
same checks, and its triangles are among the unmasked surface's.
``test_kernels_under_bounds_checks`` runs the property in a subprocess with that build;
``benchmarks/fuzz_kernels.py`` runs it longer.
"""

import contextlib
import importlib
import os
import subprocess
import sys
import warnings
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import mtiso
from array_source import ArraySource
from mtiso.arguments import translation
from mtiso.chunked import extract_chunked
from mtiso.extract import pad_with_background
from mtiso.kernels import BOUNDSCHECK, KERNEL_DTYPES
from naive import at_level, doubled_grid, edge_uses

SCHEMES = list(mtiso.SCHEMES)
EXAMPLES = 70  # closed cases also run chunked and whole-padded, masked ones twice more


def _elements(dtype):
    """Small values (so that levels tie with them), the dtype's extremes, NaN and infinities."""
    if dtype.kind == "f":
        big = float(np.finfo(dtype).max)
        return st.one_of(st.integers(-2, 2).map(float),
                         st.floats(-3, 3, width=8 * dtype.itemsize),
                         st.sampled_from([np.nan, np.inf, -np.inf, big, -big]))
    info = np.iinfo(dtype)
    return st.one_of(st.integers(max(info.min, -2), 2), st.sampled_from([info.min, info.max]))


@st.composite
def cases(draw):
    """(volume, level, scheme, aux, close, mask)."""
    dtype = np.dtype(draw(st.sampled_from(KERNEL_DTYPES)))
    shape = draw(st.tuples(*[st.integers(2, 5)] * 3))
    volume = draw(arrays(dtype, shape, elements=_elements(dtype)))
    if draw(st.booleans()):
        volume = np.asfortranarray(volume)
    values = volume[np.isfinite(volume)].astype(np.float64)
    ties = [st.sampled_from(sorted(set(values.tolist())))] if values.size else []
    level = draw(st.one_of(*ties, st.floats(-3, 3)))
    return (volume, level, draw(st.sampled_from(SCHEMES)),
            draw(st.sampled_from(["linear", "cubic"])), draw(st.booleans()),
            draw(st.one_of(st.none(), arrays(np.bool_, shape))))


@contextlib.contextmanager
def one_layer_chunks():
    """The kernels' work split into chunks of one cell layer each."""
    module = importlib.import_module("mtiso.extract")
    saved = module._chunks
    module._chunks = lambda first, last, volume, march: [(x, x + 1) for x in range(first, last)]
    try:
        yield
    finally:
        module._chunks = saved


def check_extraction(volume, level, scheme, aux, close, mask=None):
    """Assert the kernels' properties on one case."""
    if mask is not None:
        check_masked(volume, level, scheme, aux, close, mask)
    options = dict(scheme=scheme, aux=aux, close=close)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # empty surfaces
        surface = mtiso.extract(volume, level, **options)
    measures = mtiso.measure(volume, level, **options)
    vertices, faces = surface.vertices, surface.faces
    assert np.isfinite(vertices).all()
    assert measures.faces == len(faces)
    if len(faces) == 0:
        assert len(vertices) == 0
        return
    assert faces.min() >= 0 and faces.max() < len(vertices), "a face indexes no vertex"
    assert np.unique(faces).size == len(vertices), "a vertex is on no face"
    assert ((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
            & (faces[:, 2] != faces[:, 0])).all(), "a face repeats a vertex"
    assert measures.area == pytest.approx(surface.area, rel=1e-9, abs=1e-12)
    # one slab per cell layer, each read with its halo alone: the same bytes
    chunked = extract_chunked(ArraySource(volume), level, block=1, workers=1, **options).surface
    assert chunked.faces.tobytes() == faces.tobytes()
    assert chunked.vertices.tobytes() == vertices.tobytes()
    if close:  # the signed volume of an open surface depends on the origin
        edges, counts, balance = edge_uses(faces)
        assert (balance == 0).all(), "not closed or not consistently wound"
        # parts may touch along points at the level, or pinch where NaN cuts at midpoints
        touching = edges[counts != 2]
        padded = pad_with_background(volume, level)  # index space of the padded volume
        whole = mtiso.extract(padded, level, scheme=scheme, aux=aux, affine=translation(-1.0))
        with one_layer_chunks():
            sliced = mtiso.extract(volume, level, **options)
            assert mtiso.measure(volume, level, **options).faces == len(faces)
        for other in (whole, sliced):
            assert other.faces.tobytes() == faces.tobytes()
            assert other.vertices.tobytes() == vertices.tobytes()
        # infinities, and cubic sums of finite extremes that overflow, make NaN aux values
        if np.isfinite(doubled_grid(padded, aux)).all():
            assert at_level(vertices + 1, padded, level, aux)[touching].all(), \
                "a non-manifold edge away from the points at the level"
        assert measures.volume == pytest.approx(surface.volume, rel=1e-9, abs=1e-12)


def _corner_triples(surface):
    return Counter(tuple(map(tuple, face)) for face in surface.vertices[surface.faces].tolist())


def check_masked(volume, level, scheme, aux, close, mask):
    """The masked surface: its faces index its vertices, each used, ``measure`` agrees,
    and its triangles are among the unmasked surface's."""
    options = dict(scheme=scheme, aux=aux, close=close)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # empty surfaces
        masked = mtiso.extract(volume, level, mask=mask, **options)
        whole = mtiso.extract(volume, level, **options)
    assert mtiso.measure(volume, level, mask=mask, **options).faces == len(masked.faces)
    assert np.unique(masked.faces).size == len(masked.vertices), "a vertex is on no face"
    assert not _corner_triples(masked) - _corner_triples(whole), "a triangle not in the surface"


# finite, but the cubic aux values overflow to inf and NaN: NaN cuts pinch the surface
OVERFLOW = (np.where(np.arange(8).reshape(2, 2, 2) == 7, -np.finfo(np.float64).max, 0.0),
            0.0, "12", "cubic", True)
# found by the chunked extraction's bounds-checked run: close's true background from a
# uint8 volume whose guess was widened to float64; a read past a one-layer slab without
# a halo for linear aux (the taps of the cells on its upper faces)
UINT8_TIE_5E = (np.array([[[2, 0], [0, 0]], [[0, 0], [0, 0]]], np.uint8), 0.0, "5e", "linear",
                True)
UINT8_TIE_12 = (np.zeros((2, 2, 2), np.uint8), 0.0, "12", "linear", True)
ISSUE_11 = (np.array([[[-0.67739886, np.nan], [-1.0, 0.48005384]],
                      [[0.47001874, -1.0958383], [1.6194421, 0.53025603]]], np.float32),
            0.551470671053063, "48", "cubic", True)


@pytest.mark.skipif(not BOUNDSCHECK, reason="runs in the bounds-checked build "
                                            "(test_kernels_under_bounds_checks)")
@settings(max_examples=EXAMPLES, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(cases())
@example(ISSUE_11)
@example(OVERFLOW)
@example(UINT8_TIE_5E)
@example(UINT8_TIE_12)
def test_kernel_properties(case):
    check_extraction(*case)


@pytest.mark.skipif(not BOUNDSCHECK, reason="runs in the bounds-checked build "
                                            "(test_kernels_under_bounds_checks)")
def test_the_build_checks_bounds():
    from mtiso.kernels.values import LINEAR, point_value

    # the origin a tuple, as the kernels pass it: the signature the properties compiled
    with pytest.raises(IndexError):  # the midpoint of two lattice points, from a block of one
        point_value(np.zeros((1, 1, 1)), (0, 0, 0), (4, 4, 4), 1, 0, 0, LINEAR)


def run_bounds_checked(output):
    """Run this file's tests in the bounds-checked build, in a subprocess writing to the
    open file ``output``; return its exit code. tests/conftest.py runs it beside the rest
    of the suite (tests/warm_kernels.py): compiling that build takes minutes. Without
    LLVM's optimizations (NUMBA_OPT=0) it compiles 30 % faster; the bounds checks are the
    same, and the examples are tiny."""
    env = {name: value for name, value in os.environ.items()
           if not name.startswith("PYTEST_XDIST")}
    env.update(MTISO_BOUNDSCHECK="1", NUMBA_OPT="0")
    return subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                            __file__], env=env, stdout=output, stderr=subprocess.STDOUT,
                           cwd=os.path.dirname(__file__))


@pytest.mark.skipif(BOUNDSCHECK, reason="this build is already bounds-checked")
def test_kernels_under_bounds_checks(bounds_checked_run):
    returncode, output = bounds_checked_run
    assert returncode == 0, output[-6000:]
