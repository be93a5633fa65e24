"""Values at doubled-lattice points (``aux`` rules of SCHEMES.md), jitted.

A point's value depends on the point alone (never on the cell asking), and is
always computed in the same order (axis 2, then 1, then 0), so neighbouring cells
get bit-identical values at shared points: the surface cannot crack between cells.

The linear rule is a mean of means; it never leaves the range of the corners it
averages, even in floating point (``(m + m) * 0.5 == m``, and rounding is
monotone). The kernels rely on that to skip cells whose corners agree.
"""

from mtiso.kernels import jit

LINEAR = 0
CUBIC = 1


@jit(inline="always")
def tap_start(g, n, aux):
    """(first lattice index, number of taps) for doubled coordinate ``g`` on an axis of ``n``."""
    base = g >> 1
    if g & 1 == 0:
        return base, 1
    if aux == CUBIC and base >= 1 and base + 2 <= n - 1:
        return base - 1, 4
    return base, 2


@jit(inline="always")
def _combine(count, x0, x1, x2, x3):
    if count == 2:
        return (x0 + x1) * 0.5
    # Catmull-Rom midpoint (-a + 9b + 9c - d) / 16, written to be exact on constants
    return (9.0 * (x1 + x2) - (x0 + x3)) * 0.0625


@jit(inline="always")
def _along2(block, i, j, s, count):
    if count == 1:
        return block[i, j, s]
    if count == 2:
        return _combine(2, block[i, j, s], block[i, j, s + 1], 0.0, 0.0)
    return _combine(4, block[i, j, s], block[i, j, s + 1], block[i, j, s + 2],
                    block[i, j, s + 3])


@jit(inline="always")
def _along1(block, i, s1, c1, s2, c2):
    x0 = _along2(block, i, s1, s2, c2)
    if c1 == 1:
        return x0
    x1 = _along2(block, i, s1 + 1, s2, c2)
    if c1 == 2:
        return _combine(2, x0, x1, 0.0, 0.0)
    return _combine(4, x0, x1, _along2(block, i, s1 + 2, s2, c2),
                    _along2(block, i, s1 + 3, s2, c2))


@jit()
def point_value(block, origin, shape, g0, g1, g2, aux):
    """Value at doubled-lattice point ``(g0, g1, g2)`` of a volume of ``shape`` under rule
    ``aux`` (LINEAR/CUBIC), from ``block``: the float64 values of the lattice points from
    ``origin`` on (4 along each axis hold every tap of the points of one cell)."""
    s0, c0 = tap_start(g0, shape[0], aux)
    s1, c1 = tap_start(g1, shape[1], aux)
    s2, c2 = tap_start(g2, shape[2], aux)
    s0 -= origin[0]
    s1 -= origin[1]
    s2 -= origin[2]
    x0 = _along1(block, s0, s1, c1, s2, c2)
    if c0 == 1:
        return x0
    x1 = _along1(block, s0 + 1, s1, c1, s2, c2)
    if c0 == 2:
        return _combine(2, x0, x1, 0.0, 0.0)
    return _combine(4, x0, x1, _along1(block, s0 + 2, s1, c1, s2, c2),
                    _along1(block, s0 + 3, s1, c1, s2, c2))
