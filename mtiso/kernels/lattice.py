"""The kernels' view of a volume, so that one compiled kernel serves every dtype and order.

numba compiles a function anew for every type of its arguments, and a 3D array's type
holds its dtype and its order: six kernel dtypes in C or F order would be twelve builds
of every kernel (about 15 s each). A ``Lattice`` instead holds the volume's memory as a
flat array in the field of its dtype (the other five fields are empty arrays), the
dtype's number in ``code``, and ``shape`` and ``strides`` (in values). Its type is the
same for every volume. Readers branch on ``code`` once per row, layer or cell and hand
the flat array of that dtype to a small loop compiled for each dtype (the dispatchers are
inlined, so that the Lattice, 49 machine words, is not passed to each call); every
value is converted to float64 before any arithmetic.
"""

from collections import namedtuple

import numpy as np

from mtiso.kernels import BOUNDSCHECK, KERNEL_DTYPES, jit

U8, I16, U16, I32, F32, F64 = range(6)  # positions in KERNEL_DTYPES
Lattice = namedtuple("Lattice", "code shape strides u8 i16 u16 i32 f32 f64")
_EMPTY = tuple(np.empty(0, dtype=dtype) for dtype in KERNEL_DTYPES)


def lattice(volume):
    """The Lattice of a C- or F-contiguous 3D array of a kernel dtype, native byte order
    (read in place, not copied)."""
    code = KERNEL_DTYPES.index(volume.dtype.type)
    fortran = volume.flags.f_contiguous and not volume.flags.c_contiguous
    flat = volume.reshape(-1, order="F" if fortran else "C")  # a view: no copy
    values = list(_EMPTY)
    values[code] = flat
    strides = tuple(s // volume.itemsize for s in volume.strides)
    return Lattice(code, tuple(volume.shape), strides, *values)


@jit(inline="always")
def value(vol, p):
    """Value number ``p`` of the volume's memory, as float64."""
    code = vol.code
    if code == F64:
        return vol.f64[p]
    if code == F32:
        return float(vol.f32[p])
    if code == I16:
        return float(vol.i16[p])
    if code == U16:
        return float(vol.u16[p])
    if code == U8:
        return float(vol.u8[p])
    return float(vol.i32[p])


@jit(inline="always")
def at(vol, i, j, k):
    """The value at lattice point (i, j, k), as float64."""
    if BOUNDSCHECK:  # a flat index can stay in bounds where (i, j, k) does not
        n0, n1, n2 = vol.shape
        if not (0 <= i < n0 and 0 <= j < n1 and 0 <= k < n2):
            raise IndexError("lattice point out of bounds")
    s = vol.strides
    return value(vol, i * s[0] + j * s[1] + k * s[2])


@jit()
def _flag_layer(values, strides, i, top, lo, hi, level, inside):
    n = 0
    s0, s1 = strides[0], strides[1]  # C order: axis 2 is contiguous
    width = hi[2] - lo[2] + 1
    for j in range(lo[1], hi[1] + 1):  # loops over slices vectorize, over offsets do not
        a = i * s0 + j * s1 + lo[2]
        b = top * s0 + j * s1 + lo[2]
        below = values[a:a + width]
        above = values[b:b + width]
        row = inside[j, lo[2]:hi[2] + 1]
        for k in range(width):
            row[k] = (below[k] >= level) | (above[k] >= level) << 1
            n += row[k] & 1
    return n


@jit(inline="always")
def flag_layer(vol, i, top, lo, hi, level, inside):
    """``inside[j, k]`` = (value at (i, j, k) >= level) | (value at (top, j, k) >= level)
    << 1 over the range ``lo..hi`` of axes 1 and 2 of a C-ordered volume; returns how many
    of layer i are."""
    code = vol.code
    if code == F64:
        return _flag_layer(vol.f64, vol.strides, i, top, lo, hi, level, inside)
    if code == F32:
        return _flag_layer(vol.f32, vol.strides, i, top, lo, hi, level, inside)
    if code == I16:
        return _flag_layer(vol.i16, vol.strides, i, top, lo, hi, level, inside)
    if code == U16:
        return _flag_layer(vol.u16, vol.strides, i, top, lo, hi, level, inside)
    if code == U8:
        return _flag_layer(vol.u8, vol.strides, i, top, lo, hi, level, inside)
    return _flag_layer(vol.i32, vol.strides, i, top, lo, hi, level, inside)


@jit()
def _flag_columns(values, strides, first, last, lo, hi, level, flags):
    s0, s1, s2 = strides
    for k in range(lo[2], hi[2] + 1):
        for j in range(lo[1], hi[1] + 1):
            a = first * s0 + j * s1 + k * s2
            column = values[a:a + last - first]
            out = flags[j, k]
            for x in range(last - first):
                out[x] = column[x] >= level


@jit(inline="always")
def flag_columns(vol, first, last, lo, hi, level, flags):
    """``flags[j, k, x - first]`` = value at (x, j, k) >= level for first <= x < last over
    the range ``lo..hi`` of axes 1 and 2 of a Fortran-ordered volume (along its columns)."""
    code = vol.code
    if code == F64:
        _flag_columns(vol.f64, vol.strides, first, last, lo, hi, level, flags)
    elif code == F32:
        _flag_columns(vol.f32, vol.strides, first, last, lo, hi, level, flags)
    elif code == I16:
        _flag_columns(vol.i16, vol.strides, first, last, lo, hi, level, flags)
    elif code == U16:
        _flag_columns(vol.u16, vol.strides, first, last, lo, hi, level, flags)
    elif code == U8:
        _flag_columns(vol.u8, vol.strides, first, last, lo, hi, level, flags)
    else:
        _flag_columns(vol.i32, vol.strides, first, last, lo, hi, level, flags)


@jit()  # not inlined in numba's IR: six copies in every caller took seconds to compile
def _corners(values, strides, i, j, k, e0, e1, e2, vals):
    s0, s1, s2 = strides
    p = i * s0 + j * s1 + k * s2
    if e0 and e1 and e2:  # a real cell: constant trip counts, unrolled
        for x in range(2):
            for y in range(2):
                for z in range(2):
                    vals[18 * x + 6 * y + 2 * z] = values[p + x * s0 + y * s1 + z * s2]
        return
    for x in range(1 + e0):
        for y in range(1 + e1):
            for z in range(1 + e2):
                vals[18 * x + 6 * y + 2 * z] = values[p + x * s0 + y * s1 + z * s2]


@jit(inline="always")
def corners(vol, i, j, k, e0, e1, e2, vals):
    """The corner values of cell (i, j, k) as float64 into ``vals`` (at their local points
    18 x + 6 y + 2 z); ``e*`` = 0 on a virtual axis, whose far corners are not read."""
    code = vol.code
    if code == F64:
        _corners(vol.f64, vol.strides, i, j, k, e0, e1, e2, vals)
    elif code == F32:
        _corners(vol.f32, vol.strides, i, j, k, e0, e1, e2, vals)
    elif code == I16:
        _corners(vol.i16, vol.strides, i, j, k, e0, e1, e2, vals)
    elif code == U16:
        _corners(vol.u16, vol.strides, i, j, k, e0, e1, e2, vals)
    elif code == U8:
        _corners(vol.u8, vol.strides, i, j, k, e0, e1, e2, vals)
    else:
        _corners(vol.i32, vol.strides, i, j, k, e0, e1, e2, vals)


@jit()
def _gather(values, strides, shape, i0, j0, k0, block):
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
                            block[a, b, c] = values[x * strides[0] + y * strides[1]
                                                    + z * strides[2]]


@jit(inline="always")
def gather(vol, i0, j0, k0, block):
    """``block[a, b, c]`` = the value at (i0 + a, j0 + b, k0 + c) as float64, for the
    points of an (n, n, n) block inside the volume (the others are left as they are)."""
    code = vol.code
    if code == F64:
        _gather(vol.f64, vol.strides, vol.shape, i0, j0, k0, block)
    elif code == F32:
        _gather(vol.f32, vol.strides, vol.shape, i0, j0, k0, block)
    elif code == I16:
        _gather(vol.i16, vol.strides, vol.shape, i0, j0, k0, block)
    elif code == U16:
        _gather(vol.u16, vol.strides, vol.shape, i0, j0, k0, block)
    elif code == U8:
        _gather(vol.u8, vol.strides, vol.shape, i0, j0, k0, block)
    else:
        _gather(vol.i32, vol.strides, vol.shape, i0, j0, k0, block)
