"""Built-in analytic volumes: ``phantom:NAME[:key=value,...]``.

Each phantom samples a signed-distance-like field that is positive inside, zero
on the surface and negative outside, so level 0 is the analytic surface
(``truth.level = 0.0``). The volume's :class:`~mtiso.volume.GroundTruth` holds the
exact enclosed volume and area and the analytic outward unit normal as a function of
world points. The grid is centred on the world origin; ``offset`` moves the object.

Names and parameters (lengths in mm; vectors written ``AxBxC``):

- ``sphere``: ``radius`` (10)
- ``ellipsoid``: ``radii`` (12x9x6)
- ``torus``: ``major`` (10), ``minor`` (4); the axis is world z
- all: ``offset`` (0x0x0, the object's centre), ``spacing`` (1, or AxBxC),
  ``size`` (grid points per axis, N or AxBxC; default: the object plus a margin of
  3 voxels)
"""

from __future__ import annotations

import math

import numpy as np

from mtiso.errors import InputError
from mtiso.io.registry import Loader
from mtiso.io.sizes import check_memory, short_number
from mtiso.volume import GroundTruth, Volume


def ellipsoid_area(a, b, c, nodes=256):
    """Area of an ellipsoid by Gauss-Legendre in cos(theta) and the trapezoid rule in phi.

    The integrand is smooth and periodic, so both rules converge spectrally; with
    256 nodes the result is exact to rounding for axis ratios up to ~10.
    """
    u, weights = np.polynomial.legendre.leggauss(nodes)
    phi = np.linspace(0.0, 2 * np.pi, 2 * nodes, endpoint=False)
    uu, pp = np.meshgrid(u, phi, indexing="ij")
    s2 = 1.0 - uu ** 2
    density = np.sqrt((b * c) ** 2 * s2 * np.cos(pp) ** 2 + (a * c) ** 2 * s2 * np.sin(pp) ** 2
                      + (a * b * uu) ** 2)
    return float((density.mean(axis=1) * 2 * np.pi) @ weights)


class _Sphere:
    defaults = {"radius": 10.0}

    def __init__(self, radius):
        if radius <= 0:
            raise ValueError(f"radius must be positive, got {radius}")
        self.radius = radius
        self.extent = (radius,) * 3
        self.truth = {"volume": 4.0 / 3.0 * math.pi * radius ** 3,
                      "area": 4.0 * math.pi * radius ** 2}

    def field(self, p):
        return self.radius - np.linalg.norm(p, axis=-1)

    def normal(self, p):
        return p / np.linalg.norm(p, axis=-1, keepdims=True)


class _Ellipsoid:
    defaults = {"radii": (12.0, 9.0, 6.0)}

    def __init__(self, radii):
        self.radii = np.asarray(radii, float)
        if self.radii.shape != (3,) or self.radii.min() <= 0:
            raise ValueError(f"radii must be 3 positive lengths, got {radii}")
        self.extent = tuple(self.radii)
        a, b, c = self.radii
        self.truth = {"volume": 4.0 / 3.0 * math.pi * a * b * c,
                      "area": ellipsoid_area(a, b, c)}

    def field(self, p):
        # (1 - |p / radii|) scaled by the smallest radius: a distance near the surface
        return self.radii.min() * (1.0 - np.linalg.norm(p / self.radii, axis=-1))

    def normal(self, p):
        n = p / self.radii ** 2
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


class _Torus:
    defaults = {"major": 10.0, "minor": 4.0}

    def __init__(self, major, minor):
        if not 0 < minor < major:
            raise ValueError(f"need 0 < minor < major, got major={major}, minor={minor}")
        self.major, self.minor = major, minor
        self.extent = (major + minor, major + minor, minor)
        self.truth = {"volume": 2 * math.pi ** 2 * major * minor ** 2,
                      "area": 4 * math.pi ** 2 * major * minor}

    def _tube_offset(self, p):
        rho = np.hypot(p[..., 0], p[..., 1])
        return rho, np.stack([rho - self.major, p[..., 2]], axis=-1)

    def field(self, p):
        _, q = self._tube_offset(p)
        return self.minor - np.linalg.norm(q, axis=-1)

    def normal(self, p):
        rho, q = self._tube_offset(p)
        radial = p[..., :2] / np.maximum(rho, 1e-300)[..., None]
        n = np.concatenate([radial * q[..., :1], q[..., 1:]], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


SHAPES = {"sphere": _Sphere, "ellipsoid": _Ellipsoid, "torus": _Torus}
_SLAB_POINTS = 1 << 21  # lattice points sampled at a time
_COMMON = {"offset": (0.0, 0.0, 0.0), "spacing": (1.0, 1.0, 1.0), "size": None}


_SCALARS = ("radius", "major", "minor")  # one length each; the others take 1 or 3 values


def _parse_value(spec, key, text):
    parts = text.lower().split("x")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        raise InputError(spec, f"{key}={text!r} is not a number (or AxBxC)") from None
    if not all(math.isfinite(n) for n in numbers):
        raise InputError(spec, f"{key}={text} is not a finite number")
    if key in _SCALARS and len(numbers) != 1:
        raise InputError(spec, f"{key} takes one number, got {text}")
    return numbers[0] if len(numbers) == 1 else tuple(numbers)


def parse_spec(spec: str):
    """Split ``phantom:NAME[:key=value,...]`` into the name and the parameters.

    Raises
    ------
    InputError
        Unknown name or parameter, or a value that is not a number.
    """
    parts = spec.split(":", 2)
    name = parts[1].strip().lower() if len(parts) > 1 else ""
    if name not in SHAPES:
        raise InputError(spec, f"unknown phantom {name!r} (known: {', '.join(SHAPES)})")
    params = dict(SHAPES[name].defaults) | _COMMON
    given = set()
    for item in filter(None, (parts[2].split(",") if len(parts) > 2 else [])):
        key, sep, value = item.partition("=")
        key = key.strip().lower()
        if key == "center":
            key = "offset"
        if not sep or key not in params:
            raise InputError(spec, f"unknown phantom parameter {item!r} "
                                   f"(known: {', '.join(params)})")
        if key in given:
            raise InputError(spec, f"{key} is given twice")
        given.add(key)
        params[key] = _parse_value(spec, key, value)
    return name, params


def _vector(spec, key, value, length=3):
    vector = np.broadcast_to(np.asarray(value, float), (length,)) if np.ndim(value) == 0 \
        else np.asarray(value, float)
    if vector.shape != (length,):
        raise InputError(spec, f"{key} needs 1 or {length} values, got {value}")
    return vector


def phantom(spec: str):
    """Sample the phantom described by ``spec`` (see the module docstring).

    Returns
    -------
    Volume
        ``data`` float64 (n0, n1, n2), ``space="RAS"``, ``format="phantom"``,
        ``meta`` with ``"truth"`` {"volume", "area"} (mm^3, mm^2), ``"level"`` 0.0,
        ``"normal"`` (callable, world points (n, 3) -> unit normals (n, 3)),
        ``"phantom"`` (the name) and ``"params"``.

    Raises
    ------
    InputError
        A bad spec, or an object that does not fit in the grid.
    """
    name, params = parse_spec(spec)
    shape_params = {k: v for k, v in params.items() if k not in _COMMON}
    try:
        shape = SHAPES[name](**shape_params)
    except (TypeError, ValueError) as err:
        raise InputError(spec, str(err)) from None
    except OverflowError:  # its volume or area beyond float64
        raise InputError(spec, f"the {name} is too large to measure in float64") from None
    offset = _vector(spec, "offset", params["offset"])
    spacing = _vector(spec, "spacing", params["spacing"])
    if spacing.min() <= 0:
        raise InputError(spec, f"spacing must be positive, got {params['spacing']}")
    reach = np.asarray(shape.extent) + np.abs(offset)
    if params["size"] is None:  # Python ints: a huge radius must not wrap around
        size = [2 * math.ceil(r / s) + 7 for r, s in zip(reach, spacing)]
    else:
        wanted = _vector(spec, "size", params["size"])
        if wanted.min() < 2 or np.any(wanted != np.round(wanted)):
            raise InputError(spec, f"size must be integers >= 2, got {params['size']}")
        size = [int(n) for n in wanted]
    grid = "x".join(map(short_number, size))
    rows = max(1, _SLAB_POINTS // (size[1] * size[2]))
    check_memory(spec, 8 * math.prod(size) + 40 * rows * size[1] * size[2],
                 f"a {grid} float64 phantom")
    if any(r >= (min(n, 2 ** 63) - 1) / 2 * s for r, n, s in zip(reach, size, spacing)):
        raise InputError(spec, f"the {name} does not fit in a grid of {grid} points at "
                               f"spacing {'x'.join(f'{s:g}' for s in spacing)}")
    params["size"] = tuple(size)
    size = np.array(size)
    affine = np.diag([*spacing, 1.0])
    affine[:3, 3] = -(size - 1) / 2 * spacing
    axes = [affine[a, 3] + spacing[a] * np.arange(size[a]) for a in range(3)]
    data = np.empty(tuple(size))
    for first in range(0, size[0], rows):  # in slabs: the points take 3x the field's memory
        slab = np.stack(np.meshgrid(axes[0][first:first + rows], axes[1], axes[2],
                                    indexing="ij"), axis=-1)
        data[first:first + rows] = shape.field(slab - offset)

    def normal(world_points):
        return shape.normal(np.asarray(world_points, float) - offset)

    meta = {"phantom": name,
            "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}}
    truth = GroundTruth(level=0.0, volume=float(shape.truth["volume"]),
                        area=float(shape.truth["area"]), normal=normal)
    return Volume(data=data, affine=affine, space="RAS", source=spec, format="phantom",
                  meta=meta, truth=truth)


def read_phantom(spec):
    return phantom(str(spec))


LOADERS = [Loader("phantom", (), None, read_phantom, ())]
