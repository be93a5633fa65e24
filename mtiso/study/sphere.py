"""The paper's sphere study (Charts 1 and 2): relative volume and area error vs radius.

Each scene (radius, value type, centre) is sampled once and extracted with every
scheme and aux rule, so the volume generation is shared by all 14 extractions.
"""

from __future__ import annotations

import csv
import math
import warnings

import numpy as np

from mtiso.analysis.spheres import VALUE_TYPES, sphere_truth, sphere_volume
from mtiso.extract import extract, measure
from mtiso.schemes import AUX, SCHEMES, canonical_scheme

COLUMNS = ("radius", "values", "center", "scheme", "aux", "refined", "volume", "area",
           "true_volume", "true_area", "volume_rel_error", "area_rel_error", "faces")
CENTERS = ("lattice", "cell", "random")
MC = "mc"  # scheme name of the scikit-image marching cubes reference rows

# A sphere centred on an even lattice point is measured on the octant or half of the
# cells that its scheme's mirror symmetry allows (Scheme.mirror_axes: 3 for 5e, 5o, 24a,
# 24 and 48, 1 for the Kuhn diagonals of 6 and 12); both aux rules are mirror-symmetric.


def parse_radii(text):
    """Radii from ``a:b:step`` (inclusive of ``b``), e.g. ``0.1:20:0.1`` -> 200 radii.

    Raises
    ------
    ValueError
        When the text is not three numbers with ``0 <= a <= b`` and ``step > 0``.
    """
    try:
        a, b, step = (float(x) for x in text.split(":"))
    except ValueError:
        raise ValueError(f"radii must be a:b:step (e.g. 0.1:20:0.1), got {text!r}") from None
    if not (0 <= a <= b and step > 0):
        raise ValueError(f"radii a:b:step needs 0 <= a <= b and step > 0, got {text!r}")
    count = int(math.floor((b - a) / step + 1e-9)) + 1
    # round to the step's decimals so 0.1 steps give 0.3, not 0.30000000000000004
    decimals = max(0, -math.floor(math.log10(step)) + 3)
    return [round(a + n * step, decimals) for n in range(count)]


def center_offsets(center, *, samples=1, seed=0):
    """Sub-voxel centre offsets for a centre rule.

    Parameters
    ----------
    center : {"lattice", "cell", "random"}
        On an even lattice point (the paper), at a cell's centre, or ``samples``
        uniform random offsets in the cell (reproducible with ``seed``).

    Returns
    -------
    ndarray, shape (s, 3)
    """
    if center == "lattice":
        return np.zeros((1, 3))
    if center == "cell":
        return np.full((1, 3), 0.5)
    if center == "random":
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        return np.random.default_rng(seed).random((samples, 3))
    raise ValueError(f"center must be one of {CENTERS}, got {center!r}")


def _marching_cubes(data):
    """Volume and area of scikit-image's marching cubes surface at level 0."""
    from skimage import measure

    try:
        verts, faces, _, _ = measure.marching_cubes(data.astype(np.float32), 0.0)
    except RuntimeError:  # "No surface found": a sphere too small for its samples
        return 0.0, 0.0, 0
    a, b, c = (verts[faces[:, k]].astype(np.float64) for k in range(3))
    volume = abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)
    return volume, float(measure.mesh_surface_area(verts, faces)), len(faces)


def _measure(data, scheme, aux, centre, mirrored_axes, refine=False):
    """Volume, area and triangle count of the surface at level 0 (its vertices refined
    with ``refine``, :mod:`mtiso.refine`).

    With ``mirrored_axes = m > 0`` the scene is symmetric under reflection in the first
    ``m`` axis planes through ``centre`` (an even lattice point), so only the cells on the
    upper side of those planes are extracted: from two lattice layers below the centre
    (keeping cell parity and the cubic taps of the cells at the centre), and of the
    triangles only those whose centroid is not below it (see
    :func:`mtiso.kernels.sums.mirrored_sums`).
    On the lattice-centred spheres of the study this beats :func:`mtiso.measure` of the
    whole volume 1.5-4x once r > 4 (it extracts an eighth or half of the cells), while
    ``measure`` of a block cannot drop the triangles below the planes.
    """
    from mtiso.kernels.sums import mirrored_sums  # here: importing the CLI imports no numba

    if mirrored_axes == 0 and not refine:
        return tuple(measure(data, 0.0, scheme=scheme, aux=aux))
    corner = np.zeros(3, dtype=np.int64)
    corner[:mirrored_axes] = np.rint(centre[:mirrored_axes]).astype(np.int64) - 2
    # refined, the reconstruction of a cell at the centre reads a layer below it: the
    # block's first cell (the linear rule there) holds none of the triangles counted
    block = data[corner[0]:, corner[1]:, corner[2]:]
    if refine:  # the values are exact in float64, the one build of the refine kernels
        block = np.ascontiguousarray(block, dtype=np.float64)  # that the suite makes
    surface = extract(block, 0.0, scheme=scheme, aux=aux, refine=refine)
    if mirrored_axes == 0:
        return (*surface.measures(), len(surface.faces))
    six_volume, twice_area, faces = mirrored_sums(surface.vertices, surface.faces,
                                                  centre - corner, mirrored_axes)
    return six_volume / 6.0, twice_area / 2.0, int(round(faces))


def _scene_rows(scene, options):
    """The rows of one scene ``(value type, radius, offset)``, every scheme and aux."""
    value_type, radius, offset = scene
    schemes, aux, int_scale, center, with_mc, refine = options
    true_volume, true_area = sphere_truth(radius)
    data, centre = sphere_volume(radius, offset=offset, values=value_type, int_scale=int_scale)
    results = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # tiny spheres may be empty
        for name in schemes:
            mirrored = SCHEMES[name].mirror_axes if center == "lattice" else 0
            for refined in (False, True) if refine else (False,):
                measured = None
                for rule in aux:
                    # schemes on corners only never see the aux rule: measure once
                    if measured is None or not SCHEMES[name].corners_only:
                        measured = _measure(data, name, rule, centre, mirrored, refined)
                    results.append((name, rule, refined, *measured))
    if with_mc:
        results.append((MC, "-", False, *_marching_cubes(data)))
    return [{"radius": radius, "values": value_type, "center": center, "scheme": name,
             "aux": rule, "refined": refined, "volume": volume, "area": area,
             "true_volume": true_volume, "true_area": true_area,
             "volume_rel_error": volume / true_volume - 1.0,
             "area_rel_error": area / true_area - 1.0, "faces": faces}
            for name, rule, refined, volume, area, faces in results]


def _chunk_rows(scenes, options):
    return [_scene_rows(scene, options) for scene in scenes]


def _single_threaded_worker():
    import numba

    numba.set_num_threads(1)  # the processes share the cores instead


def run_sphere_study(*, radii, values=VALUE_TYPES, int_scale=1.0, center="lattice",
                     samples=1, seed=0, schemes=tuple(SCHEMES), aux=AUX,
                     with_mc=False, refine=False, jobs=1, on_scene=None):
    """Extract spheres of many radii with many schemes; measure volume and area errors.

    Parameters
    ----------
    radii : sequence of float
        Sphere radii in voxels (> 0).
    values : sequence of {"real", "int"}
        Value types: float32 ``r - d``, or int16 ``round(int_scale * (r - d))``.
    int_scale : float
        Scale of the integer values.
    center, samples, seed
        Where the centre lies (see :func:`center_offsets`).
    schemes : sequence of str
    aux : sequence of {"linear", "cubic"}
    with_mc : bool
        Add scikit-image marching cubes rows (scheme ``"mc"``, aux ``"-"``).
    refine : bool
        Add, for every scheme and aux, the rows of the same surface refined
        (``extract(..., refine=True)``; ``refined`` True in its rows).
    jobs : int
        Worker processes (>= 1). The scenes are small, so processes beat the kernels'
        own threads; results do not depend on ``jobs``.
    on_scene : callable, optional
        Called with the number of scenes just finished, for progress bars.

    Returns
    -------
    list of dict
        One row per scene, scheme and aux, with the keys of :data:`COLUMNS`, ordered by
        value type, radius, centre sample, scheme, refined or not, aux.
    """
    if not radii or min(radii) <= 0:
        raise ValueError("radii must be a non-empty list of positive numbers")
    for value_type in values:
        if value_type not in VALUE_TYPES:
            raise ValueError(f"values must be among {VALUE_TYPES}, got {value_type!r}")
    schemes = tuple(canonical_scheme(name) for name in schemes)  # ValueError before any work
    for rule in aux:
        if rule not in AUX:
            raise ValueError(f"aux must be {' or '.join(map(repr, AUX))}, got {rule!r}")
    if int(jobs) < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs!r}")
    offsets = center_offsets(center, samples=samples, seed=seed)
    scenes = [(v, float(r), tuple(float(x) for x in o))
              for v in values for r in radii for o in offsets]
    options = (schemes, tuple(aux), float(int_scale), center, bool(with_mc), bool(refine))
    on_scene = on_scene or (lambda n: None)
    if int(jobs) == 1 or len(scenes) < 8:
        rows = []
        for scene in scenes:
            rows.extend(_scene_rows(scene, options))
            on_scene(1)
        return rows
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # interleaved chunks: each holds small and large spheres, so the work is balanced
    n_chunks = min(len(scenes), 8 * int(jobs))
    chunks = [list(range(k, len(scenes), n_chunks)) for k in range(n_chunks)]
    by_scene = [None] * len(scenes)
    with ProcessPoolExecutor(int(jobs), mp_context=multiprocessing.get_context("spawn"),
                             initializer=_single_threaded_worker) as pool:
        futures = {pool.submit(_chunk_rows, [scenes[i] for i in chunk], options): chunk
                   for chunk in chunks}
        for future in as_completed(futures):
            for index, scene_rows in zip(futures[future], future.result()):
                by_scene[index] = scene_rows
            on_scene(len(futures[future]))
    return [row for scene_rows in by_scene for row in scene_rows]


GAIN_BANDS = ((3.0, 5.0), (5.0, math.inf))  # radii of issue 16's goals for --refine


def refinement_gains(rows, bands=GAIN_BANDS):
    """How much closer to the truth the refined surfaces are, scene by scene.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`run_sphere_study` with ``refine=True`` (and ``with_mc=True`` for
        the gains over marching cubes).
    bands : sequence of (float, float)
        Radius ranges ``lo <= r < hi``.

    Returns
    -------
    list of dict
        Per value type, aux, scheme and band: ``scenes``, and the gains of its scenes:
        ``|unrefined error| / |refined error|`` of the volume (``volume_vs_unrefined``)
        and ``|marching cubes error| / |refined error|`` of the volume and area
        (``volume_vs_mc``, ``area_vs_mc``; None without marching cubes rows), each as
        ``(smallest, median)``. A gain is inf where the refined error is 0.
    """
    scene = ("values", "radius", "center", "true_volume")  # true_volume: the centre sample
    by_key = {tuple(row[k] for k in scene) + (row["scheme"], row["aux"], row["refined"]): row
              for row in rows}
    ratios = {}
    for key, row in by_key.items():
        *where, scheme, aux, refined = key
        if not refined:
            continue
        plain = by_key[(*where, scheme, aux, False)]
        mc = by_key.get((*where, MC, "-", False))
        for lo, hi in bands:
            if lo <= row["radius"] < hi:
                entry = ratios.setdefault((row["values"], aux, scheme, lo, hi),
                                          {"volume_vs_unrefined": [], "volume_vs_mc": [],
                                           "area_vs_mc": []})
                entry["volume_vs_unrefined"].append(_gain(plain, row, "volume"))
                if mc is not None:
                    for quantity in ("volume", "area"):
                        entry[f"{quantity}_vs_mc"].append(_gain(mc, row, quantity))
    return [{"values": values, "aux": aux, "scheme": scheme, "band": (lo, hi),
             "scenes": len(entry["volume_vs_unrefined"]),
             **{name: (min(gains), float(np.median(gains))) if gains else None
                for name, gains in entry.items()}}
            for (values, aux, scheme, lo, hi), entry in ratios.items()]


def _gain(other, refined, quantity):
    """|other's relative error| / |the refined one's| (inf when that is 0)."""
    error = abs(refined[f"{quantity}_rel_error"])
    return math.inf if error == 0 else abs(other[f"{quantity}_rel_error"]) / error


def gains_text(gains) -> str:
    """:func:`refinement_gains` as a table, one line per value type, aux, scheme, band:
    each gain as "smallest / median"."""
    def cell(gain):
        return "-" if gain is None else " / ".join(f"{x:.1f}x" for x in gain)

    out = [f"{'values':6} {'aux':6} {'scheme':6} {'radius':>12} {'scenes':>6}  "
           f"{'volume vs unrefined':>19} {'volume vs MC':>15} {'area vs MC':>15}"]
    for g in gains:
        lo, hi = g["band"]
        band = f"r >= {lo:g}" if hi == math.inf else f"{lo:g} <= r < {hi:g}"
        out.append(f"{g['values']:6} {g['aux']:6} {g['scheme']:6} {band:>12} {g['scenes']:6d}"
                   f"  {cell(g['volume_vs_unrefined']):>19} {cell(g['volume_vs_mc']):>15} "
                   f"{cell(g['area_vs_mc']):>15}")
    return "\n".join(out)


def scene_count(radii, values, center, samples):
    """How many scenes :func:`run_sphere_study` will sample (for progress bars)."""
    return len(radii) * len(values) * (samples if center == "random" else 1)


def csv_text(rows) -> str:
    """Study rows as CSV with the header :data:`COLUMNS` (floats with 17 digits)."""
    from mtiso.study import csv_text as rows_csv

    return rows_csv(rows, COLUMNS)


def read_csv(path):
    """Read a study CSV back into rows (numbers as float/int)."""
    numeric = {"radius", "volume", "area", "true_volume", "true_area", "volume_rel_error",
               "area_rel_error"}
    with open(path, newline="") as handle:
        return [{k: (float(v) if k in numeric else int(v) if k == "faces"
                     else v == "True" if k == "refined" else v)
                 for k, v in row.items()} for row in csv.DictReader(handle)]
