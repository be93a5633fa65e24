"""Generic marching-tetrahedra kernels driven by a scheme's tables.

Two passes over layers of cells along axis 0 (as in VTK's flying edges):

1. ``count_layers``: per owner layer, the cut edges it owns, the triangles its
   cells emit and its active cells. Prefix sums give every layer a fixed place in
   the output.
2. ``emit_layers``: a chunk of layers keeps the vertex ids of two owner layers;
   each layer's cut edges are numbered in (j, k, slot) order (cells with points at
   the level after the others), so ids (and bytes) do not depend on how the layers
   are split between threads.

``measure_layers`` walks the same triangles and only sums their volume and area.
One per-cell walker (``_cell_triangles``) serves both, so they cannot disagree.
All release the GIL, so the caller runs chunks on threads. They take a scheme's
tables as one object, ``tables`` (``mtiso.schemes.tables.SchemeTables``), and assume
validated input: the ``Lattice`` of a volume (``mtiso.kernels.lattice``: one build serves every
dtype and order), and a cell range
``lo <= cell < hi`` inside it (owner cells run to ``hi`` inclusive; those at ``hi``
only own edges on the range's upper faces).
"""

import numpy as np
from mtiso.kernels import jit
from mtiso.kernels.lattice import (F32, F64, I16, U8, U16, corners, flag_columns, flag_layer,
                                   gather, read)

from mtiso.kernels.values import CUBIC, point_value

_JIT = dict(cache=True, nogil=True)
# local point u = 9 p0 + 3 p1 + p2 -> (p0, p1, p2): a lookup is 13 % faster than // and %
_COORDS = np.array([[u // 9, u // 3 % 3, u % 3] for u in range(27)], dtype=np.int64)
_ALL_INSIDE = np.uint64(0xFFFF_FFFF_FFFF_FFFF)  # 8 cells of corner case 255
# per virtual-axes mask (bit 2 axis 0): bit u set where local point u exists in such a cell
# (coordinate 0 along its virtual axes); the values of the others are not filled
_REAL_POINTS = np.array([sum(1 << u for u in range(27)
                             if all(not virtual >> (2 - axis) & 1 or _COORDS[u, axis] == 0
                                    for axis in range(3)))
                         for virtual in range(8)], dtype=np.int64)
_FLAG_LAYERS = 32  # lattice layers whose inside flags a Fortran-ordered volume keeps at once
_FILL_ROWS = 128  # cells whose values count and measure fill at once (27 KB: stays in cache)
# the case count_layers lists a cell with points at the level by (a case no cell is listed by
# otherwise: all outside), so that emit_layers takes the slow path only there
TIE_CASE = 0
# what emit_layers reports when it disagrees with count_layers (a bug, never the input's fault)
VERTEX_COUNT, FACE_COUNT, MISSING_VERTEX = 1, 2, 3
EMIT_PROBLEMS = {VERTEX_COUNT: "emit found a different number of cut edges than count",
                 FACE_COUNT: "emit found a different number of triangles than count",
                 MISSING_VERTEX: "a triangle uses a vertex whose owner cell did not make it"}


@jit(**_JIT)
def _window(c, n, real):
    """Lattice indices a cubic tap around owner coordinate ``c`` can reach on an axis."""
    if real:
        return max(c - 1, 0), min(c + 2, n - 1)
    return c, c


@jit(**_JIT)
def layer_activity(vol, level, aux, i, lo, hi, active, owns_level, inside, flags, flags_base,
                   scratch, ring_layers, cells, cases):
    """List the owner cells of layer i that may hold cut edges or own a point at the level.

    Returns their number n and the number of inside points of lattice layer i (in
    the range); ``cells[:n]`` are ``(j - lo1) * m2 + (k - lo2)`` in
    increasing order, ``m2 = hi2 - lo2 + 1``, and ``cases[:n]`` their corner cases
    (bit x + 2y + 4z set where corner (x, y, z) is inside; virtual axes repeat the face).

    With linear aux a cell is active iff its corners (those inside the range) are not
    all on one side, or they are all inside and the corner it owns (its lowest) equals
    the level: linear aux values are means of means of corners and never leave their
    range, even rounded, so a point the cell owns can be at the level while all its
    corners are inside only if the corners it is the mean of, that corner among them,
    are. With cubic aux a cell whose corners agree is still active when its taps could
    overshoot (see ``_cubic_activity``); such a cell's case is 1, a marker, so callers
    that read cases must not ask for cubic aux. Schemes that read only the corners pass
    ``aux`` None: numba then compiles none of the code for auxiliary points (a smaller
    build, quicker to compile). ``active`` and ``owns_level`` are (m1, m2 rounded up to a
    multiple of 8) uint8 work arrays, zero in the padding, and ``inside`` an (n1, n2)
    one, left holding ``flag_layer``'s bits for layer i (inside and at the level, at
    lattice layers i and i + 1); ``scratch`` (7, n1, n2) float64 and ``ring_layers``
    (4,) int64 (initially -1) carry cubic curvature from layer to layer. For a volume
    stored along axis 0 first (Fortran order) ``flags`` (n1, n2, B) uint8 keeps the
    flags of B lattice layers from ``flags_base[0]`` on (initially -B); otherwise it is
    (0, 0, 0).
    """
    lo1, hi1, lo2, hi2 = lo[1], hi[1], lo[2], hi[2]
    top = i + 1 if i < hi[0] else i  # a virtual layer counts its one lattice layer twice
    width = hi2 - lo2 + 1
    n_inside = 0
    level_here = False  # whether a point of lattice layer i or top is at the level
    if flags.shape[2]:
        base = flags_base[0]
        if top >= base + flags.shape[2] or i < base:
            _fill_flags(vol, level, i, lo, hi, flags)
            base = flags_base[0] = i
        for j in range(lo1, hi1 + 1):
            row = inside[j, lo2:hi2 + 1]
            layer_flags = flags[j, lo2:hi2 + 1]
            for k in range(width):
                below = layer_flags[k, i - base]
                above = layer_flags[k, top - base]
                row[k] = (below & 1) | (above & 1) << 1 | (below & 2) << 1 | (above & 2) << 2
                n_inside += int(row[k] & 1)  # int: as in lattice._flag_layer
                level_here |= row[k] > 3
    else:
        n_inside, level_here = flag_layer(vol, i, top, lo, hi, level, inside)
    m2 = hi2 - lo2
    for j in range(lo1, hi1 + 1):  # zero-based loops over slices vectorize
        a = inside[j, lo2:hi2 + 1]
        b = inside[j + 1, lo2:hi2 + 1] if j < hi1 else a
        row = active[j - lo1]
        for k in range(m2):
            row[k] = (a[k] & 3) | (b[k] & 3) << 2 | (a[k + 1] & 3) << 4 | (b[k + 1] & 3) << 6
        row[m2] = (a[m2] & 3) | (b[m2] & 3) << 2 | (a[m2] & 3) << 4 | (b[m2] & 3) << 6
    # where no point of the layers is at the level (most data) no cell owns one; a loop of
    # its own, so that the one above still vectorizes
    if level_here:
        for j in range(lo1, hi1 + 1):
            a = inside[j, lo2:hi2 + 1]
            owned = owns_level[j - lo1]
            for k in range(m2 + 1):  # with the virtual column
                owned[k] = a[k] >> 2 & 1
    if aux is not None:  # a test on the argument itself: numba drops the branch for None
        if aux == CUBIC:
            _cubic_activity(vol, level, i, lo, hi, active, scratch, ring_layers)
    # list the mixed cases, skipping 8 agreeing cells (zero padding included) at a time
    words = active.view(np.uint64)
    owned_words = owns_level.view(np.uint64)
    n = 0
    for j in range(active.shape[0]):
        for w in range(words.shape[1]):
            word = words[j, w]
            if word == 0 or (word == _ALL_INSIDE and not (level_here and owned_words[j, w])):
                continue
            for k in range(8 * w, min(8 * w + 8, width)):
                case = active[j, k]
                if case != 0 and (case != 255 or (level_here and owns_level[j, k])):
                    cells[n] = j * width + k
                    cases[n] = case
                    n += 1
    return n, n_inside, level_here


@jit(**_JIT)
def _fill_flags(vol, level, first, lo, hi, flags):
    """``flags[j, k, x - first]`` = vol[x, j, k] >= level for the lattice layers x from
    ``first`` on that ``flags`` holds (and the range reaches). Reads a Fortran-ordered
    volume along its contiguous axis: one layer at a time would read a cache line per
    voxel, and a layer of lines does not stay in cache for the next one."""
    flag_columns(vol, first, min(first + flags.shape[2], hi[0] + 1), lo, hi, level, flags)


@jit(inline="always")
def _curvature_scratch(aux, n1, n2):
    if aux is not None:  # a test on the argument itself: numba drops the branch for None
        if aux == CUBIC:
            return np.empty((7, n1, n2))
    return np.empty((7, 0, 0))


@jit(inline="always")
def _activity_buffers(vol, lo, hi, aux):
    """Work arrays of ``layer_activity`` (active, owns_level, inside, flags, flags_base,
    scratch, ring_layers, cells, cases); the cubic curvature's scratch (7 float64 layers:
    235 MB for 2048^2 layers, in every chunk's call) only for cubic aux values."""
    n0, n1, n2 = vol.shape
    m1, m2 = hi[1] - lo[1] + 1, hi[2] - lo[2] + 1
    padded = (m1, (m2 + 7) // 8 * 8)  # rows padded to 8 bytes
    fortran = vol.strides[0] < vol.strides[2]
    block = _FLAG_LAYERS if fortran else 0
    return (np.zeros(padded, dtype=np.uint8), np.zeros(padded, dtype=np.uint8),
            np.empty((n1, n2), dtype=np.uint8),
            np.empty((n1 if block else 0, n2 if block else 0, block), dtype=np.uint8),
            np.full(1, -block, dtype=np.int64), _curvature_scratch(aux, n1, n2),
            np.full(4, -1, dtype=np.int64), np.empty(m1 * m2, dtype=np.int32),
            np.empty(m1 * m2, dtype=np.uint8))


@jit(inline="always")
def _larger(a, b):
    """max(a, b), NaN if either is (Python's max ignores a NaN second argument)."""
    return a if a != a or a >= b else b


@jit(inline="always")
def _distance(v, level):
    """|v - level|; 0 for a NaN value, which no bound can place away from the level."""
    d = abs(v - level)
    return d if d == d else 0.0


@jit(inline="always")
def _curvature(vol, x, ja, jb, ka, kb, level, out):
    """Per lattice point of layer x: the largest |second difference| along any axis, plus a
    rounding allowance; infinite where a difference or the value is not a number (NaN,
    or infinities of both signs). Border points, where no cubic tap reaches past, count 0
    along that axis."""
    code = vol.code
    if code == F64:
        _curvature_of(vol.f64, vol.strides, vol.base, vol.shape, x, ja, jb, ka, kb, level, out)
    elif code == F32:
        _curvature_of(vol.f32, vol.strides, vol.base, vol.shape, x, ja, jb, ka, kb, level, out)
    elif code == I16:
        _curvature_of(vol.i16, vol.strides, vol.base, vol.shape, x, ja, jb, ka, kb, level, out)
    elif code == U16:
        _curvature_of(vol.u16, vol.strides, vol.base, vol.shape, x, ja, jb, ka, kb, level, out)
    elif code == U8:
        _curvature_of(vol.u8, vol.strides, vol.base, vol.shape, x, ja, jb, ka, kb, level, out)
    else:
        _curvature_of(vol.i32, vol.strides, vol.base, vol.shape, x, ja, jb, ka, kb, level, out)


@jit(**_JIT)
def _curvature_of(values, strides, base, shape, x, ja, jb, ka, kb, level, out):
    """``_curvature`` on the flat values of one dtype."""
    n0, n1, n2 = shape
    s0, s1, s2 = strides
    for j in range(ja, jb + 1):
        for k in range(ka, kb + 1):
            p = x * s0 + j * s1 + k * s2 - base
            v = read(values, p)
            q = 0.0
            if 0 < x < n0 - 1:
                q = _larger(q, abs(read(values, p - s0) - 2.0 * v + read(values, p + s0)))
            if 0 < j < n1 - 1:
                q = _larger(q, abs(read(values, p - s1) - 2.0 * v + read(values, p + s1)))
            if 0 < k < n2 - 1:
                q = _larger(q, abs(read(values, p - s2) - 2.0 * v + read(values, p + s2)))
            q += 1e-12 * (abs(v) + abs(level))
            out[j, k] = q if q == q else np.inf


@jit(inline="always")
def _corner_distances(vol, i, top, lo, hi, level, out):
    """``out[j, k]`` = the smaller ``_distance`` to ``level`` of the values at (i, j, k) and
    (top, j, k), over the range ``lo..hi`` of axes 1 and 2."""
    code = vol.code
    if code == F64:
        _corner_distances_of(vol.f64, vol.strides, vol.base, i, top, lo, hi, level, out)
    elif code == F32:
        _corner_distances_of(vol.f32, vol.strides, vol.base, i, top, lo, hi, level, out)
    elif code == I16:
        _corner_distances_of(vol.i16, vol.strides, vol.base, i, top, lo, hi, level, out)
    elif code == U16:
        _corner_distances_of(vol.u16, vol.strides, vol.base, i, top, lo, hi, level, out)
    elif code == U8:
        _corner_distances_of(vol.u8, vol.strides, vol.base, i, top, lo, hi, level, out)
    else:
        _corner_distances_of(vol.i32, vol.strides, vol.base, i, top, lo, hi, level, out)


@jit(**_JIT)
def _corner_distances_of(values, strides, base, i, top, lo, hi, level, out):
    """``_corner_distances`` on the flat values of one dtype."""
    s0, s1, s2 = strides
    for j in range(lo[1], hi[1] + 1):
        for k in range(lo[2], hi[2] + 1):
            p = j * s1 + k * s2 - base
            out[j, k] = min(_distance(read(values, i * s0 + p), level),
                            _distance(read(values, top * s0 + p), level))


@jit(**_JIT)
def _cubic_activity(vol, level, i, lo, hi, active, scratch, ring_layers):
    """Turn agreeing cells active where cubic values could cross ``level``.

    A Catmull-Rom midpoint is the linear one minus (second differences at b and c)/16.
    Applied separably, cubic values in a cell differ from the trilinear ones (which stay
    within the cell's corner values) by at most (1.25^2 + 1.25 + 1) / 8 < 1/2 of the
    largest |second difference| Q among the taps. So a cell whose corners all lie at
    least Q/2 from ``level`` cannot be cut; a NaN corner is at distance 0 (a NaN gap would
    compare false and drop cells that cubic values do cut). ``scratch[0:4]`` keep the
    curvature of four lattice layers (their indices in ``ring_layers``) as the layers
    advance.
    """
    n0, n1, n2 = vol.shape
    a0, b0 = _window(i, n0, i < hi[0])
    ja, jb = max(lo[1] - 1, 0), min(hi[1] + 2, n1 - 1)
    ka, kb = max(lo[2] - 1, 0), min(hi[2] + 2, n2 - 1)
    for x in range(a0, b0 + 1):
        if ring_layers[x & 3] != x:
            _curvature(vol, x, ja, jb, ka, kb, level, scratch[x & 3])
            ring_layers[x & 3] = x
    # largest curvature over the taps: along axis 0 (scratch 4), axis 2 (5), then axis 1
    for j in range(ja, jb + 1):
        for k in range(ka, kb + 1):
            q = scratch[a0 & 3, j, k]
            for x in range(a0 + 1, b0 + 1):
                q = max(q, scratch[x & 3, j, k])
            scratch[4, j, k] = q
    for j in range(ja, jb + 1):
        for k in range(lo[2], hi[2] + 1):
            za, zb = _window(k, n2, k < hi[2])
            q = scratch[4, j, za]
            for z in range(za + 1, zb + 1):
                q = max(q, scratch[4, j, z])
            scratch[5, j, k] = q
    # the corners' smallest distance to the level: along axis 0 (scratch 6), then 2 and 1
    _corner_distances(vol, i, i + 1 if i < hi[0] else i, lo, hi, level, scratch[6])
    for j in range(lo[1], hi[1] + 1):
        ya, yb = _window(j, n1, j < hi[1])
        jn = j + 1 if j < hi[1] else j
        for k in range(lo[2], hi[2] + 1):
            case = active[j - lo[1], k - lo[2]]
            if case != 0 and case != 255:
                continue
            q = scratch[5, ya, k]
            for y in range(ya + 1, yb + 1):
                q = max(q, scratch[5, y, k])
            kn = k + 1 if k < hi[2] else k
            gap = min(min(scratch[6, j, k], scratch[6, j, kn]),
                      min(scratch[6, jn, k], scratch[6, jn, kn]))
            if gap <= 0.5 * q:
                active[j - lo[1], k - lo[2]] = 1  # the marker case


@jit(inline="always")
def _fill_cells(vol, i, lo, hi, cells, aux, used, out, block):
    """``out[row]`` = the values of the used points of owner cell ``cells[row]`` of layer
    i (numbered as ``layer_activity`` lists them). ``block`` is (4, 4, 4) float64 work
    space (the taps of a cell's points). One branch on the dtype for all the cells: a
    branch per cell made count and emit 4-37 % slower."""
    code = vol.code
    if code == F64:
        _fill_cells_of(vol.f64, vol.strides, vol.base, vol.shape, i, lo, hi, cells, aux,
                       used, out, block)
    elif code == F32:
        _fill_cells_of(vol.f32, vol.strides, vol.base, vol.shape, i, lo, hi, cells, aux,
                       used, out, block)
    elif code == I16:
        _fill_cells_of(vol.i16, vol.strides, vol.base, vol.shape, i, lo, hi, cells, aux,
                       used, out, block)
    elif code == U16:
        _fill_cells_of(vol.u16, vol.strides, vol.base, vol.shape, i, lo, hi, cells, aux,
                       used, out, block)
    elif code == U8:
        _fill_cells_of(vol.u8, vol.strides, vol.base, vol.shape, i, lo, hi, cells, aux,
                       used, out, block)
    else:
        _fill_cells_of(vol.i32, vol.strides, vol.base, vol.shape, i, lo, hi, cells, aux,
                       used, out, block)


@jit(**_JIT)
def _fill_cells_of(values, strides, base, shape, i, lo, hi, cells, aux, used, out, block):
    """``_fill_cells`` on the flat values of one dtype."""
    m2 = hi[2] - lo[2] + 1
    e0 = 1 if i < hi[0] else 0
    for row in range(cells.size):
        j = lo[1] + cells[row] // m2
        k = lo[2] + cells[row] % m2
        e1 = 1 if j < hi[1] else 0
        e2 = 1 if k < hi[2] else 0
        vals = out[row]
        if aux is None:  # schemes that read only the corners
            corners(values, strides, base, i, j, k, e0, e1, e2, vals)
        elif e0 and e1 and e2 and aux != CUBIC:
            corners(values, strides, base, i, j, k, 1, 1, 1, vals)
            _fill_linear(vals)
        else:  # cubic aux or a virtual cell: from the cell's taps
            gather(values, strides, base, shape, i - 1, j - 1, k - 1, block)
            _fill_from_taps(block, shape, i, j, k, e0, e1, e2, aux, used, vals)


@jit(**_JIT)
def _fill_from_taps(block, shape, i, j, k, e0, e1, e2, aux, used, vals):
    """``_fill_cells_of`` from the cell's taps: ``block`` holds the lattice points from
    (i - 1, j - 1, k - 1) on."""
    origin = (i - 1, j - 1, k - 1)
    for u in used:
        p0, p1, p2 = _COORDS[u, 0], _COORDS[u, 1], _COORDS[u, 2]
        if p0 > 2 * e0 or p1 > 2 * e1 or p2 > 2 * e2:
            continue
        if (p0 | p1 | p2) & 1:
            vals[u] = point_value(block, origin, shape, 2 * i + p0, 2 * j + p1, 2 * k + p2, aux)
        else:
            vals[u] = block[1 + (p0 >> 1), 1 + (p1 >> 1), 1 + (p2 >> 1)]


@jit(inline="always")
def _mean(vals, u, step):
    vals[u] = (vals[u - step] + vals[u + step]) * 0.5


@jit(**_JIT)
def _fill_linear(vals):
    """All 27 linear values of a real cell from its corners, each from two neighbours.

    ``point_value`` averages along axis 2 first, then 1, then 0; building midpoints in
    that same order (axis-2 midpoints of corners, then axis-1 midpoints of those, then
    axis-0) repeats its arithmetic exactly, so the bits agree with every neighbour.
    """
    for p0 in (0, 2):
        for p1 in (0, 2):
            _mean(vals, 9 * p0 + 3 * p1 + 1, 1)  # odd along axis 2
        for p2 in (0, 1, 2):
            _mean(vals, 9 * p0 + 3 + p2, 3)  # odd along axis 1 (then maybe 2)
    for p1 in (0, 1, 2):
        for p2 in (0, 1, 2):
            _mean(vals, 9 + 3 * p1 + p2, 9)  # odd along axis 0 (then maybe 1, 2)


@jit(inline="always")
def _meshed(gate, i, j, k):
    """Whether real cell (i, j, k) makes triangles: every cell without a mask (``gate``
    empty), else those whose corners are all in it (``gate[i, j, k]``)."""
    return gate.size == 0 or gate[i, j, k]


@jit(inline="always")
def _cell_position(cell, m2, inverse):
    """``(cell // m2, cell % m2)`` of a cell number (>= 0; ``inverse`` = 1 / m2) by a
    multiplication: the division costs about 25 cycles, and runs once per active cell
    in each pass."""
    q = int(cell * inverse)
    r = cell - q * m2
    if r < 0:  # the product rounded up to the next quotient
        q -= 1
        r += m2
    elif r >= m2:  # or down from an exact one
        q += 1
        r -= m2
    return q, r


@jit(inline="always")
def _inside_bits(vals, used, level):
    """Bit u set where point u is inside (``vals[u] >= level``; NaN is outside)."""
    bits = 0
    for u in used:
        bits |= (vals[u] >= level) << u
    return bits


@jit(inline="always")
def _level_bits(vals, used, level):
    """Bit u set where point u's value equals the level."""
    bits = 0
    for u in used:
        bits |= (vals[u] == level) << u
    return bits


@jit(inline="always")
def _nan_bits(vals, used):
    """Bit u set where point u's value is NaN."""
    nan = 0
    for u in used:
        nan |= (vals[u] != vals[u]) << u
    return nan


@jit(inline="always")
def _popcount(bits):
    n = 0
    while bits:
        bits &= bits - 1
        n += 1
    return n


@jit(inline="always")
def _tie_point(u, v, bits, at_level, nan):
    """The point a crossing on cut edge (u, v) lies on, or -1: its inside endpoint a when
    a's value equals the level and the other's is a number (then t = 0; a NaN endpoint
    puts the crossing at the midpoint). Such crossings are the vertex of that point."""
    a, b = (u, v) if (bits >> u) & 1 else (v, u)
    if (at_level >> a) & 1 and not (nan >> b) & 1:
        return a
    return -1


@jit(inline="always")
def _owned_vertices(bits, at_level, nan, parity, virtual, tables):
    """(cut, points) of a cell: bit s of cut set where it owns slot s, cut and not lying
    on a point at the level; bit q of points where it owns point slot q and that point
    is at the level (a vertex of its own, which such crossings share)."""
    slot_points, slot_zero = tables.slot_points, tables.slot_zero_axes
    slot_valid = tables.slot_valid
    owned_points, owned_point_slot = tables.owned_points, tables.owned_point_slot
    cut = 0
    for s in range(slot_points.shape[0]):
        if slot_valid[parity, s] and (virtual & ~slot_zero[s]) == 0:
            u = slot_points[s, 0]
            v = slot_points[s, 1]
            if ((bits >> u) ^ (bits >> v)) & 1 and (
                    at_level == 0 or _tie_point(u, v, bits, at_level, nan) < 0):
                cut |= 1 << s
    points = 0
    if at_level:
        for r in range(owned_points.size):
            q = owned_point_slot[r]
            if (virtual & q) == 0 and (at_level >> owned_points[r]) & 1:
                points |= 1 << q
    return cut, points


@jit(inline="always")
def _tie_count(bits, at_level, nan, parity, tables):
    """The triangles a real cell with points at the level emits (``tie_triangles``)."""
    tet_points, tie_triangles = tables.tet_points, tables.tie_triangles
    n = 0
    for t in range(tet_points.shape[1]):
        corners = tet_points[parity, t]
        n += tie_triangles[_tet_mask(bits, corners) | _tet_mask(at_level, corners) << 4
                           | _tet_mask(nan, corners) << 8]
    return n


@jit(inline="always")
def _tet_mask(bits, corners):
    """The marching-table case of a tet: bit c set where its corner c is inside."""
    return ((bits >> corners[0]) & 1 | ((bits >> corners[1]) & 1) << 1
            | ((bits >> corners[2]) & 1) << 2 | ((bits >> corners[3]) & 1) << 3)


@jit(inline="always")
def _crossing(fa, fb, level):
    """Parameter from the inside endpoint a (fa >= level > fb, or fb NaN) towards b."""
    t = (level - fa) / (fb - fa)
    if not (t >= 0.0 and t <= 1.0):  # NaN or infinite values: cut at the midpoint
        t = 0.5
    return t


@jit(inline="always")
def _edge_point(u, v, fu, fv, level, out, base0, base1, base2):
    """Crossing on the edge between local points u and v, doubled coordinates + base."""
    if fu >= level:
        a, b, t = u, v, _crossing(fu, fv, level)
    else:
        a, b, t = v, u, _crossing(fv, fu, level)
    out[0] = (base0 + _COORDS[a, 0]) + t * (_COORDS[b, 0] - _COORDS[a, 0])
    out[1] = (base1 + _COORDS[a, 1]) + t * (_COORDS[b, 1] - _COORDS[a, 1])
    out[2] = (base2 + _COORDS[a, 2]) + t * (_COORDS[b, 2] - _COORDS[a, 2])


@jit(inline="always")
def _inside_and_level_bits(vals, used, level):
    """(``_inside_bits``, ``_level_bits``) in one pass over the values."""
    bits = 0
    at_level = 0
    for u in used:
        bits |= (vals[u] >= level) << u
        at_level |= (vals[u] == level) << u
    return bits, at_level


@jit(**_JIT)
def _any_equal(values, level):
    """Whether any of the (rows, 27) ``values`` equals the level."""
    flat = values.reshape(values.size)
    found = False
    for x in range(flat.size):
        found |= flat[x] == level
    return found


@jit(inline="always")
def _tie_counts(vol, level, aux, i, lo, hi, cells, parity, virtual, tables, vals, fill, taps):
    """``count_layers`` for a cell that may have points at the level, ``cells[0]`` of
    layer i, its values in ``vals[0]`` (filled here if ``fill``): (its cut slots, its
    points at the level, its triangles, whether it has any such point). Called from a
    loop of its own: in the loop over the other cells, even never run, it made that
    loop slower."""
    used = tables.used_points
    if fill:
        _fill_cells(vol, i, lo, hi, cells, aux, used, vals, taps)
    bits, at_level = _inside_and_level_bits(vals[0], used, level)
    at_level &= _REAL_POINTS[virtual]
    nan = _nan_bits(vals[0], used)
    cut, points = _owned_vertices(bits, at_level, nan, parity, virtual, tables)
    n_tris = 0
    if virtual == 0:
        n_tris = _tie_count(bits, at_level, nan, parity, tables)
    return _popcount(cut), _popcount(points), n_tris, at_level != 0


@jit(**_JIT)
def count_layers(vol, level, aux, lo, hi, first, last, tables, gate, out):
    """Count owner layers ``first <= i < last``: ``out[i - lo0]`` = (vertices owned:
    ``_owned_vertices``, triangles, active cells, inside points of lattice layer i, the
    vertices among them that are points at the level). Returns the active cells of all
    those layers, in order (``(j - lo1) * m2 + (k - lo2)``, ``m2 = hi2 - lo2 + 1``), and
    their corner cases, ``TIE_CASE`` for those with points at the level, so that
    ``emit_layers`` need not look for them again. For schemes that read only the corners
    ``aux`` is None, and a lookup of the cell's corner case in ``corner_counts`` replaces
    the per-cell work where no corner is at the level. Only cells that ``_meshed``
    says are counted triangles (their owned vertices are counted either way)."""
    slot_points, slot_zero = tables.slot_points, tables.slot_zero_axes
    slot_valid = tables.slot_valid
    tet_points, used, kind = tables.tet_points, tables.used_points, tables.kind
    corner_counts = tables.corner_counts
    active, owns_level, inside, flags, flags_base, scratch, ring_layers, layer_cells, \
        layer_cases = _activity_buffers(vol, lo, hi, aux)
    found = np.empty(max(16, 4 * active.shape[0]), dtype=np.int32)
    found_cases = np.empty(found.size, dtype=np.uint8)
    n_found = 0
    vals = np.empty((_FILL_ROWS, 27))
    corner_vals = np.empty((1, 27))  # a cell's values without aux: filled one by one
    tie_rows = np.empty(layer_cells.size, dtype=np.int32)
    taps = np.empty((4, 4, 4))  # _fill_cells' work space
    m2 = hi[2] - lo[2] + 1
    masked = gate.size != 0  # tested first in the loop: without a mask, the loop of before
    for i in range(first, last):
        n_active, n_inside, level_here = layer_activity(
            vol, level, aux, i, lo, hi, active, owns_level, inside, flags, flags_base, scratch,
            ring_layers, layer_cells, layer_cases)
        # element loops: an array-to-slice assignment compiles numba's shape-mismatch
        # message (string formatting), seconds of compilation for nothing
        if n_found + n_active > found.size:
            size = max(2 * found.size, n_found + n_active)
            grown = np.empty(size, dtype=np.int32)
            grown_cases = np.empty(size, dtype=np.uint8)
            for r in range(n_found):
                grown[r] = found[r]
                grown_cases[r] = found_cases[r]
            found = grown
            found_cases = grown_cases
        n_vert = 0
        n_face = 0
        n_level = 0
        e0 = 1 if i < hi[0] else 0
        # rows in batches whose values _fill_cells fills at once (one batch without aux);
        # cells that may have points at the level after the others of their batch
        batch = _FILL_ROWS if aux is not None else max(n_active, 1)
        for start in range(0, n_active, batch):
            stop = min(start + batch, n_active)
            if aux is not None:
                _fill_cells(vol, i, lo, hi, layer_cells[start:stop], aux, used, vals, taps)
                # one vectorized look for a value at the level spares most batches a
                # comparison per point (columns of unused points hold garbage: at worst,
                # a batch is looked at more closely for nothing)
                batch_ties = _any_equal(vals[:stop - start], level)
            n_ties = 0
            for row in range(start, stop):
                cell = layer_cells[row]
                j = lo[1] + cell // m2
                k = lo[2] + cell % m2
                e1 = 1 if j < hi[1] else 0
                e2 = 1 if k < hi[2] else 0
                parity = (i + j + k) & 1
                virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
                if aux is None:  # corners at the level (inside's bits 2, 3)
                    if level_here and (inside[j, k] | inside[j + e1, k] | inside[j, k + e2]
                                       | inside[j + e1, k + e2]) & 12:
                        tie_rows[n_ties] = row
                        n_ties += 1
                        continue
                    counts = corner_counts[parity, virtual, layer_cases[row]]
                    n_vert += counts[0]
                    n_face += counts[1]  # none on a virtual cell
                    if masked and virtual == 0 and not gate[i, j, k]:
                        n_face -= counts[1]
                    continue
                if batch_ties:
                    bits, at_level = _inside_and_level_bits(vals[row - start], used, level)
                    if at_level & _REAL_POINTS[virtual]:
                        tie_rows[n_ties] = row
                        n_ties += 1
                        continue
                else:
                    bits = _inside_bits(vals[row - start], used, level)
                for s in range(slot_points.shape[0]):
                    if slot_valid[parity, s] and (virtual & ~slot_zero[s]) == 0:
                        n_vert += ((bits >> slot_points[s, 0]) ^ (bits >> slot_points[s, 1])) & 1
                if virtual == 0 and _meshed(gate, i, j, k):
                    for t in range(tet_points.shape[1]):
                        n_face += kind[_tet_mask(bits, tet_points[parity, t])]
            for r in range(n_ties):
                row = tie_rows[r]
                j = lo[1] + layer_cells[row] // m2
                k = lo[2] + layer_cells[row] % m2
                virtual = (1 - e0) << 2 | (j == hi[1]) << 1 | (k == hi[2])
                n_cut, n_points, n_tris, tie = _tie_counts(
                    vol, level, aux, i, lo, hi, layer_cells[row:row + 1], (i + j + k) & 1,
                    virtual, tables,
                    vals[row - start:row - start + 1] if aux is not None else corner_vals,
                    aux is None, taps)
                n_vert += n_cut + n_points
                n_level += n_points
                if virtual == 0 and _meshed(gate, i, j, k):
                    n_face += n_tris
                if tie:
                    layer_cases[row] = TIE_CASE
        for r in range(n_active):
            found[n_found + r] = layer_cells[r]
            found_cases[n_found + r] = layer_cases[r]
        n_found += n_active
        out[i - lo[0], 0] = n_vert
        out[i - lo[0], 1] = n_face
        out[i - lo[0], 2] = n_active
        out[i - lo[0], 3] = n_inside
        out[i - lo[0], 4] = n_level
    return found[:n_found].copy(), found_cases[:n_found].copy()


@jit(**_JIT)
def _vertex_layer(vol, level, aux, i, lo, hi, tables, cells, cases, cell_map, cell_cut,
                  cell_points, cell_ids, cell_vals, first_id, end_id, write, vertices, edge_ids,
                  affine, point, taps):
    """Number the vertices owned by the active cells ``cells`` of layer i (per cell: its
    cut slots in slot order, then its points at the level, see ``_owned_vertices``; the
    cells with points at the level after the others); write them (ids ``first_id`` up to
    ``end_id``, never past) if ``write``. Returns how many there are. Cells whose case
    is ``TIE_CASE`` have points at the level; for the others and schemes that read only
    the corners (``aux`` None) ``corner_slots`` gives the cut owned slots of each corner
    case.

    Sets ``cell_map[j - lo1, k - lo2]`` of each active cell to its row in ``cell_cut``
    and ``cell_points`` (its owned vertices, a bit each), ``cell_ids`` (ids of those
    vertices relative to ``first_id``: slot s in column s, point slot q in column
    ``n_slots + q``) and ``cell_vals`` (its point values). A vertex's identity in
    ``edge_ids`` is ``edge * n_slots + slot`` for a crossing, and ``-1 - point`` for a
    point at the level (``point`` numbering the doubled lattice in C order).
    """
    slot_points, slot_zero = tables.slot_points, tables.slot_zero_axes
    slot_valid = tables.slot_valid
    used, corner_slots = tables.used_points, tables.corner_slots
    n_slots = slot_points.shape[0]
    m2 = cell_map.shape[1]
    local = 0
    ties = 0
    e0 = 1 if i < hi[0] else 0
    _fill_cells(vol, i, lo, hi, cells, aux, used, cell_vals, taps)
    inverse = 1.0 / m2
    for row in range(cells.size):
        jl, kl = _cell_position(cells[row], m2, inverse)
        j = lo[1] + jl
        k = lo[2] + kl
        e1 = 1 if j < hi[1] else 0
        e2 = 1 if k < hi[2] else 0
        cell_map[jl, kl] = row
        parity = (i + j + k) & 1
        virtual = (1 - e0) << 2 | (1 - e1) << 1 | (1 - e2)
        if cases[row] == TIE_CASE:
            ties += 1
            continue
        if aux is None:
            cut = corner_slots[parity, virtual, cases[row]]
        else:
            bits = _inside_bits(cell_vals[row], used, level)
            cut = 0
            for s in range(n_slots):
                if slot_valid[parity, s] and (virtual & ~slot_zero[s]) == 0:
                    cut |= (((bits >> slot_points[s, 0]) ^ (bits >> slot_points[s, 1])) & 1) << s
        cell_cut[row] = cut
        cell_points[row] = 0
        local = _slot_vertices(vol.shape, level, i, j, k, cut, tables, row, cell_vals,
                               cell_ids, local, first_id, end_id, write, vertices, edge_ids,
                               affine)
    # cells with points at the level come after the others: their code in the loop above,
    # even never run, made it about 5 % slower
    for row in range(cells.size if ties else 0):
        if cases[row] != TIE_CASE:
            continue
        j = lo[1] + cells[row] // m2
        k = lo[2] + cells[row] % m2
        virtual = (1 - e0) << 2 | (j == hi[1]) << 1 | (k == hi[2])
        local = _tie_vertices(vol.shape, level, i, j, k, (i + j + k) & 1, virtual, tables, row,
                              cell_vals, cell_cut, cell_points, cell_ids, local, first_id,
                              end_id, write, vertices, edge_ids, affine, point)
    return local


@jit(inline="always")
def _slot_vertices(shape, level, i, j, k, cut, tables, row, cell_vals, cell_ids, local,
                   first_id, end_id, write, vertices, edge_ids, affine):
    """``_vertex_layer``'s numbering (and writing) of the crossings on the cut slots of
    cell (i, j, k), values in ``cell_vals[row]``, from id ``first_id + local`` on; returns
    the next ``local``. ``_edge_point`` and ``_write_vertex``'s arithmetic, on scalars
    rather than through a point array and row views (measured quicker)."""
    slot_points = tables.slot_points
    n_slots = slot_points.shape[0]
    for s in range(n_slots):
        if not (cut >> s) & 1:
            continue
        cell_ids[row, s] = local
        vid = first_id + local
        if write and vid < end_id:
            u = slot_points[s, 0]
            v = slot_points[s, 1]
            fu = cell_vals[row, u]
            fv = cell_vals[row, v]
            if fu >= level:
                a, b, t = u, v, _crossing(fu, fv, level)
            else:
                a, b, t = v, u, _crossing(fv, fu, level)
            p0 = (2 * i + _COORDS[a, 0]) + t * (_COORDS[b, 0] - _COORDS[a, 0])
            p1 = (2 * j + _COORDS[a, 1]) + t * (_COORDS[b, 1] - _COORDS[a, 1])
            p2 = (2 * k + _COORDS[a, 2]) + t * (_COORDS[b, 2] - _COORDS[a, 2])
            for r in range(3):
                vertices[vid, r] = (affine[r, 0] * p0 + affine[r, 1] * p1
                                    + affine[r, 2] * p2) * 0.5 + affine[r, 3]
            if edge_ids.size:
                edge_ids[vid] = ((i * shape[1] + j) * shape[2] + k) * n_slots + s
        local += 1
    return local


@jit(inline="always")
def _tie_vertices(shape, level, i, j, k, parity, virtual, tables, row, cell_vals, cell_cut,
                  cell_points, cell_ids, local, first_id, end_id, write, vertices, edge_ids,
                  affine, point):
    """``_vertex_layer`` for a cell with points at the level (values in ``cell_vals[row]``):
    its cut slots whose crossing is not on such a point, then its own points at the level."""
    used, owned_points, owned_point_slot = tables.used_points, tables.owned_points, \
        tables.owned_point_slot
    vals = cell_vals[row]
    at_level = _level_bits(vals, used, level) & _REAL_POINTS[virtual]
    cut, points = _owned_vertices(_inside_bits(vals, used, level), at_level,
                                  _nan_bits(vals, used), parity, virtual, tables)
    cell_cut[row] = cut
    cell_points[row] = points
    local = _slot_vertices(shape, level, i, j, k, cut, tables, row, cell_vals, cell_ids, local,
                           first_id, end_id, write, vertices, edge_ids, affine)
    n_slots = tables.slot_points.shape[0]
    for r in range(owned_points.size):
        q = owned_point_slot[r]
        if not (points >> q) & 1:
            continue
        u = owned_points[r]
        cell_ids[row, n_slots + q] = local
        vid = first_id + local
        if write and vid < end_id:
            g0 = 2 * i + _COORDS[u, 0]
            g1 = 2 * j + _COORDS[u, 1]
            g2 = 2 * k + _COORDS[u, 2]
            point[0] = g0
            point[1] = g1
            point[2] = g2
            _write_vertex(vertices, vid, affine, point)
            if edge_ids.size:
                edge_ids[vid] = -1 - ((g0 * (2 * shape[1] - 1) + g1) * (2 * shape[2] - 1) + g2)
        local += 1
    return local


@jit(inline="always")
def _write_vertex(vertices, vid, affine, point):
    """Vertex ``vid`` at doubled-lattice point ``point``, mapped by the (3, 4) ``affine``."""
    for r in range(3):
        vertices[vid, r] = (affine[r, 0] * point[0] + affine[r, 1] * point[1]
                            + affine[r, 2] * point[2]) * 0.5 + affine[r, 3]


@jit(inline="always")
def _dist2(p, q, metric):
    d0 = p[0] - q[0]
    d1 = p[1] - q[1]
    d2 = p[2] - q[2]
    return (metric[0, 0] * d0 * d0 + metric[1, 1] * d1 * d1 + metric[2, 2] * d2 * d2
            + 2.0 * (metric[0, 1] * d0 * d1 + metric[0, 2] * d0 * d2 + metric[1, 2] * d1 * d2))


@jit(inline="always")  # a call per cell: inlined, emit is 8 % faster
def _cell_triangles(vals, level, parity, tables, metric, positions, known, tris):
    """The triangles of one cell, as triples of cell-edge numbers in ``tris``; returns how
    many. Where points of the cell are at the level, ``_drop_degenerate`` goes next.

    Quads are split along their shorter diagonal in the ``metric``; the crossings this
    needs go to ``positions[edge]`` (doubled local coordinates), computed once per cell
    edge: ``known[edge]`` is set when they are (the caller clears it per cell).
    """
    tet_points, ring_edges, kind = tables.tet_points, tables.ring_edges, tables.kind
    edge_points = tables.edge_points
    bits = _inside_bits(vals, tables.used_points, level)
    n = 0
    for t in range(tet_points.shape[1]):
        mask = _tet_mask(bits, tet_points[parity, t])
        if kind[mask] == 0:
            continue
        ring = ring_edges[parity, t, mask]
        if kind[mask] == 1:
            tris[n, 0] = ring[0]
            tris[n, 1] = ring[1]
            tris[n, 2] = ring[2]
            n += 1
            continue
        for q in range(4):
            edge = ring[q]
            if not known[edge]:
                u = edge_points[parity, edge, 0]
                v = edge_points[parity, edge, 1]
                _edge_point(u, v, vals[u], vals[v], level, positions[edge], 0, 0, 0)
                known[edge] = True
        if _dist2(positions[ring[0]], positions[ring[2]], metric) <= _dist2(
                positions[ring[1]], positions[ring[3]], metric):
            a0, a1, a2, b0, b1, b2 = 0, 1, 2, 0, 2, 3
        else:
            a0, a1, a2, b0, b1, b2 = 0, 1, 3, 1, 2, 3
        tris[n, 0] = ring[a0]
        tris[n, 1] = ring[a1]
        tris[n, 2] = ring[a2]
        tris[n + 1, 0] = ring[b0]
        tris[n + 1, 1] = ring[b1]
        tris[n + 1, 2] = ring[b2]
        n += 2
    return n


@jit(inline="always")
def _drop_degenerate(vals, level, parity, tables, tris, n, targets):
    """Keep (in order) the first ``n`` triangles of ``_cell_triangles`` whose corners are
    three distinct vertices, and return how many: ``targets[edge]`` is set to the point
    each of their edges' crossing lies on, or -1 (``_tie_point``)."""
    used, edge_points = tables.used_points, tables.edge_points
    bits = _inside_bits(vals, used, level)
    at_level = _level_bits(vals, used, level)
    nan = _nan_bits(vals, used)
    kept = 0
    for r in range(n):
        for c in range(3):
            edge = tris[r, c]
            targets[edge] = _tie_point(edge_points[parity, edge, 0],
                                       edge_points[parity, edge, 1], bits, at_level, nan)
        a = targets[tris[r, 0]]
        b = targets[tris[r, 1]]
        c = targets[tris[r, 2]]
        if (a >= 0 and (a == b or a == c)) or (b >= 0 and b == c):
            continue
        for c in range(3):
            tris[kept, c] = tris[r, c]
        kept += 1
    return kept


@jit(**_JIT)
def _cell_layer(lo, hi, i, level, aux, tables, gate, cells, cases, cell_vals, map_lo, map_hi,
                cut_lo, cut_hi, points_lo, points_hi, ids_lo, ids_hi, first_lo, first_hi,
                first_face, end_face, faces, metric, flip, work):
    """Emit the triangles of cell layer i from its active cells ``cells``, their cases
    (``TIE_CASE`` where points are at the level) and their point values ``cell_vals``
    (owner layers i and i + 1 are numbered), as faces ``first_face``
    up to ``end_face``, never past. Returns how many triangles the cells make, or -1 if
    one of them has a vertex its owner did not make (an owner not listed active).
    ``aux`` None: the scheme reads only the corners (``_corner_cells``). Cells that
    ``_meshed`` refuses make none."""
    positions, known, tris, _, _ = work
    m2 = map_lo.shape[1]
    f = first_face
    if aux is None:  # a branch on the argument itself: numba compiles only one of them
        f, ties = _corner_cells(lo, hi, i, level, tables, gate, cells, cases, cell_vals,
                                map_lo, map_hi, cut_lo, cut_hi, ids_lo, ids_hi, first_lo,
                                first_hi, f, end_face, faces, metric, flip, work)
    else:
        f, ties = _walked_cells(lo, hi, i, level, tables, gate, cells, cases, cell_vals,
                                map_lo, map_hi, cut_lo, cut_hi, ids_lo, ids_hi, first_lo,
                                first_hi, f, end_face, faces, metric, flip, work)
    if f < 0:
        return -1
    # cells with points at the level after the others: their code in the loop above, even
    # never run, made it 5-40 % slower
    for row in range(cells.size if ties else 0):
        j = lo[1] + cells[row] // m2
        k = lo[2] + cells[row] % m2
        if cases[row] != TIE_CASE or j == hi[1] or k == hi[2] or not _meshed(gate, i, j, k):
            continue
        parity = (i + j + k) & 1
        known[:] = False
        n = _cell_triangles(cell_vals[row], level, parity, tables, metric, positions, known,
                            tris)
        f = _tie_faces(lo, i, j, k, level, parity, tables, cell_vals[row], map_lo, map_hi,
                       cut_lo, cut_hi, points_lo, points_hi, ids_lo, ids_hi, first_lo, first_hi,
                       f, end_face, faces, flip, n, work)
        if f < 0:
            return -1
    return f - first_face


@jit(inline="always")
def _walked_cells(lo, hi, i, level, tables, gate, cells, cases, cell_vals, map_lo, map_hi, cut_lo,
                  cut_hi, ids_lo, ids_hi, first_lo, first_hi, f, end_face, faces, metric, flip,
                  work):
    """``_cell_layer``'s loop over the cells without points at the level, for schemes with
    auxiliary points: each cell's tets walked (``_cell_triangles``). Returns as
    ``_corner_cells``."""
    edge_owner, edge_slot = tables.edge_owner, tables.edge_slot
    positions, known, tris, edge_id, _ = work
    m2 = map_lo.shape[1]
    ties = 0
    for row in range(cells.size):
        j = lo[1] + cells[row] // m2
        k = lo[2] + cells[row] % m2
        if j == hi[1] or k == hi[2] or not _meshed(gate, i, j, k):  # virtual or masked
            continue
        if cases[row] == TIE_CASE:
            ties += 1
            continue
        parity = (i + j + k) & 1
        known[:] = False
        n = _cell_triangles(cell_vals[row], level, parity, tables, metric, positions, known,
                            tris)
        edge_id[:] = -1
        for r in range(n):
            for c in range(3):
                edge = tris[r, c]
                if edge_id[edge] < 0:
                    owner = edge_owner[parity, edge]
                    jj = j - lo[1] + (owner >> 1 & 1)
                    kk = k - lo[2] + (owner & 1)
                    slot = edge_slot[parity, edge]
                    if owner >> 2:
                        owner_row = map_hi[jj, kk]
                        if owner_row < 0 or not (cut_hi[owner_row] >> slot) & 1:
                            return -1, 0
                        edge_id[edge] = first_hi + ids_hi[owner_row, slot]
                    else:
                        owner_row = map_lo[jj, kk]
                        if owner_row < 0 or not (cut_lo[owner_row] >> slot) & 1:
                            return -1, 0
                        edge_id[edge] = first_lo + ids_lo[owner_row, slot]
            if f < end_face:
                faces[f, 0] = edge_id[tris[r, 0]]
                faces[f, 1 + flip] = edge_id[tris[r, 1]]
                faces[f, 2 - flip] = edge_id[tris[r, 2]]
            f += 1
    return f, ties


@jit(inline="always")
def _corner_cells(lo, hi, i, level, tables, gate, cells, cases, cell_vals, map_lo, map_hi,
                  cut_lo, cut_hi, ids_lo, ids_hi, first_lo, first_hi, f, end_face, faces, metric,
                  flip, work):
    """``_cell_layer``'s loop over the cells without points at the level, for schemes that
    read only the corners: a cell's pieces and the distinct edges they use come from
    its corner case (``corner_pieces``, ``corner_edges``), so its vertex ids are looked
    up once per edge and no tet is tested. The same faces in the same order as the
    generic loop. Returns (the next face, the cells skipped for having points at the
    level), or (-1, 0) as ``_cell_layer``."""
    edge_owner, edge_slot, edge_points = tables.edge_owner, tables.edge_slot, tables.edge_points
    corner_pieces, corner_edges, corner_sizes = tables.corner_pieces, tables.corner_edges, \
        tables.corner_sizes
    positions, known, _, edge_id, _ = work
    m2 = map_lo.shape[1]
    inverse = 1.0 / m2
    ties = 0
    for row in range(cells.size):
        jl, kl = _cell_position(cells[row], m2, inverse)
        j = lo[1] + jl
        k = lo[2] + kl
        if j == hi[1] or k == hi[2] or not _meshed(gate, i, j, k):  # virtual or masked
            continue
        case = cases[row]
        if case == TIE_CASE:
            ties += 1
            continue
        parity = (i + j + k) & 1
        # the generic loop's owner lookup, repeated: shared through an inlined helper it made
        # emit 1.9x slower; and the tables indexed whole, not through row views (quicker)
        for e in range(corner_sizes[parity, case, 1]):
            edge = corner_edges[parity, case, e]
            owner = edge_owner[parity, edge]
            jj = j - lo[1] + (owner >> 1 & 1)
            kk = k - lo[2] + (owner & 1)
            slot = edge_slot[parity, edge]
            if owner >> 2:
                owner_row = map_hi[jj, kk]
                if owner_row < 0 or not (cut_hi[owner_row] >> slot) & 1:
                    return -1, 0
                edge_id[edge] = first_hi + ids_hi[owner_row, slot]
            else:
                owner_row = map_lo[jj, kk]
                if owner_row < 0 or not (cut_lo[owner_row] >> slot) & 1:
                    return -1, 0
                edge_id[edge] = first_lo + ids_lo[owner_row, slot]
            known[edge] = False
        for piece in range(corner_sizes[parity, case, 0]):
            r0 = corner_pieces[parity, case, piece, 0]
            r1 = corner_pieces[parity, case, piece, 1]
            r2 = corner_pieces[parity, case, piece, 2]
            r3 = corner_pieces[parity, case, piece, 3]
            if r3 < 0:
                if f < end_face:
                    faces[f, 0] = edge_id[r0]
                    faces[f, 1 + flip] = edge_id[r1]
                    faces[f, 2 - flip] = edge_id[r2]
                f += 1
                continue
            for q in range(4):  # a quad: split along its shorter diagonal, as _cell_triangles
                edge = corner_pieces[parity, case, piece, q]
                if not known[edge]:
                    u = edge_points[parity, edge, 0]
                    v = edge_points[parity, edge, 1]
                    _crossing_at(u, v, cell_vals[row, u], cell_vals[row, v], level, positions,
                                 edge)
                    known[edge] = True
            if _row_dist2(positions, r0, r2, metric) <= _row_dist2(positions, r1, r3, metric):
                a0, a1, a2, b0, b1, b2 = r0, r1, r2, r0, r2, r3
            else:
                a0, a1, a2, b0, b1, b2 = r0, r1, r3, r1, r2, r3
            if f + 1 < end_face:
                faces[f, 0] = edge_id[a0]
                faces[f, 1 + flip] = edge_id[a1]
                faces[f, 2 - flip] = edge_id[a2]
                faces[f + 1, 0] = edge_id[b0]
                faces[f + 1, 1 + flip] = edge_id[b1]
                faces[f + 1, 2 - flip] = edge_id[b2]
            f += 2
    return f, ties


@jit(inline="always")
def _crossing_at(u, v, fu, fv, level, positions, row):
    """``_edge_point`` (base 0) into ``positions[row]``, without making a view of it."""
    if fu >= level:
        a, b, t = u, v, _crossing(fu, fv, level)
    else:
        a, b, t = v, u, _crossing(fv, fu, level)
    for r in range(3):
        positions[row, r] = _COORDS[a, r] + t * (_COORDS[b, r] - _COORDS[a, r])


@jit(inline="always")
def _row_dist2(positions, r, s, metric):
    """``_dist2`` between rows r and s of ``positions``, without making views of them."""
    d0 = positions[r, 0] - positions[s, 0]
    d1 = positions[r, 1] - positions[s, 1]
    d2 = positions[r, 2] - positions[s, 2]
    return (metric[0, 0] * d0 * d0 + metric[1, 1] * d1 * d1 + metric[2, 2] * d2 * d2
            + 2.0 * (metric[0, 1] * d0 * d1 + metric[0, 2] * d0 * d2 + metric[1, 2] * d1 * d2))


@jit(inline="always")
def _tie_faces(lo, i, j, k, level, parity, tables, vals, map_lo, map_hi, cut_lo, cut_hi,
               points_lo, points_hi, ids_lo, ids_hi, first_lo, first_hi, f, end_face, faces, flip,
               n, work):
    """``_cell_layer`` for cell (i, j, k) with points at the level, its ``n`` triangles in
    ``work``: write those with three distinct vertices as faces from ``f`` on (crossings
    on a point at the level are the vertex its owner made) and return the next face, or
    -1 (see there)."""
    edge_owner, edge_slot = tables.edge_owner, tables.edge_slot
    positions, known, tris, edge_id, targets = work
    n_slots = ids_lo.shape[1] - 8
    n = _drop_degenerate(vals, level, parity, tables, tris, n, targets)
    edge_id[:] = -1
    for r in range(n):
        for c in range(3):
            edge = tris[r, c]
            if edge_id[edge] >= 0:
                continue
            point = targets[edge]
            if point < 0:  # the crossing's own vertex, made by the edge's owner
                owner = edge_owner[parity, edge]
                column = edge_slot[parity, edge]
            else:  # the vertex of the point at the level, made by the point's owner
                p0, p1, p2 = _COORDS[point, 0], _COORDS[point, 1], _COORDS[point, 2]
                owner = (p0 >> 1) << 2 | (p1 >> 1) << 1 | p2 >> 1
                column = n_slots + ((p0 & 1) << 2 | (p1 & 1) << 1 | p2 & 1)
            jj = j - lo[1] + (owner >> 1 & 1)
            kk = k - lo[2] + (owner & 1)
            if owner >> 2:
                owner_row = map_hi[jj, kk]
                if owner_row < 0 or not _owns(cut_hi, points_hi, owner_row, column, n_slots):
                    return -1
                edge_id[edge] = first_hi + ids_hi[owner_row, column]
            else:
                owner_row = map_lo[jj, kk]
                if owner_row < 0 or not _owns(cut_lo, points_lo, owner_row, column, n_slots):
                    return -1
                edge_id[edge] = first_lo + ids_lo[owner_row, column]
        if f < end_face:
            faces[f, 0] = edge_id[tris[r, 0]]
            faces[f, 1 + flip] = edge_id[tris[r, 1]]
            faces[f, 2 - flip] = edge_id[tris[r, 2]]
        f += 1
    return f


@jit(inline="always")
def _owns(cut, points, row, column, n_slots):
    """Whether the owner cell in ``row`` made the vertex of id column ``column``."""
    if column < n_slots:
        return (cut[row] >> column) & 1
    return (points[row] >> (column - n_slots)) & 1


@jit(**_JIT)
def _work_buffers(n_edges, n_tets):
    """Per-cell scratch of ``_cell_triangles``: positions, known, triangles, vertex ids,
    tie points."""
    return (np.empty((n_edges, 3)), np.zeros(n_edges, dtype=np.bool_),
            np.empty((2 * n_tets, 3), dtype=np.int64), np.empty(n_edges, dtype=np.int64),
            np.empty(n_edges, dtype=np.int64))


@jit(**_JIT)
def emit_layers(vol, level, aux, lo, hi, start, stop, tables, gate, cells, cases, first_cell,
                first_vertex, first_face, max_active, vertices, edge_ids, faces, affine, metric,
                flip):
    """Write the vertices owned by layers ``start..stop-1`` (and ``hi0`` if ``stop == hi0``)
    and the faces of cell layers ``start..stop-1``, at the places ``count_layers`` gave.
    Layer i's active cells and their corner cases are ``cells[first_cell[i - lo0]:
    first_cell[i - lo0 + 1]]`` and the same slice of ``cases``; for schemes that read
    only the corners (``aux`` None) ``corner_slots`` gives each case's cut owned slots.

    ``gate``: see ``_meshed`` (a cell it refuses makes no triangles, but its owner still
    makes the vertices of its cut edges: the caller drops those that no face uses).

    Returns (0, 0), or (problem, layer) where what count promised and emit found
    disagree (a bug: see ``EMIT_PROBLEMS``); nothing is written out of place either way.
    """
    m1 = hi[1] - lo[1] + 1
    m2 = hi[2] - lo[2] + 1
    inverse = 1.0 / m2
    n_slots = tables.slot_points.shape[0]
    rows = max(max_active, 1)
    cell_maps = np.full((2, m1, m2), -1, dtype=np.int32)  # -1: not an active cell
    cell_cut = np.empty((2, rows), dtype=np.int64)
    cell_points = np.empty((2, rows), dtype=np.uint8)
    cell_ids = np.empty((2, rows, n_slots + 8), dtype=np.int32)  # slots, then point slots
    cell_vals = np.empty((2, rows, 27))
    point = np.empty(3)
    taps = np.empty((4, 4, 4))  # _fill_cells' work space
    work = _work_buffers(tables.edge_points.shape[1], tables.tet_points.shape[1])
    for i in range(start, stop + 1):
        b = i & 1
        layer = i - lo[0]
        here = slice(first_cell[layer], first_cell[layer + 1])
        made = _vertex_layer(vol, level, aux, i, lo, hi, tables, cells[here], cases[here],
                             cell_maps[b], cell_cut[b], cell_points[b], cell_ids[b], cell_vals[b],
                             first_vertex[layer], first_vertex[layer + 1],
                             i < stop or i == hi[0], vertices, edge_ids, affine, point, taps)
        if made != first_vertex[layer + 1] - first_vertex[layer]:
            return VERTEX_COUNT, i
        if i == start:
            continue
        a = 1 - b  # cell layer i - 1 emits, with owner layers i - 1 and i numbered
        below = slice(first_cell[layer - 1], first_cell[layer])
        made = _cell_layer(lo, hi, i - 1, level, aux, tables, gate, cells[below], cases[below],
                           cell_vals[a], cell_maps[a], cell_maps[b], cell_cut[a], cell_cut[b],
                           cell_points[a], cell_points[b], cell_ids[a], cell_ids[b],
                           first_vertex[layer - 1], first_vertex[layer],
                           first_face[layer - 1], first_face[layer], faces, metric, flip, work)
        if made != first_face[layer] - first_face[layer - 1]:
            return (MISSING_VERTEX if made < 0 else FACE_COUNT), i - 1
        for cell in cells[below]:  # layer i + 1 reuses the map: only its own cells are listed
            jl, kl = _cell_position(cell, m2, inverse)
            cell_maps[a, jl, kl] = -1
    return 0, 0


@jit(**_JIT)
def drop_unused_vertices(vertices, faces, edge_ids):
    """Move the vertices some face uses (and their ``edge_ids``, if any) to the front, in
    their order, renumber ``faces`` to match, and return how many there are. A point at
    the level is made a vertex by its owner whether or not a triangle ends up using it
    (deciding would need every cell around it): those that none uses go here."""
    new_id = np.zeros(vertices.shape[0], dtype=np.int64)
    for f in range(faces.shape[0]):
        for c in range(3):
            new_id[faces[f, c]] = 1
    kept = 0
    for v in range(vertices.shape[0]):
        if new_id[v]:
            new_id[v] = kept
            for r in range(3):
                vertices[kept, r] = vertices[v, r]
            if edge_ids.size:
                edge_ids[kept] = edge_ids[v]
            kept += 1
    for f in range(faces.shape[0]):
        for c in range(3):
            faces[f, c] = new_id[faces[f, c]]
    return kept


@jit(inline="always")
def _world(affine, p, out):
    """World position of doubled-lattice point ``p``, relative to the affine's origin."""
    for r in range(3):
        out[r] = (affine[r, 0] * p[0] + affine[r, 1] * p[1] + affine[r, 2] * p[2]) * 0.5


@jit(inline="always")
def _accumulate(a, b, c, sums):
    """Add triangle (a, b, c)'s 6 x signed volume (about the origin) and 2 x area."""
    n0 = (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1])
    n1 = (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2])
    n2 = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    sums[0] += a[0] * n0 + a[1] * n1 + a[2] * n2
    sums[1] += np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    sums[2] += 1.0


@jit(**_JIT)
def measure_layers(vol, level, aux, lo, hi, first, last, tables, gate, affine, metric, out):
    """Volume and area of the surface of cell layers ``first..last-1`` without building it.

    ``out[i - lo0]`` = (6 x signed volume, 2 x area, triangles), in the world units of
    the 3x3 ``affine`` (``metric`` = its Gram matrix), about the centre of cell
    (lo0, lo1, lo2). The triangles are exactly those ``emit_layers`` writes.
    """
    used, edge_points = tables.used_points, tables.edge_points
    active, owns_level, inside, flags, flags_base, scratch, ring_layers, cells, cases = \
        _activity_buffers(vol, lo, hi, aux)
    cell_vals = np.empty((_FILL_ROWS, 27))
    taps = np.empty((4, 4, 4))  # _fill_cells' work space
    positions, known, tris, _, targets = _work_buffers(edge_points.shape[1],
                                                       tables.tet_points.shape[1])
    world = np.empty((edge_points.shape[1], 3))
    point = np.empty(3)
    sums = np.zeros(3)
    m2 = hi[2] - lo[2] + 1
    for i in range(first, last):
        n_active, _, _ = layer_activity(vol, level, aux, i, lo, hi, active, owns_level, inside,
                                     flags, flags_base, scratch, ring_layers, cells, cases)
        sums[:] = 0.0
        for row in range(n_active):
            if row % _FILL_ROWS == 0:
                _fill_cells(vol, i, lo, hi, cells[row:min(row + _FILL_ROWS, n_active)], aux,
                            used, cell_vals, taps)
            j = lo[1] + cells[row] // m2
            k = lo[2] + cells[row] % m2
            if j == hi[1] or k == hi[2] or not _meshed(gate, i, j, k):
                continue
            vals = cell_vals[row % _FILL_ROWS]
            parity = (i + j + k) & 1
            known[:] = False
            n = _cell_triangles(vals, level, parity, tables, metric, positions, known, tris)
            if _level_bits(vals, used, level):
                n = _drop_degenerate(vals, level, parity, tables, tris, n, targets)
            for r in range(n):  # the crossings the quads did not need yet
                for c in range(3):
                    edge = tris[r, c]
                    if not known[edge]:
                        u = edge_points[parity, edge, 0]
                        v = edge_points[parity, edge, 1]
                        _edge_point(u, v, vals[u], vals[v], level, positions[edge], 0, 0, 0)
                        known[edge] = True
            for r in range(n):  # world positions, about the centre of the first cell
                for c in range(3):
                    edge = tris[r, c]
                    p = positions[edge]
                    point[0] = p[0] + 2 * (i - lo[0]) - 1
                    point[1] = p[1] + 2 * (j - lo[1]) - 1
                    point[2] = p[2] + 2 * (k - lo[2]) - 1
                    _world(affine, point, world[edge])
                _accumulate(world[tris[r, 0]], world[tris[r, 1]], world[tris[r, 2]], sums)
        out[i - lo[0], 0] = sums[0]
        out[i - lo[0], 1] = sums[1]
        out[i - lo[0], 2] = sums[2]
