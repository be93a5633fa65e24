"""extract(), extract_block() and measure(): validation, padding, kernel dispatch, world
mapping and winding."""

from __future__ import annotations

import itertools
import math
import os
import time
import warnings
from typing import NamedTuple

import numpy as np

from mtiso.arguments import (check_affine, check_count, check_level, check_mask, check_volume,
                             spacing_affine, translation, unpack_volume)
from mtiso.schemes import AUX, canonical_scheme, scheme_tables
from mtiso.surface import Surface

_AUX_CODE = {"linear": 0, "cubic": 1}


def extract(volume, level, *, scheme="6", aux="linear", spacing=(1.0, 1.0, 1.0), affine=None,
            close=False, inside="above", mask=None, step_size=1, normals=False,
            refine=False) -> Surface:
    """Extract the isosurface ``volume == level`` by marching tetrahedra.

    Parameters
    ----------
    volume : Volume or ndarray, shape (n0, n1, n2)
        A :class:`~mtiso.Volume` (its affine and space are used), or the scalar values
        on the lattice, each axis at least 2 long. uint8, int16,
        uint16, int32, float32 and float64 are read in place, in C or F order;
        other numeric dtypes are converted first. NaN counts as outside (an edge
        from an inside value to NaN is cut at its midpoint).
    level : float
        Iso-level. Inside is ``value >= level``.
    scheme : str, optional
        Tetrahedronization: ``"5e"`` (alias ``"5"``), ``"5o"``, ``"6"``, ``"12"``,
        ``"24a"``, ``"24"`` (alias ``"24b"``) or ``"48"``; see ``mtiso.SCHEMES``.
    aux : {"linear", "cubic"}, optional
        How values at auxiliary points (edge midpoints, face and body centres) are
        made: the paper's linear means, or separable Catmull-Rom midpoints.
    spacing : sequence of 3 float, optional
        Voxel size along each axis; ignored when ``affine`` is given or ``volume`` is a
        Volume.
    affine : ndarray, shape (4, 4), optional
        Index-to-world matrix (not with a Volume, which has its own). With a negative
        determinant the winding is flipped so that normals still point outward in
        world space.
    close : bool, optional
        Close surfaces that leave the volume, as if the volume were padded with one
        layer of background: its minimum if that is below ``level``, else a value as
        far below ``level`` as the data reach above it (at least 1).
    inside : {"above", "below"}, optional
        Which side of ``level`` is inside: ``value >= level`` (default), or ``value <=
        level`` (negative statistical maps, CT air), the surface then wound outward
        around the low values. "below" extracts the negated volume at ``-level`` (a
        copy of the volume, in a signed type wide enough for integers).
    mask : ndarray or Volume, shape (n0, n1, n2), optional
        Mesh only the cells whose 8 corners are all in the mask (nonzero), as
        scikit-image's ``marching_cubes(mask=...)`` does: where the interface is known
        to lie, or to leave out a region. The surface ends, open, where the mask cuts
        it (so its ``volume`` encloses nothing meaningful there); values outside the
        mask are still read (auxiliary points, normals). With ``close`` the padding
        counts as in the mask.
    step_size : int, optional
        Use every ``step_size``-th lattice point along each axis (from the first), as
        scikit-image's ``marching_cubes(step_size=...)``: a coarser, quicker surface for
        previews of big volumes, about ``step_size**2`` times fewer triangles. Points
        past the last step are left out.
    normals : bool, optional
        Also give each vertex the outward unit normal of the data (minus the gradient
        for ``inside`` "above": central differences at the lattice points, trilinearly
        interpolated at the vertex and mapped to the world, as VTK and scikit-image
        compute them; the padding included with ``close``): ``Surface.normals``.
    refine : bool, optional
        Move each vertex along its tet edge to where the tricubic (Catmull-Rom)
        reconstruction of the samples crosses the level (:mod:`mtiso.refine`): the same
        triangles, closer to the true surface (about half the volume error on spheres,
        at every scheme). ``Surface.refined`` says so.

    Returns
    -------
    Surface
        Welded mesh: one vertex per cut tetrahedron edge, shared by all its
        triangles, except that crossings lying on a point whose value equals
        ``level`` are that point's one vertex (no zero-area triangles: see
        docs/SCHEMES.md, "Ties"); triangles counter-clockwise seen from outside; in
        the Volume's space. Empty (with a warning) when nothing crosses ``level``.

    Raises
    ------
    ValueError
        For a volume that is not 3D or smaller than 2x2x2, a non-finite level, an
        unknown scheme, aux or inside, bad spacing, a bad affine, an affine given
        with a Volume, a mask of another shape, or a step_size that is not a positive
        integer or leaves fewer than 2 points along an axis.
    """
    volume, affine, space = unpack_volume(volume, affine)
    given_shape = np.shape(volume)
    volume, level, name, affine = _prepare(volume, level, scheme, aux, spacing, affine, close,
                                           inside, step_size)
    gate = _cell_gate(_stepped_mask(mask, given_shape, step_size), volume)
    shape = np.array(volume.shape, dtype=np.int64)
    vertices, faces, edge_ids, n_inside = _extract_block(volume, level, name, aux,
                                                         np.zeros(3, np.int64), shape - 1,
                                                         affine, with_edge_ids=refine, gate=gate)
    if len(faces) == 0:
        data = volume.volume if isinstance(volume, _Padded) else volume  # the caller's range
        message = _empty_message(data, level)
        if gate.size and n_inside and not gate.all():
            message = f"empty surface: no cell inside the mask crosses level {level:g}"
        warnings.warn(message, UserWarning, stacklevel=2)
    if refine or normals:  # they read the padding too: a padded copy
        volume = _dense(volume)
    if refine and len(faces):
        from mtiso.refine import refine_vertices

        refine_vertices(volume, level, edge_ids, name, vertices, affine)
    vertex_normals = None
    if normals:
        from mtiso.analysis.normals import gradient_normals

        vertex_normals = gradient_normals(volume, affine, vertices)  # the negated for "below"
    level = -level if inside == "below" else level  # the caller's
    return Surface(vertices=vertices, faces=faces, level=level, scheme=name, aux=aux,
                   affine=affine, closed=bool(close), space=space, inside_points=n_inside,
                   inside=inside, normals=vertex_normals, refined=bool(refine))


def extract_block(volume, level, lo, hi, *, scheme="6", aux="linear", spacing=(1.0, 1.0, 1.0),
                  affine=None) -> Surface:
    """The part of :func:`extract`'s surface in the cells ``lo <= cell < hi``, with the
    global identity of each vertex, so that blocks join into the whole surface.

    Cell ``(i, j, k)`` is the cube between lattice points ``(i, j, k)`` and
    ``(i + 1, j + 1, k + 1)``. Values at auxiliary points are made from the whole
    ``volume``, so a block's vertices and triangles are exactly those of the whole
    surface there, bit for bit, and a vertex on a face two blocks share is the same
    vertex, with the same id, in both.

    Parameters
    ----------
    volume : Volume or ndarray, shape (n0, n1, n2)
        As :func:`extract`.
    level : float
        As :func:`extract`.
    lo, hi : sequence of 3 int
        The block's first cell and the cell past its last, per axis:
        ``0 <= lo < hi <= n - 1``.
    scheme, aux, spacing, affine
        As :func:`extract` (there is no ``close``: pad the whole volume instead).

    Returns
    -------
    Surface
        The block's welded mesh, as :func:`extract` makes it, with ``edge_ids``: vertex
        ``v`` lies on the lattice edge numbered ``edge_ids[v] >= 0``, or is the point at
        the level numbered ``-1 - edge_ids[v]``; the numbers depend only on the volume's
        shape, not on the block. Joining blocks by these ids gives the whole surface.
        Empty, without a warning, when nothing crosses ``level`` in the block.

    Raises
    ------
    ValueError
        For what :func:`extract` refuses, and for ``lo``/``hi`` that are not 3 integers
        each or not a non-empty block of the volume's cells.
    """
    volume, affine, space = unpack_volume(volume, affine)
    volume, level, name, affine = _prepare(volume, level, scheme, aux, spacing, affine, False)
    lo, hi = _check_block(lo, hi, volume.shape)
    vertices, faces, edge_ids, _ = _extract_block(volume, level, name, aux, lo, hi, affine)
    return Surface(vertices=vertices, faces=faces, level=level, scheme=name, aux=aux,
                   affine=affine, space=space, edge_ids=edge_ids)


def _check_block(lo, hi, shape):
    """``lo`` and ``hi`` as int64 arrays, checked to bound a non-empty block of cells."""
    bounds = []
    for label, value in (("lo", lo), ("hi", hi)):
        values = np.asarray(value)
        if values.shape != (3,) or not (values.dtype.kind in "iu" or (
                values.dtype.kind == "f" and np.all(values == np.round(values)))):
            raise ValueError(f"{label} must be 3 integers, got {value!r}")
        bounds.append(values.astype(np.int64))
    lo, hi = bounds
    cells = np.array(shape, dtype=np.int64) - 1
    if not (np.all(0 <= lo) and np.all(lo < hi) and np.all(hi <= cells)):
        raise ValueError(f"lo and hi must satisfy 0 <= lo < hi <= {tuple(cells.tolist())} "
                         f"(the cells per axis), got lo {tuple(lo.tolist())}, "
                         f"hi {tuple(hi.tolist())}")
    return lo, hi


class Measures(NamedTuple):
    """What :func:`measure` returns: the surface's enclosed volume, area and triangle count."""

    volume: float
    area: float
    faces: int


def measure(volume, level, *, scheme="6", aux="linear", spacing=(1.0, 1.0, 1.0), affine=None,
            close=False, inside="above", mask=None, step_size=1) -> Measures:
    """Volume and area of the isosurface :func:`extract` would give, without building it.

    Takes the same arguments as :func:`extract` and walks the same triangles, but keeps
    only their sums, so it needs no memory for the mesh and runs several times faster:
    for studies and calibrations that need the numbers, not the mesh. Equal to
    ``extract(...).volume`` and ``.area`` up to rounding.

    Returns
    -------
    Measures
        ``(volume, area, faces)`` in world units; ``volume`` is the signed enclosed
        volume (meaningful for a closed surface), ``faces`` the number of triangles.
        An empty surface measures ``(0.0, 0.0, 0)``, without a warning.
    """
    from mtiso.kernels import march

    volume, affine, _ = unpack_volume(volume, affine)
    given_shape = np.shape(volume)
    volume, level, name, affine = _prepare(volume, level, scheme, aux, spacing, affine, close,
                                           inside, step_size)
    gate = _cell_gate(_stepped_mask(mask, given_shape, step_size), volume)
    t = scheme_tables(name)
    lo = np.zeros(3, dtype=np.int64)
    hi = np.array(volume.shape, dtype=np.int64) - 1
    linear = np.ascontiguousarray(affine[:3, :3])
    lattice_of = _chunk_lattices(volume)

    sums = np.zeros((hi[0], 3))
    # always compiled: studies and calibrations measure many volumes
    _run(_chunks(0, int(hi[0]), volume, march), lambda a, b: march.measure_layers(
        lattice_of(a, b), level, _kernel_aux(t, aux), lo, hi, a, b, t, gate, linear,
        np.ascontiguousarray(linear.T @ linear), sums))
    six_volume, twice_area, faces = sums.sum(axis=0)
    sign = -1.0 if np.linalg.det(linear) < 0 else 1.0
    return Measures(volume=float(sign * six_volume / 6.0), area=float(twice_area / 2.0),
                    faces=int(faces))


def _extract_block(volume, level, scheme, aux, lo, hi, affine, *, with_edge_ids=True,
                   gate=None):
    """Vertices, faces and global edge ids of the cells ``lo <= cell < hi`` of ``volume``,
    and the number of lattice points ``lo <= point <= hi`` at or above ``level``, for
    validated input (``extract_block`` is the public door).

    Values at auxiliary points use the whole array, so a block of a bigger volume
    yields exactly that region's part of the whole surface. Vertex ``v`` lies on
    lattice edge ``edge_ids[v]`` (or, if negative, is the point at the level that
    ``emit_layers`` numbers so), an identity that is the same from every block, so
    blocks join by matching ids on their shared faces. Without ``with_edge_ids`` the
    ids are not made (an empty array), saving 8 bytes a vertex. ``gate``: the cells that
    make triangles (``_cell_gate``; None: all).
    """
    gate = _cell_gate(None, volume) if gate is None else gate
    t = scheme_tables(scheme)
    lo = np.ascontiguousarray(lo, dtype=np.int64)
    hi = np.ascontiguousarray(hi, dtype=np.int64)
    lattice_of = _chunk_lattices(volume)
    # a float64 (numba's type for a Python float too): numpy would compare float32 values
    # with a Python float in float32, and the interpreted kernels would see other ties
    level = np.float64(level)
    marched = _with_kernels(_work(int(np.prod(hi - lo)), t, aux), lambda march: _march_block(
        march, lattice_of, volume, level, t, _kernel_aux(t, aux),
        f"scheme {scheme}, aux {aux}", lo, hi, affine, with_edge_ids, gate))
    return marched.vertices, marched.faces, marched.edge_ids, int(marched.counts[:, 3].sum())


class _Marched(NamedTuple):
    """What ``_march_block`` makes: the mesh, the count pass's ``counts`` per owner layer
    (``march.count_layers``: vertices, triangles, active cells, inside lattice points,
    points at the level), and where each owner layer's vertices (``first_vertex[i -
    lo0]``) and each cell layer's faces (``first_face[i - lo0]``) start, before any
    unused vertex is dropped."""

    vertices: np.ndarray
    faces: np.ndarray
    edge_ids: np.ndarray
    counts: np.ndarray
    first_vertex: np.ndarray
    first_face: np.ndarray


def _march_block(march, lattice_of, volume, level, t, code, what, lo, hi, affine, with_edge_ids,
                 gate, drop=True):
    """``_extract_block``'s work with the kernels of ``march`` (compiled or interpreted);
    without ``drop`` the vertices no face uses are kept (``mtiso.chunked`` decides over
    a wider block which of them another block's faces use)."""
    from mtiso.kernels.march import EMIT_PROBLEMS

    chunks = _chunks(int(lo[0]), int(hi[0]), volume, march)

    counts = np.zeros((hi[0] - lo[0] + 1, 5), dtype=np.int64)
    owner_chunks = chunks[:-1] + [(chunks[-1][0], chunks[-1][1] + 1)]  # layer hi0 owns edges too
    found = _run(owner_chunks, lambda a, b: march.count_layers(
        lattice_of(a, b), level, code, lo, hi, a, b, t, gate, counts))
    cells = np.concatenate([chunk_cells for chunk_cells, _ in found])
    cases = np.concatenate([chunk_cases for _, chunk_cases in found])
    first_cell = np.concatenate(([0], np.cumsum(counts[:, 2])))

    first_vertex = np.concatenate(([0], np.cumsum(counts[:, 0])))
    first_face = np.concatenate(([0], np.cumsum(counts[:-1, 1])))
    faces = np.empty((first_face[-1], 3), dtype=np.int64)
    n_vertices = first_vertex[-1] if len(faces) else 0  # points at the level, all unused
    vertices = np.empty((n_vertices, 3), dtype=np.float64)
    edge_ids = np.empty(n_vertices if with_edge_ids else 0, dtype=np.int64)
    if len(faces):
        a3 = affine[:3, :3]
        affine3 = np.ascontiguousarray(affine[:3])
        metric = np.ascontiguousarray(a3.T @ a3)
        flip = int(np.linalg.det(a3) < 0)
        max_active = int(counts[:, 2].max())
        problems = _run(chunks, lambda a, b: march.emit_layers(
            lattice_of(a, b), level, code, lo, hi, a, b, t, gate, cells, cases, first_cell,
            first_vertex, first_face, max_active, vertices, edge_ids, faces, affine3, metric,
            flip))
        for problem, layer in problems:
            if problem:
                raise RuntimeError(f"internal error in the kernels ({what}, {volume.dtype}): "
                                   f"{EMIT_PROBLEMS[problem]} in "
                                   f"layer {layer}; please report it")
        # points at the level that no triangle ended up using; crossings only masked cells use
        if drop and (counts[:, 4].any() or gate.size):
            kept = march.drop_unused_vertices(vertices, faces, edge_ids)
            vertices, edge_ids = vertices[:kept], edge_ids[:kept if with_edge_ids else 0]
    return _Marched(vertices, faces, edge_ids, counts, first_vertex, first_face)


def _kernel_aux(tables, aux):
    """The kernels' aux code; None for schemes that read only the corners (no aux points
    to make: the kernels then look cells up by corner case, and compile quicker)."""
    return None if tables.used_points.size == 8 else _AUX_CODE[aux]


# the work (see _work) up to which a first run interprets the kernels rather than compiling
# them: about 2.5 s interpreted (the README's quick start is 217,000: 1.3 s), against about
# a minute for compiling them (benchmarks/bench_coldstart.py)
_INTERPRET_UP_TO = 400_000
# seconds of interpreted kernels after which a process compiles them (a batch of many small
# volumes): a first run loses at most this much to interpreting
_INTERPRET_SECONDS = 10.0
_interpreted_seconds = [0.0]


def _work(cells, tables, aux):
    """The interpreted kernels' time for ``cells`` cells, in units of about 6 us: a cell
    costs about 5 tets' worth of activity scan, and cubic auxiliary points triple it."""
    cubic = aux == "cubic" and tables.used_points.size > 8
    return cells * (5 + len(tables.tets[0])) * (3 if cubic else 1)


def _with_kernels(work, run):
    """``run(march)`` with the compiled kernels, or with their plain-Python form when they
    are not compiled yet (nor in numba's cache), the work is small enough that
    interpreting it is quicker than compiling, and this process has not interpreted for
    long. ``MTISO_INTERPRET`` in the environment overrides the choice, for tests and
    debugging: ``1`` always interprets, ``0`` never."""
    from mtiso.kernels import NotCompiled, cached_only, interpreted, march

    def interpret():
        start = time.perf_counter()
        try:
            with np.errstate(all="ignore"):  # numpy's scalars warn where numba's do not
                return run(interpreted(march))
        finally:
            _interpreted_seconds[0] += time.perf_counter() - start

    choice = os.environ.get("MTISO_INTERPRET", "")
    if choice == "1":
        return interpret()
    if (choice == "0" or work > _INTERPRET_UP_TO
            or _interpreted_seconds[0] > _INTERPRET_SECONDS):
        return run(march)
    try:
        with cached_only():
            return run(march)
    except NotCompiled:
        return interpret()


def _chunks(first, last, volume, march):
    """Split cell layers ``first..last-1`` for the threads, and so that ``close``'s padded
    slabs stay small with one thread too; the output does not depend on it (one chunk for
    the interpreted kernels, which hold the GIL)."""
    from numba import get_num_threads

    from mtiso.kernels import march as compiled

    layer_cells = volume.shape[1] * volume.shape[2]
    small = march is not compiled or (last - first) * layer_cells < 100_000
    n_chunks = 1 if small else 4 * max(get_num_threads(), 2)
    n_chunks = max(1, min(n_chunks, last - first))
    bounds = np.linspace(first, last, n_chunks + 1).round().astype(int)
    return list(zip(bounds[:-1], bounds[1:]))


def _run(chunks, work):
    """``[work(start, stop) for each chunk]``, on threads when there are several chunks."""
    if len(chunks) == 1:
        return [work(*chunks[0])]
    from concurrent.futures import ThreadPoolExecutor
    from numba import get_num_threads

    with ThreadPoolExecutor(max_workers=get_num_threads()) as pool:
        return [future.result() for future in [pool.submit(work, a, b) for a, b in chunks]]


def _prepare(volume, level, scheme, aux, spacing, affine, close, inside="above", step_size=1):
    """Validated (volume, level, canonical scheme, affine), every ``step_size``-th point
    kept along each axis, negated for ``inside`` "below", padded for ``close`` (a
    ``_Padded``)."""
    volume = check_volume(volume)
    level = check_level(level)
    step_size = check_count("step_size", step_size)
    if step_size > 1:
        if min(volume.shape) <= step_size:
            raise ValueError(f"step_size {step_size} leaves fewer than 2 points along an "
                             f"axis of the volume's shape {volume.shape}")
        volume = np.ascontiguousarray(volume[::step_size, ::step_size, ::step_size])
    if inside not in ("above", "below"):
        raise ValueError(f"inside must be 'above' or 'below', got {inside!r}")
    if inside == "below":
        volume, level = np.negative(volume, dtype=_NEGATED.get(volume.dtype.type,
                                                               volume.dtype)), -level
    name = canonical_scheme(scheme)
    if aux not in AUX:
        raise ValueError(f"unknown aux {aux!r}; choose one of {', '.join(AUX)}")
    affine = check_affine(affine) if affine is not None else spacing_affine(spacing)
    if step_size > 1:
        affine = affine @ np.diag([step_size] * 3 + [1.0])
    if close:  # the padded volume's index 0 is index -1 of the user's
        volume = _Padded(volume, level)
        affine = affine @ translation(-1.0)
    return volume, level, name, affine


# a signed kernel dtype that holds every negated value of an integer dtype
_NEGATED = {np.uint8: np.int16, np.uint16: np.int32, np.int16: np.int32, np.int32: np.float64}


def _background_below(volume, level):
    """A value of the volume's dtype (or a wider one) below ``level``: its minimum if that is."""
    low = _nanmin(volume)
    high = None if low < level else _finite_max(volume)  # only then needed
    return background_from_extremes(volume.dtype, low, high, level)


def data_extremes(values):
    """(NaN-ignoring minimum, largest finite value or -inf) of an array: what
    ``close`` needs of a volume to choose its background; a slab's extremes combine
    with ``min`` and ``max`` into the volume's."""
    return _nanmin(values), _finite_max(values)


def _nanmin(values):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN volumes
        return np.nanmin(values)


def _finite_max(values):
    """The largest finite value, or -inf; a slab at a time, so that the finite values'
    copy stays small beside the volume."""
    if values.dtype.kind != "f":
        return values.max()
    largest = -np.inf
    step = max(1, 2**22 // max(1, values[0].size))
    for first in range(0, len(values), step):
        part = values[first:first + step]
        part = part[np.isfinite(part)]
        if part.size:
            largest = max(largest, part.max())
    return largest


def background_from_extremes(dtype, low, high, level):
    """``close``'s background for a volume of ``dtype`` whose ``data_extremes`` are
    ``(low, high)`` (``high`` may be None if ``low < level``): (its dtype, or a wider
    one; a value of it below ``level``)."""
    dtype = np.dtype(dtype)
    if low < level:
        return dtype, low
    if dtype.kind == "f":
        # as far below as the data reach above: a value just below the level would put
        # the crossings from above it on the padding, at t = 1 after rounding
        reach = float(max(high, level)) - level
        below = max(level - max(reach, 1.0), -np.finfo(np.float64).max)
        if below >= level:  # a level at the bottom of float64
            below = np.nextafter(level, -np.inf)
        with np.errstate(over="ignore"):
            narrow = dtype.type(below)
        if np.isfinite(narrow) and narrow < level:
            return dtype, narrow
        return np.dtype(np.float64), below
    below = math.ceil(level) - 1
    if below >= np.iinfo(dtype).min:
        return dtype, below
    return np.dtype(np.float64), float(below)


def pad_with_background(volume, level):
    """The volume that ``close=True`` meshes: ``volume`` with one layer of background
    around it, a value below ``level`` (the volume's minimum if that is below it).

    Parameters
    ----------
    volume : ndarray, shape (n0, n1, n2)
        A validated kernel volume.
    level : float

    Returns
    -------
    ndarray, shape (n0 + 2, n1 + 2, n2 + 2)
        In the volume's order; its dtype, or a wider one that holds the background.
        Its index ``(1, 1, 1)`` is the volume's ``(0, 0, 0)``.
    """
    padded = _Padded(volume, level)
    order = "F" if volume.flags.f_contiguous and not volume.flags.c_contiguous else "C"
    return padded.layers(0, padded.shape[0], order)


class _Padded:
    """What ``close=True`` meshes (``pad_with_background``), made for the kernels a slab
    of layers at a time, as each chunk of layers needs it: a whole padded copy would add
    the input's size to the command's peak memory."""

    # lattice layers a chunk of cell layers reads beyond its own: the cubic taps and their
    # curvature reach two layers below its first and three above its last
    HALO = (2, 3)

    def __init__(self, volume, level, background=None):
        """``volume``: an array, or anything with ``shape`` and slices of layers
        (``volume[a:b]``, or ``volume.read_into(a, b, out)``) whose ``background``
        (``_background_below``'s answer) is given."""
        self.volume, self.level = volume, level
        self.dtype, self.background = (_background_below(volume, level) if background is None
                                       else background)
        self.shape = tuple(n + 2 for n in volume.shape)

    def layers(self, first, stop, order="C"):
        """Layers ``first..stop-1`` of the padded volume."""
        n0, n1, n2 = self.volume.shape
        out = np.empty((stop - first, n1 + 2, n2 + 2), dtype=self.dtype, order=order)
        a, b = max(first, 1) - first, min(stop, n0 + 1) - first  # the layers of the volume
        if hasattr(self.volume, "read_into"):  # layers on storage (mtiso.chunked), put in place
            self.volume.read_into(first + a - 1, first + b - 1, out[a:b, 1:-1, 1:-1])
        else:
            out[a:b, 1:-1, 1:-1] = self.volume[first + a - 1:first + b - 1]
        # only the border: filling it all first would double the cost
        out[:a] = out[b:] = self.background
        out[a:b, [0, -1]] = self.background
        out[a:b, 1:-1, [0, -1]] = self.background
        return out

    def lattice(self, first, stop):
        """The kernels' Lattice for a chunk of cell layers ``first..stop-1``: the slab of
        layers it reads."""
        from mtiso.kernels.lattice import lattice

        a = max(first - self.HALO[0], 0)
        b = min(stop + self.HALO[1], self.shape[0])
        return lattice(self.layers(a, b), origin=(a, 0, 0), shape=self.shape)


def _stepped_mask(mask, shape, step_size):
    """``mask`` (None, or checked against the volume's ``shape``) at the points ``_prepare``
    keeps for ``step_size``."""
    if mask is None or step_size == 1:
        return mask
    return check_mask(mask, shape)[::step_size, ::step_size, ::step_size]


def _cell_gate(mask, volume):
    """The kernels' ``gate`` (``march._meshed``) for the prepared ``volume``: empty without
    a mask, else whether each cell's 8 corners are all in ``mask`` (the padding of a
    ``_Padded`` volume counts as in it)."""
    if mask is None:
        return np.zeros((0, 0, 0), dtype=np.bool_)
    padded = isinstance(volume, _Padded)
    inside = check_mask(mask, volume.volume.shape if padded else volume.shape)
    if padded:
        inside = np.pad(inside, 1, constant_values=True)
    n0, n1, n2 = inside.shape
    gate = inside[:-1, :-1, :-1].copy()
    for x, y, z in itertools.product((0, 1), repeat=3):
        gate &= inside[x:n0 - 1 + x, y:n1 - 1 + y, z:n2 - 1 + z]
    return gate


def _dense(volume):
    """``volume`` as an array (a ``_Padded`` one copied whole)."""
    if isinstance(volume, _Padded):
        return pad_with_background(volume.volume, volume.level)
    return volume


def _chunk_lattices(volume):
    """``(first, stop) -> Lattice`` for the chunks of cell layers of ``volume``: an array
    (one Lattice for all), or a ``_Padded`` one, made slab by slab."""
    if isinstance(volume, _Padded):
        return volume.lattice
    from mtiso.kernels.lattice import lattice

    whole = lattice(volume)
    return lambda first, stop: whole


def _empty_message(volume, level):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        low, high = np.nanmin(volume), np.nanmax(volume)
    if np.isnan(low):
        return "empty surface: the volume holds only NaN"
    return (f"empty surface: nothing crosses level {level:g} "
            f"(data range {float(low):g} to {float(high):g})")
