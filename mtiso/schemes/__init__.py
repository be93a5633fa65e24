"""Tetrahedronization schemes as data over the doubled lattice.

Every point a scheme uses has integer local coordinates ``p`` in ``{0, 1, 2}^3``
(half-cell units): corners are all-even, edge midpoints have one odd coordinate,
face centres two, the body centre three (see ``SCHEMES.md``). A scheme is a list of
tetrahedra per cell parity (``(i + j + k) % 2``; only the 5-tet schemes depend on it).
Everything the kernels need (cell edges, edge ownership, the marching table) is
derived from these lists by :mod:`mtiso.schemes.tables`; a new scheme is a new list.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field

import numpy as np

from mtiso.schemes.tables import SchemeTables, build_tables


def _corner(x, y, z):
    return (2 * x, 2 * y, 2 * z)


BODY = (1, 1, 1)
CORNERS = [_corner(*c) for c in itertools.product((0, 1), repeat=3)]


def _faces():
    """The 6 cube faces as (centre, corners in cyclic order)."""
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for side in (0, 2):
            centre = [1, 1, 1]
            centre[axis] = side
            ring = []
            for du, dv in ((0, 0), (2, 0), (2, 2), (0, 2)):
                p = [0, 0, 0]
                p[axis], p[u], p[v] = side, du, dv
                ring.append(tuple(p))
            faces.append((tuple(centre), ring))
    return faces


def _five(central_parity):
    """5 tets: the central tet on the corners of one parity, 4 tets at the others."""
    central = [c for c in itertools.product((0, 1), repeat=3) if sum(c) % 2 == central_parity]
    tips = [c for c in itertools.product((0, 1), repeat=3) if sum(c) % 2 != central_parity]
    tets = [[_corner(*c) for c in central]]
    for tip in tips:
        nbrs = [tuple(t ^ (a == axis) for a, t in enumerate(tip)) for axis in range(3)]
        tets.append([_corner(*tip)] + [_corner(*n) for n in nbrs])
    return tets


def _six():
    tets = []
    for perm in itertools.permutations(range(3)):
        p = [0, 0, 0]
        path = [tuple(p)]
        for axis in perm:
            p[axis] = 2
            path.append(tuple(p))
        tets.append(path)
    return tets


def _twelve():
    tets = []
    for _, ring in _faces():
        # ring[0] and ring[2] are the face's lowest and highest corners
        tets.append([ring[0], ring[1], ring[2], BODY])
        tets.append([ring[0], ring[2], ring[3], BODY])
    return tets


def _twenty_four_b():
    return [[ring[m], ring[(m + 1) % 4], centre, BODY]
            for centre, ring in _faces() for m in range(4)]


def _forty_eight():
    tets = []
    for ci, cj, face, body in _twenty_four_b():
        mid = tuple((a + b) // 2 for a, b in zip(ci, cj))
        tets.append([ci, mid, face, body])
        tets.append([mid, cj, face, body])
    return tets


def _twenty_four_a():
    faces = _faces()
    centres_with = lambda point: [c for c, ring in faces if point in ring]  # noqa: E731
    tets = []
    for a, b in itertools.combinations(CORNERS, 2):
        if sum(x != y for x, y in zip(a, b)) == 1:  # a cube edge
            shared = [c for c in centres_with(a) if c in centres_with(b)]
            tets.append([a, b] + shared)
    for corner in CORNERS:
        tets.append([corner] + centres_with(corner))
    # the octahedron of face centres, split around its axis-2 diagonal
    bottom, top = (1, 1, 0), (1, 1, 2)
    equator = [(0, 1, 1), (1, 0, 1), (2, 1, 1), (1, 2, 1)]
    for m in range(4):
        tets.append([bottom, top, equator[m], equator[(m + 1) % 4]])
    return tets


@dataclass(frozen=True)
class Scheme:
    """One tetrahedronization scheme.

    Attributes
    ----------
    name : str
        Canonical name (``"6"``, ``"24a"``...).
    tets : int
        Tetrahedra per cell.
    points : str
        Which doubled-lattice points it uses.
    aliases : tuple of str
        Other accepted names.
    description : str
        One-line definition.
    """

    name: str
    tets: int
    points: str
    description: str
    aliases: tuple = ()
    _by_parity: tuple = field(default=(), repr=False)

    def tet_points(self, parity: int = 0) -> np.ndarray:
        """Tet corners of a cell of the given parity, int array of shape (tets, 4, 3).

        Local doubled-lattice coordinates in ``{0, 1, 2}``; every tet is positively
        oriented (``det(p1 - p0, p2 - p0, p3 - p0) > 0``).
        """
        return self.tables.tets[parity].copy()

    @property
    def tables(self) -> SchemeTables:
        """The kernels' tables (:func:`scheme_tables`), built on first use."""
        return _tables(self.name)

    @property
    def corners_only(self) -> bool:
        """True when the tets use only the cell's corners (no auxiliary points, so the
        aux rule changes nothing)."""
        return all(c % 2 == 0 for tets in self._by_parity for tet in tets for point in tet
                   for c in point)

    @property
    def mirror_axes(self) -> int:
        """The mirror symmetry of the tets about an even lattice point: 3 when reflecting
        in each axis plane through it maps them onto themselves, 1 when only the point
        inversion does, else 0. A shape symmetric about that point is measured on the
        octant (3) or half (1) of the cells that this allows."""
        tets = _tets_around_even_point(self._by_parity)
        if all(_reflected(tets, (axis,)) == tets for axis in range(3)):
            return 3
        return 1 if _reflected(tets, (0, 1, 2)) == tets else 0


def _tets_around_even_point(by_parity) -> set:
    """The tets of the 8 cells around the lattice point 0 (even), in doubled global
    coordinates, each as a set of its 4 points."""
    tets = set()
    for cell in itertools.product((-1, 0), repeat=3):
        for tet in by_parity[sum(cell) % 2]:
            tets.add(frozenset(tuple(2 * c + p for c, p in zip(cell, point)) for point in tet))
    return tets


def _reflected(tets, axes) -> set:
    return {frozenset(tuple(-c if a in axes else c for a, c in enumerate(point))
                      for point in tet) for tet in tets}


def _scheme(name, points, description, by_parity, aliases=()):
    return Scheme(name=name, tets=len(by_parity[0]), points=points, description=description,
                  aliases=tuple(aliases), _by_parity=tuple(by_parity))


_FIVE_E = (_five(0), _five(1))  # even corners of a parity-1 cell are its odd local corners
SCHEMES = {
    s.name: s
    for s in (
        _scheme("5e", "corners", "central tet on the 4 even corners, 4 tets at the odd corners",
                _FIVE_E, aliases=("5",)),
        _scheme("5o", "corners", "central tet on the 4 odd corners, 4 tets at the even corners",
                _FIVE_E[::-1]),
        _scheme("6", "corners", "Kuhn/Freudenthal: 6 tets along the main diagonal", (_six(),) * 2),
        _scheme("12", "corners + body centre",
                "each face split by its low-high diagonal, triangles joined to the body centre",
                (_twelve(),) * 2),
        _scheme("24a", "corners + face centres",
                "12 edge tets, 8 corner tets, central octahedron split around axis 2 (paper Fig. 3a)",
                (_twenty_four_a(),) * 2),
        _scheme("24", "corners + face centres + body centre",
                "each face split into 4 by its centre, joined to the body centre (paper Fig. 3b)",
                (_twenty_four_b(),) * 2, aliases=("24b",)),
        _scheme("48", "corners + edge midpoints + face centres + body centre",
                "every tet of 24 split at its cube-edge midpoint", (_forty_eight(),) * 2),
    )
}
_ALIASES = {alias: s.name for s in SCHEMES.values() for alias in (s.name, *s.aliases)}

AUX = ("linear", "cubic")


def canonical_scheme(name) -> str:
    """The canonical name of a scheme or alias; ValueError for an unknown one."""
    try:
        return _ALIASES[str(name)]
    except KeyError:
        raise ValueError(
            f"unknown scheme {name!r}; choose one of {', '.join(sorted(_ALIASES))}") from None


def scheme_tables(name) -> SchemeTables:
    """The kernels' tables of a scheme or alias, built (and checked) on first use, then
    cached; ValueError for an unknown name."""
    return _tables(canonical_scheme(name))


@functools.cache  # building all seven at import was most of `import mtiso`
def _tables(name) -> SchemeTables:
    return build_tables(SCHEMES[name]._by_parity)


__all__ = ["SCHEMES", "AUX", "Scheme", "canonical_scheme", "scheme_tables"]
