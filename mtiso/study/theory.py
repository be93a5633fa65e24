"""Closed-form errors of single-voxel objects (paper Figs. 4-7), checked by the kernels.

The scene: a circle (2D) or sphere (3D) of radius ``r`` centred on an even lattice
point ``c``, values ``h(x) = r - |x - c|``, level 0. For ``r`` small enough only ``c``
is inside: every other point a scheme uses is outside. Write ``g(p) = r - h(p)`` for
the depth of point ``p`` below ``r``: its distance from ``c`` for a lattice point, the
mean of its corners' distances for a linearly valued auxiliary point (so ``g`` does
not depend on ``r``). An edge from ``c`` to ``p`` is cut at
``t = h(c) / (h(c) - h(p)) = r / g(p)`` of its length.

2D: each triangle at ``c`` keeps the triangle spanned by its two cut points, of area
``(r/g1)(r/g2)`` times its own. 3D: each tet at ``c`` keeps the tet spanned by its
three cut points, of volume ``(r/g1)(r/g2)(r/g3)`` times its own (the exact volume of
``{linear interpolant >= 0}`` in a tet with one vertex inside). Summing over the
simplices at ``c`` gives ``r^2`` or ``r^3`` times a constant, so the relative error
``approximation / (pi r^2 or 4/3 pi r^3) - 1`` does not depend on ``r``.

Depths used below (linear aux): axis neighbour 1, face diagonal sqrt 2, body diagonal
sqrt 3, edge midpoint on an edge from c ``G_E = 1/2``, face centre of a face at c
``G_F = (0 + 1 + 1 + sqrt 2) / 4 = (2 + sqrt 2) / 4``, body centre of a cell at c
``G_B = (0 + 3 * 1 + 3 * sqrt 2 + sqrt 3) / 8``. The 2D cell centre has depth G_F.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from mtiso.extract import extract

SQRT2, SQRT3, PI = math.sqrt(2.0), math.sqrt(3.0), math.pi
G_E = 0.5
G_F = (2.0 + SQRT2) / 4.0
G_B = (3.0 + 3.0 * SQRT2 + SQRT3) / 8.0
DEFAULT_RADIUS = 0.4  # below every case's bound (the smallest is 48's r < 1/2)

# Each case: its closed-form ratio approximation / truth, derived in the comment above it.
# 2D (truth pi r^2), 4 quadrant cells around c:
# - 2e, c even: the diagonals through c are cut at t = r/sqrt2, i.e. at distance r: the
#   regular octagon inscribed in the circle, 8 triangles of (1/2) r^2 sin 45 deg:
#   area 2 sqrt2 r^2, ratio 2 sqrt2 / pi.
# - 2o, c even: c lies in one triangle per cell (legs 1, 1, area 1/2), cut at t = r on
#   both legs: 4 * (1/2) r^2 = 2 r^2 (a diamond), ratio 2 / pi.
# - 4: c lies in two triangles per cell (c, axis neighbour, centre; area 1/4), cut at
#   r/1 and r/G_F: 8 * (1/4) r^2 / G_F, ratio 2 / (pi G_F) = 8 / ((2 + sqrt2) pi).
# 3D (truth 4/3 pi r^3), 8 cells around c, ratio = (3 / (4 pi)) * sum vol(T) / prod g:
# - 5o, c even (paper case a): c is the tip of one corner tet per cell (volume 1/6)
#   with its 3 axis neighbours: 8 / 6, ratio 1 / pi (an octahedron).
# - 5e, c even (paper case b): per cell the central tet (volume 1/3, three face
#   diagonals: 1 / (3 * 2 sqrt2)) and 3 corner tets (volume 1/6, depths 1, sqrt2,
#   sqrt2: 1/12 each): 8 (1/(6 sqrt2) + 1/4) = 2 + 4/(3 sqrt2), ratio (3 + sqrt2)/(2 pi).
# - 6: Kuhn tets (volume 1/6) at cell corner 000 or 111: all 6, depths 1, sqrt2, sqrt3:
#   1/sqrt6 per cell; at the 6 other corners 2 tets with depths 1, 1, sqrt2: 1/(3 sqrt2)
#   per cell. Sum 2/sqrt6 + 2/sqrt2 = sqrt(2/3) + sqrt2, ratio (sqrt6 + 3 sqrt2)/(4 pi).
# - 12: tets (face triangle, body centre) of volume 1/12. At corners 000 and 111 all 3
#   faces' diagonals pass c: 6 tets (1, sqrt2, G_B); at the 6 others 1 face does (2 tets
#   1, sqrt2, G_B) and 2 do not (1 tet each: 1, 1, G_B). Sum (1 + sqrt2) / G_B,
#   ratio 3 (1 + sqrt2) / (4 pi G_B).
# - 24a: per cell 3 edge tets on the cube edges at c (volume 1/24, depths 1, G_F, G_F)
#   and its corner tet (volume 1/24, G_F, G_F, G_F): 8 (1/(8 G_F^2) + 1/(24 G_F^3)),
#   ratio (3 / (4 pi)) (1/G_F^2 + 1/(3 G_F^3)).
# - 24: per cell 6 tets (corner, corner, face centre, body centre; volume 1/24) at c,
#   depths 1, G_F, G_B: 8 * 6 / (24 G_F G_B) = 2 / (G_F G_B), ratio 3 / (2 pi G_F G_B).
# - 48: each of 24's tets at c is split at its cube-edge midpoint; the half at c
#   (volume 1/48) has depths G_E, G_F, G_B: 8 * 6 / (48 G_E G_F G_B), the same as 24
#   (with linear aux, 48 is 24's piecewise-linear function). Valid for r < G_E only.
CASES = (
    # name, dim, scheme, description, closed-form ratio, radius bound, paper's error
    ("2e", 2, "2e", "circle, diagonals through the even centre (Fig. 4b)",
     2 * SQRT2 / PI, 1.0, -0.100),
    ("2o", 2, "2o", "circle, diagonals beside the even centre: a diamond (Fig. 4a)",
     2 / PI, 1.0, -0.363),
    ("4", 2, "4", "circle, 4 triangles around the cell centre (Fig. 4c)",
     8 / ((2 + SQRT2) * PI), G_F, -0.254),
    ("5o", 3, "5o", "sphere, centre a corner-tet tip: an octahedron (Fig. 7a)",
     1 / PI, 1.0, -0.682),
    ("5e", 3, "5e", "sphere, centre on the central tets (Fig. 7b)",
     (3 + SQRT2) / (2 * PI), 1.0, -0.297),
    ("6", 3, "6", "sphere, Kuhn tets", (math.sqrt(6) + 3 * SQRT2) / (4 * PI), 1.0, None),
    ("12", 3, "12", "sphere, face diagonals + body centre",
     3 * (1 + SQRT2) / (4 * PI * G_B), 1.0, None),
    ("24a", 3, "24a", "sphere, face centres (Fig. 3a)",
     3 / (4 * PI) * (1 / G_F ** 2 + 1 / (3 * G_F ** 3)), G_F, -0.544),
    ("24", 3, "24", "sphere, face and body centres (Fig. 3b)",
     3 / (2 * PI * G_F * G_B), G_F, None),
    ("48", 3, "48", "sphere, edge, face and body centres",
     3 / (2 * PI * G_F * G_B), G_E, None),
)


def measured_ratio(dim, scheme, radius):
    """Approximation / truth for the single-voxel scene, by running the contourer or kernels."""
    if dim == 2:
        from mtiso.study.contour2d import contour_measures

        axis = np.arange(-4, 5, dtype=np.float64)  # centre at 0, an even lattice point
        image = radius - np.hypot(axis[:, None], axis[None, :])
        area, _ = contour_measures(image, 0.0, scheme)
        return area / (PI * radius ** 2)
    from mtiso.analysis.spheres import sphere_truth, sphere_volume

    data, _ = sphere_volume(radius)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        surface = extract(data, 0.0, scheme=scheme, aux="linear")
    return surface.volume / sphere_truth(radius)[0]


def theory_table(*, radius=DEFAULT_RADIUS):
    """Every single-voxel case: closed form, kernels, paper.

    Parameters
    ----------
    radius : float
        Radius of the measured scenes, in voxels; each case is measured only when
        ``radius`` is below its bound (else ``measured`` is None).

    Returns
    -------
    list of dict
        ``case``, ``dim``, ``scheme``, ``description``, ``valid_below`` (radius bound),
        ``radius``, ``closed_form``, ``measured``, ``paper`` (relative errors as fractions,
        negative = too small; ``paper`` None where the paper gives no figure).
    """
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}")
    rows = []
    for name, dim, scheme, description, ratio, bound, paper in CASES:
        measured = measured_ratio(dim, scheme, radius) - 1.0 if radius < bound else None
        rows.append({"case": name, "dim": dim, "scheme": scheme, "description": description,
                     "valid_below": bound, "radius": radius, "closed_form": ratio - 1.0,
                     "measured": measured, "paper": paper})
    return rows


def format_theory(rows):
    """The table for the terminal: one line per case, errors in percent."""
    def pct(x):
        return "-" if x is None else f"{100 * x:+.2f} %"

    header = (f"{'case':<5} {'dim':>3} {'closed form':>12} {'kernels':>10} {'paper':>9}  "
              f"{'valid for r <':>13}  scene")
    lines = [header]
    for row in rows:
        lines.append(f"{row['case']:<5} {row['dim']:>3} {pct(row['closed_form']):>12} "
                     f"{pct(row['measured']):>10} {pct(row['paper']):>9}  "
                     f"{row['valid_below']:>13.3f}  {row['description']}")
    lines.append(f"relative error of the area (2D) or volume (3D), negative = too small; "
                 f"measured at r = {rows[0]['radius']:g} with linear aux")
    return "\n".join(lines)
