"""Volumes bigger than memory: :func:`extract_chunked` makes :func:`mtiso.extract`'s mesh,
byte for byte, slab by slab, on dask; :func:`measure_chunked` its volume and area.

The volume is read from storage (:mod:`mtiso.io.sources`) in slabs of cell layers along
axis 0. ``extract`` numbers the vertices by owner layer (the layer of the cell that owns
each cut edge, see :mod:`mtiso.kernels.march`), each layer in a fixed order, and the
faces by cell layer, so the whole mesh is the slabs' meshes one after the other. Two
passes over the slabs, each slab a task that reads its own layers:

1. extract: the slab's cells and one cell layer more on each side (the layer below
   holds the other triangles around the points at the level of the slab's first owner
   layer, the one above those around the next slab's first owner layer, whose vertices
   the slab's last triangles use: from them follows which of those vertices are kept
   and their ranks); the slab's own vertices and its triangles, numbered within the
   slab, are spilled to a folder beside the output, and their counts returned.
2. write: one prefix sum over the counts gives every slab its place; each slab's spill
   is renumbered and written at it (no volume read, no extraction).

Nothing global but three integers per slab, no merge by position, no sort, and the
volume is read once (its decoding is often the dearest part). A vertex that no triangle
uses is one at the level (see docs/SCHEMES.md, "Ties"). The layers a task
reads: its cells' lattice layers, one cell layer more on each side, and the halo of the
taps of the cells on its upper faces (one lattice layer below, two above), or with cubic
aux values of the cubic taps and of the curvature behind their activity bound (two
below, three above: ``mtiso.extract._Padded.HALO``).
"""

from __future__ import annotations

import math
import os
import threading
import time
import uuid
from collections import OrderedDict
from typing import NamedTuple

import numpy as np

from mtiso.arguments import check_affine, check_count, check_level
from mtiso.extract import (_NEGATED, Measures, _chunks, _kernel_aux, _march_block,
                           _Padded, _run, background_from_extremes, data_extremes)
from mtiso.schemes import AUX, canonical_scheme, scheme_tables
from mtiso.surface import Surface

DEFAULT_BLOCK = 64  # cell layers per slab
_NO_GATE = np.zeros((0, 0, 0), dtype=np.bool_)


class ChunkedResult(NamedTuple):
    """What :func:`extract_chunked` made.

    ``surface`` is the whole mesh when no ``output`` was given (None otherwise);
    ``output`` the file written. ``volume`` (signed, about the volume's centre) and
    ``area`` are summed over the slabs; ``bounds`` is (min, max) of the vertices;
    ``mesh`` (with ``topology``, else None) the topology found slab by slab (by vertex
    number, which is by position: coinciding crossings are one vertex, see
    docs/SCHEMES.md): ``boundary_edges``,
    ``nonmanifold_edges`` (misoriented ones included, as the report counts them),
    ``misoriented_edges``, ``degenerate_faces``, ``watertight``.
    """

    surface: Surface | None
    output: str | None
    vertices: int
    faces: int
    volume: float
    area: float
    bounds: tuple
    mesh: dict
    inside_points: int
    slabs: int
    timing: dict


class _Plan(NamedTuple):
    """What every task needs (pickled to dask's workers): the source, the kernels'
    level and lattice (negated for ``inside`` "below", padded for ``close``), the slabs
    (first cell layer, stop) and the numba threads per task."""

    source: object
    level: float
    below: bool
    scheme: str
    aux: str
    affine: np.ndarray
    close: bool
    background: tuple | None
    provisional: bool  # the background is a guess, to be checked against the slabs' extremes
    shape: tuple
    slabs: tuple
    run: str  # this extraction's name (see _RowEdges)
    threads: int
    degenerate_area: float  # faces of at most this area are degenerate (the report's rule)
    topology: bool  # count the slabs' defects (boundary, non-manifold edges, ...)


def extract_chunked(source, level, *, scheme="6", aux="linear", affine=None, close=False,
                    inside="above", block=DEFAULT_BLOCK, output=None, force=False, space=None,
                    client=None, workers=None, threads_per_task=None, progress=None,
                    topology=False) -> ChunkedResult:
    """:func:`mtiso.extract`'s surface of a volume read from storage a slab at a time,
    the same mesh byte for byte, never whole in memory when written to a file (the
    design: docs/CHUNKED.md).

    Parameters
    ----------
    source : Source, ndarray or path
        A volume on storage (:func:`mtiso.io.sources.open_source`: zarr, OME-Zarr,
        HDF5, NIfTI), or what ``open_source`` opens.
    level, scheme, aux, close, inside
        As :func:`mtiso.extract`.
    affine : ndarray, shape (4, 4), optional
        Index-to-world matrix; default the source's.
    block : int, optional
        Cell layers (along axis 0) per slab, the unit of work: a task holds
        ``block + 6`` layers of the volume (``block + 8`` for cubic aux values) and
        the slab's part of the mesh.
    output : str or path-like, optional
        A binary .ply or .stl file, written in place by the slabs (see
        :class:`mtiso.io.export.BlockFile`); without one the mesh is gathered in
        memory and returned as ``surface``.
    force : bool, optional
        Replace an existing ``output``.
    space : str, optional
        The world space named in the file's header (``SPACE=RAS``), as
        :func:`mtiso.io.export.save`.
    client : dask.distributed.Client, optional
        Run the tasks on its cluster (``output`` must then be on a folder its workers
        share); default dask's threaded scheduler, or one task after another without
        dask installed.
    workers : int, optional
        Threads of the threaded scheduler (default: numba's thread count).
    threads_per_task : int, optional
        numba threads each task uses (default: the cores left per worker thread, 1 on
        a cluster), so that tasks do not oversubscribe the cores.
    progress : callable, optional
        ``progress(done, total)`` after each task: the tasks done so far and all
        there are (one per slab, one more per slab to write ``output``).
    topology : bool, optional
        Also count, slab by slab, the mesh's boundary, non-manifold and misoriented
        edges and degenerate faces (``ChunkedResult.mesh``; a sort of each slab's edges:
        about as long as the extraction).

    Returns
    -------
    ChunkedResult

    Raises
    ------
    ValueError
        For what :func:`mtiso.extract` refuses, a ``block`` that is not a positive
        integer, a ``workers`` or ``threads_per_task`` that is not.
    InputError
        The source cannot be read.
    OutputError
        ``output`` cannot be written (nothing is left behind).
    EmptySurfaceError
        Nothing crosses ``level`` (nothing is written).
    """
    result, sink = _extract_chunked(source, level, scheme=scheme, aux=aux, affine=affine,
                                    close=close, inside=inside, block=block, output=output,
                                    force=force, space=space, client=client, workers=workers,
                                    threads_per_task=threads_per_task, progress=progress,
                                    topology=topology)
    if sink is not None:
        sink.commit()
    return result


def _extract_chunked(source, level, *, scheme, aux, affine, close, inside, block, output, force,
                     space, client, workers, threads_per_task, progress, topology, gather=True):
    """:func:`extract_chunked`, the file (a BlockFile, or None) left to commit (or discard);
    without ``output`` the mesh is gathered only with ``gather`` (else only measured)."""
    from mtiso.errors import EmptySurfaceError
    from mtiso.io.export import BlockFile, renumbered

    started = time.perf_counter()
    plan, source_space = _make_plan(source, level, scheme, aux, affine, close, inside, block,
                                    workers, threads_per_task, client, topology=topology)
    space = source_space if space is None else space
    n_slabs = len(plan.slabs)
    sink = BlockFile(output, force=force, space=space) if output is not None else None
    gather = gather and sink is None
    try:
        tasks = [(_extract_slab, (plan, s, sink, gather)) for s in range(n_slabs)]
        slabs = _map(tasks, client, workers, _reporter(progress, n_slabs + (sink is not None)
                                                       * n_slabs, 0))
        plan, slabs = _settle_background(plan, slabs, sink, gather, client, workers)
        timing = {"extract": time.perf_counter() - started}
        n_vertices, n_faces, inside_points = (sum(slab[k] for slab in slabs) for k in range(3))
        if n_faces == 0:
            raise EmptySurfaceError(getattr(plan.source, "path", "<array>"),
                                    f"nothing crosses level {level:g}: empty surface")
        first_vertex = np.concatenate(([0], np.cumsum([slab.vertices for slab in slabs])))
        first_face = np.concatenate(([0], np.cumsum([slab.faces for slab in slabs])))
        if sink is not None:
            sink.allocate(n_vertices, n_faces)
            tasks = [(sink.write_block, (s, int(first_vertex[s]), int(first_vertex[s + 1]),
                                         int(first_face[s]))) for s in range(n_slabs)]
            _map(tasks, client, workers, _reporter(progress, 2 * n_slabs, n_slabs))
            timing["write"] = time.perf_counter() - started - timing["extract"]
    except BaseException:
        if sink is not None:
            sink.discard()
        raise
    finally:
        _ROW_EDGES.forget(plan.run)
    surface = None
    if gather:
        surface = Surface(vertices=np.concatenate([slab.mesh[0] for slab in slabs]),
                          faces=np.concatenate([renumbered(slab.mesh[1], first_vertex[s],
                                                           first_vertex[s + 1])
                                                for s, slab in enumerate(slabs)]),
                          level=-plan.level if plan.below else plan.level,
                          scheme=plan.scheme, aux=plan.aux, affine=plan.affine,
                          closed=plan.close, space=space, inside_points=inside_points,
                          inside=inside)
    mesh = None
    if plan.topology:
        boundary, nonmanifold, misoriented, degenerate = (
            int(n) for n in np.sum([slab.defects for slab in slabs], axis=0))
        mesh = {"boundary_edges": boundary, "nonmanifold_edges": nonmanifold + misoriented,
                "misoriented_edges": misoriented, "degenerate_faces": degenerate,
                "watertight": boundary == 0 and nonmanifold + misoriented == 0}
    low = np.min([slab.bounds[0] for slab in slabs if slab.bounds is not None], axis=0)
    high = np.max([slab.bounds[1] for slab in slabs if slab.bounds is not None], axis=0)
    result = ChunkedResult(
        surface=surface, output=None if output is None else os.fspath(output),
        vertices=n_vertices, faces=n_faces,
        volume=float(sum(slab.sums[0] for slab in slabs)),
        area=float(sum(slab.sums[1] for slab in slabs)),
        bounds=(tuple(low.tolist()), tuple(high.tolist())), mesh=mesh,
        inside_points=inside_points, slabs=n_slabs, timing=timing)
    return result, sink


def _settle_background(plan, slabs, sink, gather, client, workers):
    """With a provisional background: the true one (``extract._background_below`` of the
    slabs' extremes) and the slabs extracted again where it shapes the surface (a point
    next to the padding inside), if it is not the guess; else as they are."""
    if not plan.provisional:
        return plan, slabs
    low = np.fmin.reduce([slab.padding[1][0] for slab in slabs])
    high = max(slab.padding[1][1] for slab in slabs)
    guess = plan.background
    true = background_from_extremes(_layers_dtype(plan.source, plan.below), low, high,
                                    plan.level)  # the data's type: the guess's may be wider
    plan = plan._replace(provisional=False, background=true)
    again = [s for s, slab in enumerate(slabs) if slab.padding[0]]
    if (np.dtype(true[0]), true[1]) == (np.dtype(guess[0]), guess[1]) or not again:
        return plan, slabs
    redone = _map([(_extract_slab, (plan, s, sink, gather)) for s in again], client, workers,
                  None)
    slabs = list(slabs)
    for s, slab in zip(again, redone):
        slabs[s] = slab
    return plan, slabs


def measure_chunked(source, level, *, scheme="6", aux="linear", affine=None, close=False,
                    inside="above", block=DEFAULT_BLOCK, client=None, workers=None,
                    threads_per_task=None, progress=None) -> Measures:
    """:func:`mtiso.measure` of a volume read from storage a slab at a time: the volume,
    area and triangle count of the surface, a sum over slabs (one pass, one task per
    slab, nothing but three numbers per slab kept). Parameters as
    :func:`extract_chunked`; equal to ``measure`` up to rounding."""
    plan, _ = _make_plan(source, level, scheme, aux, affine, close, inside, block, workers,
                         threads_per_task, client, guess=False)
    tasks = [(_measure_slab, (plan, s)) for s in range(len(plan.slabs))]
    try:
        sums = np.sum(_map(tasks, client, workers, _reporter(progress, len(tasks), 0)), axis=0)
    finally:
        _ROW_EDGES.forget(plan.run)
    sign = -1.0 if np.linalg.det(plan.affine[:3, :3]) < 0 else 1.0
    return Measures(volume=float(sign * sums[0] / 6.0), area=float(sums[1] / 2.0),
                    faces=int(sums[2]))


def _as_source(source):
    """A Source: ``source`` itself if it is one, else what ``open_source`` makes of it."""
    if hasattr(source, "read") and hasattr(source, "shape") and hasattr(source, "dtype"):
        return source
    from mtiso.io.sources import open_source

    return open_source(source)


def _make_plan(source, level, scheme, aux, affine, close, inside, block, workers,
               threads_per_task, client, guess=True, topology=False):
    """The validated ``_Plan`` and the source's world space; without ``guess`` the
    background of ``close`` is found first (see ``_settle_background``)."""
    from numba import get_num_threads

    source = _as_source(source)
    level = check_level(level)
    name = canonical_scheme(scheme)
    if aux not in AUX:
        raise ValueError(f"unknown aux {aux!r}; choose one of {', '.join(AUX)}")
    if inside not in ("above", "below"):
        raise ValueError(f"inside must be 'above' or 'below', got {inside!r}")
    block = check_count("block", block, default=DEFAULT_BLOCK)
    workers = check_count("workers", workers, default=get_num_threads())
    shape = tuple(int(n) for n in source.shape)
    if len(shape) != 3 or min(shape) < 2:
        raise ValueError(f"volume must be 3D with at least 2 points per axis, got shape {shape}")
    affine = check_affine(getattr(source, "affine", np.eye(4)) if affine is None else affine)
    below = inside == "below"
    level = -level if below else level
    run = uuid.uuid4().hex  # what names this run's rows of chunks in _RowEdges
    background, provisional = None, False
    chunks = getattr(source, "chunks", None)
    if close and (_cubic(name, aux) or not guess):  # cubic taps read the padding's value
        background = _background(source, below, level, _stored_block(block, chunks), run,
                                 client, workers)
    elif close:
        # with linear aux values the background matters only where a point next to the
        # padding is inside: a guess from the first layer (often holding the volume's
        # minimum: a CT's air; its row is decoded once, kept for its slab), checked after
        # the slabs are extracted (a pass over the volume saved: decoding it may cost as
        # much as extracting it)
        layers = _Layers(source, below, run)
        background = background_from_extremes(layers.dtype, *data_extremes(layers[0:1]), level)
        provisional = True
    if close:
        shape = tuple(n + 2 for n in shape)
        from mtiso.arguments import translation

        affine = affine @ translation(-1.0)
    slabs = _slabs(shape[0] - 1, block, chunks, int(bool(close)))
    default_threads = 1 if client is not None else max(
        1, get_num_threads() // min(workers, len(slabs)))
    threads = check_count("threads_per_task", threads_per_task, default=default_threads)
    from mtiso.analysis.report import degenerate_area

    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    plan = _Plan(source, np.float64(level), below, name, aux, affine, bool(close), background,
                 provisional, shape, slabs, run, threads, degenerate_area(spacing),
                 bool(topology))
    return plan, getattr(source, "space", None)


def _stored_block(block, chunks):
    """``block``, or for a source stored in chunks the multiple of their depth nearest
    it, so that slabs are whole rows of chunks."""
    depth = chunks[0] if chunks else 1
    return max(1, round(block / depth)) * depth


def _slabs(cells, block, chunks, offset):
    """(first cell layer, stop) of each slab: ``block`` layers each (see
    ``_stored_block``), starting, for a source stored in chunks, where the rows of chunks
    do (``offset``: the lattice's first layer in the source, 1 with close), so that each
    row is decoded once (``_RowEdges``)."""
    stored = bool(chunks) and chunks[0] > 1
    block = _stored_block(block, chunks)
    starts = range(offset if stored else 0, cells, block)
    bounds = sorted({0, cells, *(a for a in starts if 0 < a < cells)})
    return tuple(zip(bounds[:-1], bounds[1:]))


def _background(source, below, level, block, run, client, workers):
    """``close``'s background (``extract._background_below``), from the extremes of
    slabs of ``block`` layers."""
    n0 = source.shape[0]
    tasks = [(_slab_extremes, (source, below, run, a, min(a + block, n0)))
             for a in range(0, n0, block)]
    extremes = _map(tasks, client, workers, None)
    low = np.fmin.reduce([e[0] for e in extremes])
    high = max(e[1] for e in extremes)
    return background_from_extremes(_layers_dtype(source, below), low, high, level)


def _layers_dtype(source, below):
    dtype = np.dtype(source.dtype)
    return np.dtype(_NEGATED.get(dtype.type, dtype)) if below else dtype


class _Layers:
    """A source's layers as the kernels see them (negated for ``inside`` "below"): what
    ``extract._Padded`` pads, sliced ``layers[a:b]`` or read into place (``read_into``:
    into the padded slab itself, no copy of the slab on the way)."""

    def __init__(self, source, below, run):
        self.source, self.below, self.run = source, below, run
        self.shape = tuple(source.shape)
        self.dtype = _layers_dtype(source, below)

    def __getitem__(self, layers):
        first, stop = max(layers.start, 0), min(layers.stop, self.shape[0])
        out = np.empty((max(stop - first, 0),) + self.shape[1:], dtype=self.dtype)
        self.read_into(first, stop, out)
        return out

    def read_into(self, first, stop, out):
        """Write layers ``first..stop-1`` into ``out`` (any layout)."""
        if first < stop:
            _ROW_EDGES.read(self.source, first, stop, out, self.below, self.run)


class _RowEdges:
    """The first and last ``EDGE`` layers of the storage rows (the chunks at one place
    along axis 0) that this process decoded, kept for the neighbouring slabs: their
    halos reach a few layers into a row that is not theirs, and decoding it again for
    those (zarr decodes whole chunks) would triple the decoding of slabs one row thick.

    Slabs start at row boundaries (``_make_plan``); a read decodes the rows it covers
    beyond their edges first (publishing their edges), then takes the edges it needs:
    from the cache, else waiting for the task that decodes that row, else decoding it
    itself and keeping the whole row for the slab it belongs to (which has not started).
    An edge or row is taken once (by the one slab that needs it); at most ``KEPT`` edges
    and ``KEPT_ROWS`` rows are kept, and rows only up to ``ROW_BYTES`` (a bigger one's
    edge alone is decoded, its row decoded again by its slab: time for memory)."""

    EDGE = 5  # the halos reach 3 layers below a slab and 5 above it (cubic aux values)
    KEPT = 8
    KEPT_ROWS = 3  # close's first row (kept for slab 0), and the two rows a task that runs
    # ahead of its neighbours decodes for its halos: fewer, and a late slab 0 decodes again
    ROW_BYTES = 2**27

    def __init__(self):
        self.lock = threading.Lock()
        self.edges = OrderedDict()  # (source, row, "low" or "high") -> layers
        self.rows = OrderedDict()  # (source, row) -> a row decoded for another slab's edge
        self.decoding = {}  # (source, row) -> Event set once its edges are in

    def read(self, source, first, stop, out, negate, run):
        """Layers ``first..stop-1`` of ``source`` into ``out`` (negated if ``negate``), a
        row's part at a time; what is kept is kept for the extraction ``run`` alone (a
        file may change between two)."""
        def put(part, values, rows=slice(None)):
            place = out[part[0] - first:part[1] - first, rows]
            if negate:
                np.negative(values, out=place, dtype=out.dtype)
            else:
                place[...] = values

        depth = (getattr(source, "chunks", None) or (1,))[0]
        if depth <= 2 * self.EDGE:
            put((first, stop), source.read(first, stop))
            return
        key = (run, _source_key(source))
        n0 = source.shape[0]
        edges, decoded = [], []
        for row in range(first // depth, (stop - 1) // depth + 1):
            low, high = row * depth, min((row + 1) * depth, n0)
            part = (max(first, low), min(stop, high))
            if part[1] <= low + self.EDGE and high - low > 2 * self.EDGE:
                edges.append((row, "low", part, low))
            elif part[0] >= high - self.EDGE and high - low > 2 * self.EDGE:
                edges.append((row, "high", part, high - self.EDGE))
            else:
                decoded.append((row, part, low, high))
        for row, part, low, high in decoded:
            # only the ends of the slab's rows are a neighbour's halo: the edges between
            # them are not kept (they would push needed ones out of the cache)
            ends = {"low": row == decoded[0][0], "high": row == decoded[-1][0]}
            self._decode(source, key, row, part, low, high, put, ends)
        for row, end, part, start in edges:
            put(part, self._edge(source, key, row, end, depth)[part[0] - start:part[1] - start])

    def _decode(self, source, key, row, part, low, high, put, ends):
        """``put`` layers ``part`` of row ``row`` (``low..high-1``): of the whole row
        another slab decoded for its edge (waiting for it if that is under way), else
        decoded a chunk high along axis 1 at a time (so that no copy of the part is made
        on the way); its edges kept where ``ends`` says (``"low"``, ``"high"``: True) and
        the part holds them."""
        while True:  # the test and the claim under one lock: else two tasks decode the row
            with self.lock:
                under_way = self.decoding.get((key, row))
                if under_way is None or under_way.is_set():
                    whole = self.rows.pop((key, row), None)
                    if whole is None:
                        self.decoding[(key, row)] = done = threading.Event()
                    break
            under_way.wait()
        if whole is not None:  # its edges for the neighbours, as if decoded here
            with self.lock:
                for end, layers in (("low", whole[:self.EDGE]), ("high", whole[-self.EDGE:])):
                    if ends[end]:
                        self._keep((key, row, end), layers.copy())
            put(part, whole[part[0] - low:part[1] - low])
            return
        n1, n2 = source.shape[1:]
        edges = {end: np.empty((self.EDGE, n1, n2), dtype=source.dtype)
                 for end, held in (("low", part[0] == low), ("high", part[1] == high))
                 if held and ends[end]}
        height = source.chunks[1]
        try:
            for j in range(0, n1, height):
                rows = slice(j, min(j + height, n1))
                values = source.read(*part, rows=(rows.start, rows.stop))
                put(part, values, rows)
                for end, edge in edges.items():
                    edge[:, rows] = values[:self.EDGE] if end == "low" else values[-self.EDGE:]
            with self.lock:
                for end, edge in edges.items():
                    self._keep((key, row, end), edge)
        finally:  # a failed read too: who waits then reads the row itself
            done.set()

    def _edge(self, source, key, row, end, depth):
        while True:
            with self.lock:
                if (key, row, end) in self.edges:
                    return self.edges.pop((key, row, end))
                whole = self.rows.get((key, row))  # kept for its slab: left there
                if whole is not None:
                    return whole[:self.EDGE] if end == "low" else whole[-self.EDGE:]
                done = self.decoding.get((key, row))
                if done is None:  # nobody decodes it: this task does
                    self.decoding[(key, row)] = done = threading.Event()
                    mine = True
                else:
                    mine = False
            if not mine:
                done.wait()
                with self.lock:
                    if (key, row, end) in self.edges:
                        return self.edges.pop((key, row, end))
                    if (key, row) in self.rows:
                        continue
                    # decoded, its edge taken or evicted: decode it again
                    self.decoding.pop((key, row), None)
                continue
            low, high = row * depth, min((row + 1) * depth, source.shape[0])
            whole = (high - low) * math.prod(source.shape[1:]) * source.dtype.itemsize \
                <= self.ROW_BYTES
            try:
                if not whole:
                    return source.read(low, low + self.EDGE) if end == "low" else \
                        source.read(high - self.EDGE, high)
                values = source.read(low, high)
                with self.lock:
                    self.rows[(key, row)] = values
                    while len(self.rows) > self.KEPT_ROWS:
                        self.rows.popitem(last=False)
            finally:
                done.set()
            return values[:self.EDGE] if end == "low" else values[-self.EDGE:]

    def forget(self, run):
        """Drop what is kept for the extraction ``run`` (in this process)."""
        with self.lock:
            for kept in (self.edges, self.rows, self.decoding):
                for key in [key for key in kept if key[0][0] == run]:
                    del kept[key]

    def _keep(self, key, layers):
        self.edges[key] = layers
        while len(self.edges) > self.KEPT:
            self.edges.popitem(last=False)


def _source_key(source):
    """What names a source across the tasks of a run in a process (a pickled Source
    arrives anew in every task): its path and layout, or the object itself for an
    unnamed array."""
    path = getattr(source, "path", "<array>")
    if path.startswith("<"):
        return id(source)
    return (type(source).__name__, path, tuple(source.shape), str(source.dtype))


_ROW_EDGES = _RowEdges()


def _slab_extremes(source, below, run, first, stop):
    return data_extremes(_Layers(source, below, run)[first:stop])


def _read(plan, first, stop):
    """Lattice layers ``first..stop-1`` of the kernels' (padded) volume."""
    layers = _Layers(plan.source, plan.below, plan.run)
    if plan.close:
        return _Padded(layers, plan.level, plan.background).layers(first, stop)
    return layers[first:stop]


def _block(plan, s, wide):
    """The kernels' cell range of slab ``s`` (one cell layer more on each side if
    ``wide``) and a Lattice of every layer its kernels read."""
    from mtiso.kernels.lattice import lattice

    a, b = plan.slabs[s]
    last = plan.shape[0] - 1  # owner layers run to it (the cells to last - 1)
    lo = np.array([max(a - 1, 0) if wide else a, 0, 0], dtype=np.int64)
    hi = np.array([min(b + 1, last) if wide else b] + [n - 1 for n in plan.shape[1:]],
                  dtype=np.int64)
    # the cubic taps and the curvature behind their activity bound reach two lattice
    # layers below and three above (the halo close's padded slabs have); with linear aux
    # values a cell on the block's upper faces (a "virtual" one, owning only edges there)
    # still takes its values from its 4x4x4 taps (march._fill_cells_of), one layer below
    # and two above (the bounds-checked build found it, a read past a one-layer slab)
    halo_below, halo_above = _Padded.HALO if _cubic(plan.scheme, plan.aux) else (1, 2)
    first, stop = max(lo[0] - halo_below, 0), min(hi[0] + 1 + halo_above, plan.shape[0])
    layers = _read(plan, first, stop)
    return lo, hi, lattice(layers, origin=(first, 0, 0), shape=plan.shape), layers, first


def _cubic(scheme, aux):
    """Whether the scheme's auxiliary points get cubic values (schemes that read only
    the corners have none)."""
    return aux == "cubic" and scheme_tables(scheme).used_points.size > 8


def _padding_facts(plan, s, layers, first):
    """For ``close``'s provisional background: whether a point of the volume next to the
    padding is inside in the padded ``layers`` (from lattice layer ``first`` on: the
    background then shapes the surface there), and the extremes of slab ``s``'s own
    layers of the volume (each layer is one slab's)."""
    n = plan.shape[0]
    data = layers[:, 1:-1, 1:-1]
    ends = [x - first for x in (1, n - 2) if first <= x < first + len(layers)]
    touches = bool(any((data[x] >= plan.level).any() for x in ends) or any(
        (side >= plan.level).any() for side in (data[:, 0], data[:, -1], data[:, :, 0],
                                                data[:, :, -1])))
    a, b = plan.slabs[s]
    own = data[max(a, 1) - first:min(b + 1 if b == n - 1 else b, n - 1) - first]
    return touches, data_extremes(own) if own.size else (np.inf, -np.inf)


class _Shape(NamedTuple):  # what the kernels' callers ask of a volume: its shape and dtype
    shape: tuple
    dtype: np.dtype


def _march(plan, lo, hi, volume):
    """``extract._march_block`` on the Lattice ``volume``, no vertex dropped."""
    from mtiso.kernels import march

    t = scheme_tables(plan.scheme)
    return _march_block(march, lambda first, stop: volume, _Shape(plan.shape, plan.source.dtype),
                        plan.level, t, _kernel_aux(t, plan.aux),
                        f"scheme {plan.scheme}, aux {plan.aux}", lo, hi, plan.affine, False,
                        _NO_GATE, drop=False)


def _owned(plan, s, lo):
    """Slab ``s``'s owner layers as a range of the block from ``lo``: (first, stop)."""
    a, b = plan.slabs[s]
    last = plan.shape[0] - 1
    return a - lo[0], (b + 1 if b == last else b) - lo[0]


def _used(marched):
    """Whether each vertex of ``marched`` is used by one of its faces."""
    used = np.zeros(len(marched.vertices), dtype=np.bool_)
    used[marched.faces.ravel()] = True
    return used


class _TaskThreads:
    """numba's thread count in a task's thread (numba keeps it per thread), restored after."""

    def __init__(self, count):
        self.count = count

    def __enter__(self):
        from numba import get_num_threads, set_num_threads

        self.before = get_num_threads()
        set_num_threads(self.count)

    def __exit__(self, *_):
        from numba import set_num_threads

        set_num_threads(self.before)


class _Slab(NamedTuple):
    """What a slab's task returns: its vertex, face and inside lattice point counts, the
    sums of its triangles (signed volume about the volume's centre, area), the bounds of
    its vertices
    (None without any), its defects (boundary, non-manifold, misoriented edges,
    degenerate faces) and, when gathered, its mesh (vertices, faces numbered within the
    slab as ``BlockFile.spill`` says) and, with a provisional background, what
    ``_padding_facts`` found."""

    vertices: int
    faces: int
    inside_points: int
    sums: tuple
    bounds: tuple | None
    defects: tuple
    mesh: tuple | None
    padding: tuple | None  # with a provisional background: _padding_facts


def _extract_slab(plan, s, sink, gather):
    """Slab ``s``: extract its wide block (its cells and one cell layer more on each
    side), keep its own vertices (owner layers ``a..b-1``, those a triangle uses: the
    wide block holds every triangle around them) and its triangles, numbered within the
    slab; spilled to ``sink`` (a BlockFile, or None), returned if ``gather``, measured.

    The cell layer below is extracted only when the slab's first owner layer has points
    at the level, or for the topology (its edges' faces): else every vertex there is
    used by the slab's own triangles (a cut tet edge is in a triangle of every tet
    around it), and that layer may be a closed volume's cap, a slab's worth of triangles
    of its own."""
    from mtiso.kernels.sums import volume_and_area_about

    with _TaskThreads(plan.threads):
        lo, hi, volume, layers, first = _block(plan, s, wide=True)
        padding = _padding_facts(plan, s, layers, first) if plan.provisional else None
        del layers
        a, b = plan.slabs[s]
        wide = lo
        if not plan.topology:
            lo = np.array([a, lo[1], lo[2]], dtype=np.int64)
        marched = _march(plan, lo, hi, volume)
        if lo[0] > wide[0] and marched.counts[0, 4]:
            lo = wide
            marched = _march(plan, lo, hi, volume)
        del volume
        first, stop = _owned(plan, s, lo)
        inside_points = int(marched.counts[first:stop, 3].sum())
        if len(marched.faces) == 0:  # nor any vertex that a triangle of another slab uses
            empty = (np.empty((0, 3)), np.empty((0, 3), dtype=np.int64))
            if sink is not None:
                sink.spill(s, empty[0].reshape(0, 3, 3) if sink.kind == "stl" else empty[0],
                           empty[1])
            return _Slab(0, 0, inside_points, (0.0, 0.0), None,
                         (0, 0, 0, 0) if plan.topology else None, empty if gather else None,
                         padding)
        v0, v1 = marched.first_vertex[first], marched.first_vertex[stop]
        own = slice(marched.first_face[a - lo[0]], marched.first_face[b - lo[0]])
        faces = marched.faces[own]
        # numbers of the slab's vertices (n >= 0) and the next slab's first layer's (-1 - n)
        kind = np.int32 if len(marched.vertices) < 2**31 else np.int64  # half the spill
        number = np.full(len(marched.vertices), np.iinfo(kind).min, dtype=kind)
        used = _used(marched) if marched.counts[first:stop + 1, 4].any() else None

        def kept(start, end):  # the vertices of start..end a triangle uses (all, if no ties)
            return slice(start, end) if used is None else np.flatnonzero(used[start:end]) + start

        own_vertices = kept(v0, v1)
        vertices = marched.vertices[own_vertices]  # a view without ties
        number[own_vertices] = np.arange(len(vertices))
        if stop < len(marched.first_vertex) - 1:
            next_vertices = kept(v1, marched.first_vertex[stop + 1])
            number[next_vertices] = -1 - np.arange(len(number[next_vertices]))
        numbered = number[faces]
        if len(faces) and numbered.min() == np.iinfo(kind).min:
            raise RuntimeError(f"internal error: slab {s} has a triangle on a vertex that no "
                               f"slab numbers; please report it")
        sums = volume_and_area_about(marched.vertices, faces, _centre(plan))
        defects = _defects(marched, lo, a, b, plan.degenerate_area) if plan.topology else None
        bounds = None if len(vertices) == 0 else (vertices.min(axis=0), vertices.max(axis=0))
        if sink is not None:
            sink.spill(s, vertices if sink.kind == "ply" else marched.vertices[faces], numbered)
        return _Slab(len(vertices), len(faces), inside_points, sums, bounds, defects,
                     (vertices, numbered) if gather else None, padding)


def _centre(plan):
    """The world position of the lattice's centre: the volume sums are taken about it,
    to limit cancellation."""
    middle = (np.array(plan.shape, dtype=np.float64) - 1) / 2
    return plan.affine[:3, :3] @ middle + plan.affine[:3, 3]


def _defects(marched, lo, a, b, degenerate_area):
    """(boundary, non-manifold, misoriented edges, degenerate faces: those of at most
    ``degenerate_area``) among the edges whose
    lowest face is in cell layers ``a..b-1``: every face around such an edge lies in that
    layer or the next (the edge lies on a tet of one of them), inside the wide block, so
    each edge is counted by one slab and exactly."""
    faces = marched.faces
    if len(faces) == 0:
        return 0, 0, 0, 0
    layer = np.repeat(np.arange(len(marched.first_face) - 1),
                      np.diff(marched.first_face)) + lo[0]
    tails = faces.ravel()
    heads = faces[:, [1, 2, 0]].ravel()
    keys = np.minimum(tails, heads) * len(marched.vertices) + np.maximum(tails, heads)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    starts = np.flatnonzero(np.concatenate(([True], keys[1:] != keys[:-1])))
    around = np.diff(np.append(starts, len(keys)))
    lowest = np.minimum.reduceat(np.repeat(layer, 3)[order], starts)
    forward = np.add.reduceat((tails < heads)[order].astype(np.int64), starts)
    counted = (lowest >= a) & (lowest < b)
    p, q, r = (marched.vertices[faces[:, k]] for k in range(3))
    own = (layer >= a) & (layer < b)
    areas = 0.5 * np.linalg.norm(np.cross(q - p, r - p), axis=1)
    degenerate = np.count_nonzero(own & (areas <= degenerate_area))
    return (int(np.count_nonzero(counted & (around == 1))),
            int(np.count_nonzero(counted & (around > 2))),
            int(np.count_nonzero(counted & (around == 2) & (forward != 1))), int(degenerate))


def _measure_slab(plan, s):
    """(6 x signed volume, 2 x area, triangles) of slab ``s``'s cells, about the centre
    of the volume's first cell, as ``measure`` sums them."""
    from mtiso.kernels import march

    with _TaskThreads(plan.threads):
        a, b = plan.slabs[s]
        _, hi, volume, _, _ = _block(plan, s, wide=False)
        t = scheme_tables(plan.scheme)
        linear = np.ascontiguousarray(plan.affine[:3, :3])
        metric = np.ascontiguousarray(linear.T @ linear)
        lo = np.zeros(3, dtype=np.int64)  # the whole volume's: rows and origin as measure's
        sums = np.zeros((b, 3))
        _run(_chunks(a, b, _Shape(plan.shape, None), march),
             lambda x, y: march.measure_layers(volume, plan.level, _kernel_aux(t, plan.aux),
                                               lo, hi, x, y, t, _NO_GATE, linear, metric, sums))
        return tuple(sums[a:].sum(axis=0))


def _reporter(progress, total, done):
    """``progress`` told (done, total) after each task, counting from ``done``."""
    if progress is None:
        return None
    count = [done]

    def tell():
        count[0] += 1
        progress(count[0], total)
    return tell


def _map(tasks, client, workers, tell):
    """``[function(*args) for function, args in tasks]``: on ``client``'s cluster, on
    dask's threaded scheduler, or (without dask) one after another; ``tell()`` after each."""
    if client is not None:
        from distributed import as_completed

        futures = [client.submit(function, *args, pure=False) for function, args in tasks]
        for future in as_completed(futures):
            future.result()  # a task's error, raised here
            if tell is not None:
                tell()
        return client.gather(futures)
    try:
        import dask
    except ImportError:
        results = []
        for function, args in tasks:
            results.append(function(*args))
            if tell is not None:
                tell()
        return results
    from dask.callbacks import Callback

    class _Tell(Callback):
        def _posttask(self, key, result, dsk, state, worker_id):
            if tell is not None and key in wanted:
                tell()

    # dask's threaded scheduler starts independent tasks in the reverse order of their keys'
    # names: named so, they start in slab order, as _RowEdges wants (neighbours at once)
    run = uuid.uuid4().hex
    delayed = [dask.delayed(function, pure=False)(
        *args, dask_key_name=f"mtiso-{run}-{len(tasks) - 1 - n:09d}")
        for n, (function, args) in enumerate(tasks)]
    wanted = {d.key for d in delayed}
    with _Tell():
        return list(dask.compute(*delayed, scheduler="threads", num_workers=workers))


__all__ = ["extract_chunked", "measure_chunked", "ChunkedResult", "DEFAULT_BLOCK"]
