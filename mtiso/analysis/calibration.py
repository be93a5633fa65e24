"""Sphere calibration: the expected relative error of an object of a given size.

For a scheme and aux rule, spheres of radius ``r`` (voxels) are extracted at
:data:`OFFSETS` sub-voxel centre positions; the mean (bias) and root-mean-square of the
relative volume and area errors are stored per radius. A component of equivalent radius
``r`` then gets the error of the sphere of that radius: interpolated in ``log r``
inside the table, and beyond it by the ``1/r^2`` law of a linear interpolant's error on
a surface of curvature ``1/r``.

The tables of every shipped scheme x aux come with the package
(``calibration.json`` beside this module; ``python scripts/make_calibration.py``
regenerates it), so a report computes nothing. Any other table is computed on first
use and cached in memory and on disk (one small JSON per scheme and aux, keyed by the
mtiso version); a cache file that is not a valid table is rebuilt.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from mtiso.errors import OutputError
from mtiso.extract import measure
from mtiso.io.export import make_folder, write_atomic

RADII = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)
# sub-voxel centre offsets: the first points of the 3D Halton sequence (bases 2, 3, 5)
OFFSETS = tuple(tuple(float(x) for x in o) for o in (
    (0.5, 1 / 3, 0.2), (0.25, 2 / 3, 0.4), (0.75, 1 / 9, 0.6), (0.125, 4 / 9, 0.8),
    (0.625, 7 / 9, 0.04), (0.375, 2 / 9, 0.24), (0.875, 5 / 9, 0.44), (0.0625, 8 / 9, 0.64),
))
UNRELIABLE_ABOVE = 0.05  # relative error (fraction) above which a size is flagged
_FORMAT = 1  # bump when the table's content or meaning changes
MEASURES = ("volume_bias", "volume_rms", "area_bias", "area_rms")
SHIPPED = Path(__file__).with_name("calibration.json")

_memory: dict = {}  # (scheme, aux) -> table, for this process


def forget_tables():
    """Forget the tables held in memory, so that the next :func:`calibration_table` of each
    reads the shipped or cached file again (or computes it)."""
    _memory.clear()


def cache_dir() -> Path:
    """Where calibration tables live: ``$MTISO_CACHE_DIR``, else the user cache dir."""
    if os.environ.get("MTISO_CACHE_DIR"):
        return Path(os.environ["MTISO_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mtiso"


def cache_path(scheme, aux):
    """The file the computed calibration of ``scheme`` and ``aux`` is cached in."""
    from mtiso import __version__

    return cache_dir() / f"calibration-{__version__}-f{_FORMAT}-{scheme}-{aux}.json"


def compute_table(scheme, aux, *, radii=RADII, offsets=OFFSETS):
    """Measure the sphere errors for one scheme and aux.

    Returns
    -------
    dict
        ``radius`` (list, voxels) and, per radius, ``volume_bias``, ``volume_rms``,
        ``area_bias``, ``area_rms`` (lists of relative errors as fractions).
    """
    from mtiso.analysis.spheres import sphere_truth, sphere_volume

    table = {"radius": list(radii), **{name: [] for name in MEASURES}}
    for radius in radii:
        true_volume, true_area = sphere_truth(radius)
        volume_errors, area_errors = [], []
        for offset in offsets:
            data, _ = sphere_volume(radius, offset=offset)
            measured = measure(data, 0.0, scheme=scheme, aux=aux)  # 0 when empty
            volume_errors.append(measured.volume / true_volume - 1.0)
            area_errors.append(measured.area / true_area - 1.0)
        for name, errors in (("volume", volume_errors), ("area", area_errors)):
            errors = np.asarray(errors)
            table[f"{name}_bias"].append(float(errors.mean()))
            table[f"{name}_rms"].append(float(np.sqrt(np.mean(errors ** 2))))
    return table


def is_valid_table(table) -> bool:
    """True when ``table`` has a finite value per radius of :data:`RADII` for every measure."""
    if not isinstance(table, dict) or table.get("radius") != list(RADII):
        return False
    for name in MEASURES:
        values = table.get(name)
        if not (isinstance(values, list) and len(values) == len(RADII)
                and all(isinstance(v, float) and math.isfinite(v) for v in values)):
            return False
    return True


@functools.lru_cache(maxsize=1)
def shipped_tables() -> dict:
    """The tables shipped with the package, ``{(scheme, aux): table}``.

    Empty when the file is missing or was made with other :data:`RADII`,
    :data:`OFFSETS` or format: then every table is computed (and cached) as needed.
    """
    try:
        document = json.loads(SHIPPED.read_text())
    except (OSError, ValueError):
        return {}
    if not (isinstance(document, dict) and document.get("format") == _FORMAT
            and document.get("radii") == list(RADII)
            and document.get("offsets") == [list(o) for o in OFFSETS]
            and isinstance(document.get("tables"), dict)):
        return {}
    tables = {}
    for key, table in document["tables"].items():
        scheme, _, aux = key.partition("/")
        if is_valid_table(table):
            tables[(scheme, aux)] = {name: table[name] for name in ("radius",) + MEASURES}
    return tables


def calibration_table(scheme, aux):
    """The table for ``scheme`` and ``aux``: from memory, the package, the disk cache, or
    computed (then cached).

    Parameters
    ----------
    scheme : str
        Canonical scheme name (as in ``Surface.scheme``).
    aux : {"linear", "cubic"}

    Returns
    -------
    dict
        See :func:`compute_table`; plus ``"cached"``: where it came from
        (``"memory"``, ``"shipped"``, ``"disk"`` or ``"computed"``).
    """
    key = (scheme, aux)
    if key in _memory:
        return dict(_memory[key], cached="memory")
    table, source = shipped_tables().get(key), "shipped"
    if table is None:
        path = cache_path(scheme, aux)
        try:
            table, source = json.loads(path.read_text()), "disk"
        except (OSError, ValueError):
            pass
        if not is_valid_table(table):  # missing, or valid JSON of the wrong shape
            table, source = compute_table(scheme, aux), "computed"
            _write_cache(path, json.dumps(table))
    _memory[key] = table
    return dict(table, cached=source)


def _write_cache(path, text):
    """Write the cache file if we can (atomically, replacing a wrong one, never what is
    not a regular file); an unwritable cache only costs recomputation."""
    try:
        make_folder(path)
        write_atomic(path, text.encode(), force=True)
    except OutputError:
        pass


def estimate(table, radius):
    """Expected relative errors of an object of equivalent radius ``radius`` voxels.

    Returns
    -------
    dict
        ``volume_bias``, ``volume_rms``, ``area_bias``, ``area_rms`` (fractions).
    """
    radii = np.asarray(table["radius"])
    out = {}
    for name in MEASURES:
        values = np.asarray(table[name])
        if radius > radii[-1]:
            out[name] = float(values[-1] * (radii[-1] / radius) ** 2)
        else:
            log_r = math.log(max(radius, radii[0]))
            out[name] = float(np.interp(log_r, np.log(radii), values))
    return out


def write_shipped(path=SHIPPED):
    """Compute the table of every scheme x aux and write them to ``path`` (the package's
    ``calibration.json``)."""
    from mtiso.schemes import AUX, SCHEMES

    tables = {}
    for scheme in SCHEMES:
        for aux in AUX:
            print(f"calibrating {scheme}/{aux}", file=sys.stderr)
            tables[f"{scheme}/{aux}"] = compute_table(scheme, aux)
    head = {"about": "sphere calibration of mtiso.analysis.calibration; regenerate with "
                     "python scripts/make_calibration.py",
            "format": _FORMAT, "radii": list(RADII), "offsets": [list(o) for o in OFFSETS]}
    # one line per table, so that a regeneration diffs table by table
    lines = [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    rows = [f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in tables.items()]
    text = "{\n" + "\n".join(lines) + '\n "tables": {\n' + ",\n".join(rows) + "\n }\n}\n"
    Path(path).write_text(text)
