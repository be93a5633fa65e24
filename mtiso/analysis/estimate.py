"""An a-posteriori estimate of a mesh's volume and area errors, from its own samples.

The extracted mesh is compared with the level set of a piecewise-cubic reconstruction of
the same samples (Keys' 6-point rule per axis, O(h^4): :mod:`mtiso.kernels.estimate`):
every vertex is projected onto that level set along the reconstruction's world gradient
(Newton), and every face's edge midpoints too; the projected corners make the triangle P1, the projected midpoints split
it into four, P2. Both interpolate the reconstructed surface; their chord (sag) errors
are in the ratio 4 : 1, so Richardson's ``(4 P2 - P1) / 3`` extrapolates the volume and
area of the reconstructed surface over the face. The estimate of the true volume (area)
is their sum, and the mesh's relative error ``(mesh - estimate) / estimate``. See
docs/ESTIMATE.md for the derivation, its limits and the validation.
"""

from __future__ import annotations

import math
import numbers
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from mtiso.analysis.mesh import face_components, merge_positions, piece_bounds
from mtiso.arguments import check_volume, unpack_volume
from mtiso.surface import Surface

# the defaults of estimate_errors' options
NEWTON_STEPS = 3
TOLERANCE = 1e-3  # voxels: a Newton step below this is the last
FAR = 0.5  # voxels: a point moved further than this ...
FAR_SHARE = 0.01  # ... at more than this share of the points makes the estimate untrustworthy
THIN = 3.0  # voxels: an object (or a gap) thinner than this along the normal ...
THIN_SHARE = 0.05  # ... at more than this share of the sampled faces, too
SAMPLES = 100_000  # faces sampled (evenly) for the thickness test
POINTS_PER_FACE = 6  # 3 corners (counted in each of their faces) and 3 edge midpoints


def _check_positive(name, value, *, integer=False, maximum=None):
    kinds = (numbers.Integral,) if integer else (numbers.Real,)
    what = "an integer" if integer else "a number"
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, kinds)
            or not math.isfinite(value) or not value > 0
            or (maximum is not None and value > maximum)):
        bound = f" and at most {maximum:g}" if maximum is not None else ""
        raise ValueError(f"{name} must be {what} > 0{bound}, got {value!r}")
    return int(value) if integer else float(value)


def estimate_errors(data, surface, *, newton_steps=NEWTON_STEPS, tolerance=TOLERANCE,
                    far=FAR, far_share=FAR_SHARE, thin=THIN, thin_share=THIN_SHARE,
                    samples=SAMPLES, noise=True, components=True) -> dict:
    """Estimate the signed relative volume and area errors of an extracted surface.

    The truth is taken to be the level set of a piecewise-cubic reconstruction of the
    samples the surface was extracted from (per axis Keys' 6-point cubic convolution,
    exact for cubics; Catmull-Rom and then the line in the two cells at a border), of
    the volume the extraction meshed: negated for ``inside="below"``, padded with the
    background for ``close=True``. It cannot see what the samples do not: below the
    sampling (objects or gaps thinner than a few voxels, noise, the quantisation of
    integer data) the estimate says so with ``trustworthy`` False and its reasons.

    Parameters
    ----------
    data : Volume or ndarray, shape (n0, n1, n2)
        What the surface was extracted from, as given to :func:`mtiso.extract`.
    surface : Surface
        The extracted surface (its ``affine``, ``level``, ``inside`` and ``closed`` are
        used); moved vertices (smoothing, ``refine``) are fine, any mesh in the volume.
    newton_steps : int, optional
        At most this many Newton steps per projected point (1 to 20).
    tolerance : float, optional
        Voxels: a Newton step shorter than this is the last one.
    far : float, optional
        Voxels: a point moved further than this to the reconstructed surface is far: the
        mesh and the reconstruction disagree by more than a linear model predicts.
    far_share : float, optional
        The share of points (far, skipped for NaN/infinity or a zero gradient, or not
        converged) and of flipped sub-triangles above which the estimate is flagged.
    thin : float, optional
        Voxels: an object (or a gap between two parts) thinner than this along the
        normal is below what the reconstruction resolves.
    thin_share : float, optional
        The share of sampled faces on thin objects or gaps above which it is flagged.
    samples : int, optional
        How many faces (evenly spread) the thickness test samples.
    noise : bool, optional
        Estimate the samples' noise and remove from the area estimate the roughness that
        noise adds to the reconstructed surface (the truth is taken to be smooth); False:
        the area of the reconstruction of the samples as they are.
    components : bool, optional
        Also give the sums per connected component (faces joined through vertices at
        equal positions, numbered as :func:`mtiso.analysis.mesh.surface_statistics`).

    Returns
    -------
    dict
        ``volume``, ``area``: the mesh's (world units; the volume about the vertex
        centroid: for an open surface it depends on that origin). ``volume_estimate``,
        ``area_estimate``: the reconstructed surface's; ``volume_correction``,
        ``area_correction``: estimate minus mesh; ``volume_rel_error``,
        ``area_rel_error``: ``(mesh - estimate) / estimate`` (negative = the mesh is too
        small; None for an estimate of 0). ``points`` (6 a face: corners and edge
        midpoints), ``skipped_nonfinite``, ``skipped_flat``, ``unconverged``, ``far``,
        ``flipped`` (of 4 sub-triangles a face), ``sampled_faces``, ``thin_share``,
        ``gap_share``, ``mean_displacement_voxels`` (signed, > 0 outward: the mesh is
        inside the reconstructed surface), ``rms_displacement_voxels``,
        ``max_displacement_voxels`` (of the vertices), ``open`` (vertices on the border
        of an unclosed volume), ``noise`` (the samples' estimated noise, value units),
        ``noise_voxels`` (that over the median gradient: voxels of distance),
        ``area_noise_correction`` (the roughness removed from ``area_estimate``, 0
        without ``noise``), ``trustworthy`` (bool) and ``reasons`` (list of str,
        empty when trustworthy). ``components`` (None without ``components``): a dict
        of arrays, one entry per component: ``faces``, ``volume``, ``area``,
        ``volume_estimate``, ``area_estimate``, ``volume_rel_error``,
        ``area_rel_error`` (NaN for an estimate of 0), ``far_share``,
        ``skipped_share``, ``thin_share``, ``gap_share`` (NaN when no face was sampled)
        and ``trustworthy``.

    Raises
    ------
    ValueError
        For a surface that is not a :class:`~mtiso.Surface` or has non-finite vertices,
        data that is not a volume :func:`mtiso.extract` takes, data whose lattice does
        not hold the surface's vertices, and for each option out of its range.
    """
    from mtiso.kernels import estimate as kernels

    if not isinstance(surface, Surface):
        raise ValueError(f"surface must be a mtiso.Surface, got {type(surface).__name__}")
    data, _, _ = unpack_volume(data, None)
    data = check_volume(data)
    newton_steps = _check_positive("newton_steps", newton_steps, integer=True, maximum=20)
    tolerance = _check_positive("tolerance", tolerance)
    far = _check_positive("far", far)
    far_share = _check_positive("far_share", far_share, maximum=1)
    thin = _check_positive("thin", thin, maximum=64)
    thin_share = _check_positive("thin_share", thin_share, maximum=1)
    samples = _check_positive("samples", samples, integer=True)
    for name, value in (("noise", noise), ("components", components)):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name} must be True or False, got {value!r}")

    vertices = np.ascontiguousarray(surface.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(surface.faces, dtype=np.int64)
    if not np.isfinite(vertices).all():
        raise ValueError("surface has non-finite vertices")
    if surface.is_empty:
        return _empty(components)
    volume, sign, level, pad, background = _viewed_volume(data, surface)
    linear = np.ascontiguousarray(surface.affine[:3, :3], dtype=np.float64)
    inverse = np.linalg.inv(linear)
    index_vertices = np.ascontiguousarray((vertices - surface.affine[:3, 3]) @ inverse.T)
    shape = np.array(volume.shape) + 2 * pad
    slack = 1e-6 * max(shape)
    low, high = index_vertices.min(axis=0), index_vertices.max(axis=0)
    if (low < -slack).any() or (high > shape - 1 + slack).any():
        raise ValueError(
            f"data does not match the surface: its vertices span index "
            f"{np.round(low, 3).tolist()} to {np.round(high, 3).tolist()}, outside the "
            f"{'padded ' if pad else ''}lattice of shape {tuple(int(n) for n in shape)}")
    is_open = not surface.closed and bool(
        (np.abs(index_vertices) <= slack).any()
        or (np.abs(index_vertices - (shape - 1)) <= slack).any())
    voxel = abs(float(np.linalg.det(linear))) ** (1.0 / 3.0)
    inverse_metric = np.ascontiguousarray(inverse @ inverse.T)
    m, n_vertices = len(faces), len(vertices)
    options = (volume, sign, pad, background, 0.0, level, inverse_metric, voxel,
               newton_steps, tolerance)

    projected = np.empty_like(index_vertices)
    moved = np.empty(n_vertices)
    status = np.empty(n_vertices, np.int8)
    origin = np.ascontiguousarray((index_vertices @ linear.T).mean(axis=0))
    delta = np.empty((m, 4))
    counts = np.empty((m, len(kernels.COUNT_NAMES)), np.int8)
    stride = max(1, -(-m // samples))
    threads = numba.get_num_threads()
    with (ThreadPoolExecutor(max_workers=threads) if threads > 1 else _Serial()) as pool:
        _pieces(pool, n_vertices, lambda lo, hi: kernels.project_vertices(
            *options, index_vertices, lo, hi, projected, moved, status))
        _pieces(pool, m, lambda lo, hi: kernels.face_sums(
            *options, linear, origin, far, thin, stride, index_vertices, projected,
            moved, status, faces, lo, hi, delta, counts))
        sigma, sigma_voxels = _noise_level(volume, sign, pad, background, index_vertices,
                                           samples)
        if noise and sigma > 0.0:
            roughness = _noise_roughness(pool, kernels, options, sigma, samples, linear,
                                         origin, far, thin, index_vertices, faces, delta)
            delta[:, 3] -= roughness
        else:
            roughness = np.zeros(1)
    if components:
        merged, positions = merge_positions(vertices)
        labels, n_components = face_components(merged[faces], positions)
        del merged
    else:
        labels, n_components = np.zeros(m, np.int64), 1
    comp_faces = np.bincount(labels, minlength=n_components)
    comp_delta = np.zeros((n_components, 4))
    comp_counts = np.zeros((n_components, counts.shape[1]), np.int64)
    kernels.component_sums(labels, n_components, delta, counts, comp_delta, comp_counts)
    total_delta, total_counts = comp_delta.sum(axis=0), comp_counts.sum(axis=0)

    options = {"far": far, "far_share": far_share, "thin": thin, "thin_share": thin_share}
    result = _summary(total_delta, total_counts, m, options, is_open)
    displaced = moved[status != kernels.NONFINITE]
    displaced = displaced[status[status != kernels.NONFINITE] != kernels.FLAT]
    result.update({
        "mean_displacement_voxels": float(displaced.mean()) if len(displaced) else 0.0,
        "rms_displacement_voxels": float(np.sqrt(np.mean(displaced ** 2)))
        if len(displaced) else 0.0,
        "max_displacement_voxels": float(np.abs(displaced).max()) if len(displaced) else 0.0,
        "noise": sigma, "noise_voxels": sigma_voxels,
        "area_noise_correction": -float(roughness.sum()),
    })
    result["components"] = _per_component(comp_faces, comp_delta, comp_counts, options) \
        if components else None
    return result


def reconstruction_normals(data, surface, points):
    """Outward unit normals of the reconstruction's level sets at world ``points``: the
    reference against which the report measures the normals of a surface from data (the
    same reconstruction as :func:`estimate_errors`, so that the figure means the same on
    data as on phantoms, where the analytic normal is the reference).

    Parameters
    ----------
    data : Volume or ndarray, shape (n0, n1, n2)
        What ``surface`` was extracted from, as for :func:`estimate_errors`.
    surface : Surface
        Its ``affine``, ``level``, ``inside`` and ``closed`` say how the volume was meshed.
    points : ndarray, shape (p, 3)
        World points, inside the (padded) lattice.

    Returns
    -------
    ndarray of float64, shape (p, 3)
        Minus the world gradient, normalised (towards lower values of the meshed volume);
        NaN where the gradient is zero or not finite.
    """
    from mtiso.kernels.estimate import sample_points

    if not isinstance(surface, Surface):
        raise ValueError(f"surface must be a mtiso.Surface, got {type(surface).__name__}")
    data, _, _ = unpack_volume(data, None)
    data = check_volume(data)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be an array of shape (p, 3), got {points.shape}")
    volume, sign, _, pad, background = _viewed_volume(data, surface)
    linear = np.asarray(surface.affine[:3, :3], dtype=np.float64)
    inverse = np.linalg.inv(linear)
    index_points = np.ascontiguousarray((points - surface.affine[:3, 3]) @ inverse.T)
    samples = np.empty((len(points), 4))
    sample_points(volume, sign, pad, background, 0.0, index_points, samples)
    world = -samples[:, 1:] @ inverse  # the world gradient is inverse.T @ g, row by row
    with np.errstate(invalid="ignore", divide="ignore"):
        return world / np.linalg.norm(world, axis=1, keepdims=True)


class _Serial:
    """A stand-in for a pool of one thread: no pool."""

    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def _pieces(pool, n, work):
    """``work(lo, hi)`` over the pieces of ``range(n)`` (:func:`piece_bounds`), on the pool."""
    bounds = piece_bounds(n)
    if pool is None or len(bounds) == 1:
        for lo, hi in bounds:
            work(lo, hi)
        return
    for job in [pool.submit(work, lo, hi) for lo, hi in bounds]:
        job.result()


# the sixth difference: it cancels every quintic, and gives white noise of variance
# sigma^2 the variance 924 sigma^2 (the sum of the squared coefficients)
_SIXTH = (1.0, -6.0, 15.0, -20.0, 15.0, -6.0, 1.0)
_SIXTH_GAIN = 924.0
_CLIP = 4.0  # sixth differences above this many RMS are not noise (0.006 % of Gaussian's)


def _noise_level(volume, sign, pad, background, index_vertices, samples):
    """The noise of the samples near the surface: (sigma in value units, sigma over the
    median gradient, in voxels). From the sixth differences along each axis of the viewed
    volume at the lattice points nearest to (up to ``samples``) vertices: a smooth
    field's are small, and white noise's have the variance 924 sigma^2. Those of
    features no noise explains (kinks, steps, the caps of ``close=True``) are dropped by
    clipping at :data:`_CLIP` times the RMS, until none is left above it."""
    step = max(1, -(-len(index_vertices) // samples))
    points = np.unique(np.rint(index_vertices[::step]).astype(np.int64), axis=0)
    reach = len(_SIXTH) // 2
    shape = np.array(volume.shape) + 2 * pad
    points = points[((points >= reach) & (points < shape - reach)).all(axis=1)]
    if len(points) < 10:
        return 0.0, 0.0
    sixth, gradient2 = [], 0.0
    for axis in range(3):
        shifted = points.copy()
        values = []
        for offset in range(-reach, reach + 1):
            shifted[:, axis] = points[:, axis] + offset
            values.append(_viewed_values(volume, sign, pad, background, shifted))
        sixth.append(sum(c * v for c, v in zip(_SIXTH, values)))
        gradient2 = gradient2 + (0.5 * (values[reach + 1] - values[reach - 1])) ** 2
    sixth = np.concatenate(sixth)
    sixth = sixth[np.isfinite(sixth)]
    gradient = np.sqrt(gradient2[np.isfinite(gradient2)])
    if not len(sixth) or not len(gradient):
        return 0.0, 0.0
    mean_square = float(np.mean(sixth ** 2))
    for _ in range(20):
        kept = sixth[sixth ** 2 <= _CLIP ** 2 * mean_square]
        if len(kept) == len(sixth) or not len(kept):
            break
        sixth, mean_square = kept, float(np.mean(kept ** 2))
    sigma = math.sqrt(mean_square / _SIXTH_GAIN)
    scale = float(np.median(gradient))
    return sigma, sigma / scale if scale > 0 else math.inf


def _viewed_values(volume, sign, pad, background, points):
    """The viewed volume (``sign * volume`` in ``pad`` layers of ``background``) at
    lattice ``points`` (P, 3) of it, float64."""
    inner = points - pad
    inside = ((inner >= 0) & (inner < np.array(volume.shape))).all(axis=1)
    values = np.full(len(points), float(background))
    values[inside] = sign * volume[tuple(inner[inside].T)].astype(np.float64)
    return values


def _noise_roughness(pool, kernels, options, sigma, samples, linear, origin, far, thin,
                     index_vertices, faces, delta):
    """Per face, the area that noise of ``sigma`` adds to the estimated surface: the
    estimate again with synthetic noise of that size added to the samples, and again with
    its opposite (which cancels the first-order change), less the plain one; on every
    k-th face (up to ``samples`` faces), weighted by k, and 0 on the others."""
    m, n_vertices = len(faces), len(index_vertices)
    every = max(1, -(-m // samples))
    picked = np.ascontiguousarray(faces[::every])
    projected = np.empty_like(index_vertices)
    moved = np.empty(n_vertices)
    status = np.empty(n_vertices, np.int8)
    noisy = np.empty((len(picked), 4))
    counts = np.empty((len(picked), len(kernels.COUNT_NAMES)), np.int8)
    added = np.zeros(len(picked))
    for amplitude in (sigma, -sigma):
        noised = options[:4] + (amplitude,) + options[5:]
        _pieces(pool, n_vertices, lambda lo, hi: kernels.project_vertices(
            *noised, index_vertices, lo, hi, projected, moved, status))
        _pieces(pool, len(picked), lambda lo, hi: kernels.face_sums(
            *noised, linear, origin, far, thin, 0, index_vertices, projected, moved,
            status, picked, lo, hi, noisy, counts))
        added += 0.5 * noisy[:, 3]
    roughness = np.zeros(m)
    roughness[::every] = every * (added - delta[::every, 3])
    return roughness


def _viewed_volume(data, surface):
    """The volume the extraction meshed, as the kernels view it: (readable array, sign,
    level, pad, background): ``sign * array`` padded by ``pad`` layers of ``background``."""
    from mtiso.extract import _NEGATED, _background_below
    from mtiso.refine import _readable

    below = surface.inside == "below"
    sign, level = (-1.0, -float(surface.level)) if below else (1.0, float(surface.level))
    pad, background = 0, 0.0
    if surface.closed:  # the value pad_with_background gives the meshed volume's border
        meshed = np.negative(data, dtype=_NEGATED.get(data.dtype.type, data.dtype)) \
            if below else data
        dtype, value = _background_below(meshed, level)
        pad, background = 1, float(np.asarray(value).astype(dtype))
        del meshed
    return _readable(data), sign, level, pad, background


def _rel(mesh, estimate):
    return float((mesh - estimate) / estimate) if estimate else None


def _summary(delta, counts, m, options, is_open):
    """The whole surface's numbers, and the trust rules applied to them."""
    names = ("skipped_nonfinite", "skipped_flat", "unconverged", "far", "flipped", "thin",
             "gap", "sampled")
    c = dict(zip(names, (int(x) for x in counts)))
    volume, area, d_volume, d_area = (float(x) for x in delta)
    points = POINTS_PER_FACE * m
    thin_share = c["thin"] / c["sampled"] if c["sampled"] else None
    gap_share = c["gap"] / c["sampled"] if c["sampled"] else None
    reasons = _reasons(points, 4 * m, c, thin_share, gap_share, options)
    if is_open:
        reasons.append("the surface is open (it leaves the volume, which was not closed): "
                       "its volume is not defined")
    return {
        "volume": volume, "area": area,
        "volume_estimate": volume + d_volume, "area_estimate": area + d_area,
        "volume_correction": d_volume, "area_correction": d_area,
        "volume_rel_error": _rel(volume, volume + d_volume),
        "area_rel_error": _rel(area, area + d_area),
        "points": points, **{k: c[k] for k in names[:5]},
        "sampled_faces": c["sampled"], "thin_share": thin_share, "gap_share": gap_share,
        "open": is_open, "trustworthy": not reasons, "reasons": reasons,
    }


def _reasons(points, triangles, c, thin_share, gap_share, options):
    """Why the estimate is not to be trusted (the trust rules of docs/ESTIMATE.md)."""
    limit, reasons = options["far_share"], []
    skipped = c["skipped_nonfinite"] + c["skipped_flat"]
    if skipped > limit * points:
        reasons.append(f"{100 * skipped / points:.3g} % of the points skipped "
                       f"({c['skipped_nonfinite']} at NaN or infinity, {c['skipped_flat']} "
                       f"on a zero gradient)")
    if c["far"] > limit * points:
        reasons.append(f"{100 * c['far'] / points:.3g} % of the points more than "
                       f"{options['far']:g} voxel from the reconstructed surface")
    if c["unconverged"] > limit * points:
        reasons.append(f"{100 * c['unconverged'] / points:.3g} % of the points found no "
                       f"crossing of the reconstruction nearby")
    if c["flipped"] > limit * triangles:
        reasons.append(f"{100 * c['flipped'] / triangles:.3g} % of the projected triangles "
                       f"flipped: the reconstruction's surface differs in shape or topology")
    if thin_share is not None and thin_share > options["thin_share"]:
        reasons.append(f"{100 * thin_share:.3g} % of the sampled faces on parts thinner than "
                       f"{options['thin']:g} voxels")
    if gap_share is not None and gap_share > options["thin_share"]:
        reasons.append(f"{100 * gap_share:.3g} % of the sampled faces across gaps narrower "
                       f"than {options['thin']:g} voxels")
    return reasons


def _per_component(comp_faces, delta, counts, options):
    """The components' arrays, with the trust rules applied to each."""
    volume, area = delta[:, 0], delta[:, 1]
    v_est, a_est = volume + delta[:, 2], area + delta[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        points = POINTS_PER_FACE * comp_faces.astype(np.float64)
        skipped = (counts[:, 0] + counts[:, 1]) / points
        far = counts[:, 3] / points
        unconverged = counts[:, 2] / points
        flipped = counts[:, 4] / (4.0 * comp_faces)
        sampled = counts[:, 7].astype(np.float64)
        thin = np.where(sampled > 0, counts[:, 5] / sampled, np.nan)
        gap = np.where(sampled > 0, counts[:, 6] / sampled, np.nan)
        limit = options["far_share"]
        trust = ((skipped <= limit) & (far <= limit) & (unconverged <= limit)
                 & (flipped <= limit) & ~(thin > options["thin_share"])
                 & ~(gap > options["thin_share"]))
        return {"faces": comp_faces, "volume": volume, "area": area,
                "volume_estimate": v_est, "area_estimate": a_est,
                "volume_rel_error": np.where(v_est != 0, (volume - v_est) / v_est, np.nan),
                "area_rel_error": np.where(a_est != 0, (area - a_est) / a_est, np.nan),
                "far_share": far, "skipped_share": skipped, "thin_share": thin,
                "gap_share": gap, "trustworthy": trust}


def _empty(components):
    """The estimate of an empty surface: nothing, not trustworthy."""
    return {"volume": 0.0, "area": 0.0, "volume_estimate": 0.0, "area_estimate": 0.0,
            "volume_correction": 0.0, "area_correction": 0.0, "volume_rel_error": None,
            "area_rel_error": None, "points": 0, "skipped_nonfinite": 0, "skipped_flat": 0,
            "unconverged": 0, "far": 0, "flipped": 0, "sampled_faces": 0,
            "thin_share": None, "gap_share": None, "mean_displacement_voxels": 0.0,
            "rms_displacement_voxels": 0.0, "max_displacement_voxels": 0.0, "noise": 0.0,
            "noise_voxels": 0.0, "area_noise_correction": 0.0, "open": False,
            "trustworthy": False, "reasons": ["the surface is empty"],
            "components": _per_component(np.zeros(0, np.int64), np.zeros((0, 4)),
                                         np.zeros((0, 8), np.int64),
                                         {"far_share": 1, "thin_share": 1})
            if components else None}
