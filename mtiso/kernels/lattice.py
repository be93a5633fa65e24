"""The kernels' view of a volume, so that one compiled kernel serves every dtype and order.

numba compiles a function anew for every type of its arguments, and a 3D array's type
holds its dtype and its order: six kernel dtypes in C or F order would be twelve builds
of every kernel (about 15 s each). A ``Lattice`` instead holds the volume's memory as a
flat array in the field of its dtype (the other five fields are empty arrays), the
dtype's number in ``code``, and ``shape`` and ``strides`` (in values). Its type is the
same for every volume. The array may be a block of a bigger lattice (``close``'s
padded volume, made a slab at a time): ``shape`` is then the whole lattice's, and the
value at (i, j, k) is at ``i * s0 + j * s1 + k * s2 - base`` in the block; the kernels
read only points the block holds. Readers branch on ``code`` once per layer or row (never per cell:
that made count and emit up to 1.4x slower) and hand the flat array of that dtype to a
small loop compiled for each dtype (the dispatchers are inlined, so that the Lattice, 49
machine words, is not passed to each call); every value is converted to float64 before
any arithmetic.
"""

from collections import namedtuple

import numpy as np

from mtiso.kernels import KERNEL_DTYPES, jit

U8, I16, U16, I32, F32, F64 = range(6)  # positions in KERNEL_DTYPES
Lattice = namedtuple("Lattice", "code shape strides base u8 i16 u16 i32 f32 f64")
_EMPTY = tuple(np.empty(0, dtype=dtype) for dtype in KERNEL_DTYPES)


def lattice(volume, *, origin=(0, 0, 0), shape=None):
    """The Lattice of a C- or F-contiguous 3D array of a kernel dtype, native byte order
    (read in place, not copied): the whole lattice, or its block from ``origin`` on of a
    lattice of ``shape``."""
    code = KERNEL_DTYPES.index(volume.dtype.type)
    fortran = volume.flags.f_contiguous and not volume.flags.c_contiguous
    flat = volume.reshape(-1, order="F" if fortran else "C")  # a view: no copy
    values = list(_EMPTY)
    values[code] = flat
    strides = tuple(s // volume.itemsize for s in volume.strides)
    base = sum(o * s for o, s in zip(origin, strides))
    return Lattice(code, tuple(volume.shape if shape is None else shape), strides, base,
                   *values)


@jit(inline="always")
def read(values, p):
    """``values[p]`` as float64. The index is made unsigned: numba then does not test it for
    a negative index to wrap, a test that kept the curvature loop from vectorizing (3x
    slower than on a 3D array, whose indices it can bound)."""
    return float(values[np.uint64(p)])


@jit()
def _flag_layer(values, strides, base, i, top, lo, hi, level, inside):
    n = 0
    ties = False
    s0, s1 = strides[0], strides[1]  # C order: axis 2 is contiguous
    width = hi[2] - lo[2] + 1
    for j in range(lo[1], hi[1] + 1):  # loops over slices vectorize, over offsets do not
        a = i * s0 + j * s1 + lo[2] - base
        b = top * s0 + j * s1 + lo[2] - base
        below = values[a:a + width]
        above = values[b:b + width]
        row = inside[j, lo[2]:hi[2] + 1]
        tie = False
        for k in range(width):
            row[k] = (below[k] >= level) | (above[k] >= level) << 1
            n += int(row[k] & 1)  # int: a uint8 sum in plain Python (kernels.interpreted)
            tie |= (below[k] == level) | (above[k] == level)
        if tie:  # rare: apart, so that the loop above stays as fast as it was without
            for k in range(width):
                row[k] |= (below[k] == level) << 2 | (above[k] == level) << 3
            ties = True
    return n, ties


@jit(inline="always")
def flag_layer(vol, i, top, lo, hi, level, inside):
    """``inside[j, k]`` = (value at (i, j, k) >= level) | (value at (top, j, k) >= level)
    << 1, and bits 2 and 3 the same for ``== level``, over the range ``lo..hi`` of axes 1
    and 2 of a C-ordered volume; returns how many of layer i are inside, and whether any
    of the two layers is at the level."""
    code = vol.code
    if code == F64:
        return _flag_layer(vol.f64, vol.strides, vol.base, i, top, lo, hi, level, inside)
    if code == F32:
        return _flag_layer(vol.f32, vol.strides, vol.base, i, top, lo, hi, level, inside)
    if code == I16:
        return _flag_layer(vol.i16, vol.strides, vol.base, i, top, lo, hi, level, inside)
    if code == U16:
        return _flag_layer(vol.u16, vol.strides, vol.base, i, top, lo, hi, level, inside)
    if code == U8:
        return _flag_layer(vol.u8, vol.strides, vol.base, i, top, lo, hi, level, inside)
    return _flag_layer(vol.i32, vol.strides, vol.base, i, top, lo, hi, level, inside)


@jit()
def _flag_columns(values, strides, base, first, last, lo, hi, level, flags):
    s0, s1, s2 = strides
    for k in range(lo[2], hi[2] + 1):
        for j in range(lo[1], hi[1] + 1):
            a = first * s0 + j * s1 + k * s2 - base
            column = values[a:a + last - first]
            out = flags[j, k]
            tie = False
            for x in range(last - first):
                out[x] = column[x] >= level
                tie |= column[x] == level
            if tie:  # rare: apart, so that the loop above stays as fast as it was without
                for x in range(last - first):
                    out[x] |= (column[x] == level) << 1


@jit(inline="always")
def flag_columns(vol, first, last, lo, hi, level, flags):
    """``flags[j, k, x - first]`` = (value at (x, j, k) >= level) | (== level) << 1 for
    first <= x < last over the range ``lo..hi`` of axes 1 and 2 of a Fortran-ordered
    volume (along its columns)."""
    code = vol.code
    if code == F64:
        _flag_columns(vol.f64, vol.strides, vol.base, first, last, lo, hi, level, flags)
    elif code == F32:
        _flag_columns(vol.f32, vol.strides, vol.base, first, last, lo, hi, level, flags)
    elif code == I16:
        _flag_columns(vol.i16, vol.strides, vol.base, first, last, lo, hi, level, flags)
    elif code == U16:
        _flag_columns(vol.u16, vol.strides, vol.base, first, last, lo, hi, level, flags)
    elif code == U8:
        _flag_columns(vol.u8, vol.strides, vol.base, first, last, lo, hi, level, flags)
    else:
        _flag_columns(vol.i32, vol.strides, vol.base, first, last, lo, hi, level, flags)


@jit(inline="always")
def corners(values, strides, base, i, j, k, e0, e1, e2, vals):
    """The corner values of cell (i, j, k) of the flat ``values`` (one dtype) as float64
    into ``vals`` (at their local points 18 x + 6 y + 2 z); ``e*`` = 0 on a virtual axis,
    whose far corners are not read."""
    s0, s1, s2 = strides
    p = i * s0 + j * s1 + k * s2 - base
    if e0 and e1 and e2:  # a real cell: constant trip counts, unrolled
        for x in range(2):
            for y in range(2):
                for z in range(2):
                    vals[18 * x + 6 * y + 2 * z] = read(values, p + x * s0 + y * s1 + z * s2)
        return
    for x in range(1 + e0):
        for y in range(1 + e1):
            for z in range(1 + e2):
                vals[18 * x + 6 * y + 2 * z] = read(values, p + x * s0 + y * s1 + z * s2)


@jit(inline="always")
def gather(values, strides, base, shape, i0, j0, k0, block):
    """``block[a, b, c]`` = the value at (i0 + a, j0 + b, k0 + c) of the flat ``values``
    (one dtype) as float64, for the points of an (n, n, n) block inside the volume (the
    others are left as they are)."""
    n = block.shape[0]
    for a in range(n):
        x = i0 + a
        if 0 <= x < shape[0]:
            for b in range(n):
                y = j0 + b
                if 0 <= y < shape[1]:
                    for c in range(n):
                        z = k0 + c
                        if 0 <= z < shape[2]:
                            block[a, b, c] = read(values, x * strides[0] + y * strides[1]
                                                  + z * strides[2] - base)
