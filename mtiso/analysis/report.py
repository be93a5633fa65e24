"""The error report of an extracted surface: one JSON-ready dict, and its terminal table."""

from __future__ import annotations

import math
import shlex
import sys
import time

import numpy as np

from mtiso import __version__
from mtiso.analysis import calibration
from mtiso.analysis.mesh import (count_at_least, face_centroids, mesh_summary, mesh_topology,
                                 surface_statistics)

LISTED_COMPONENTS = 20
DEGENERATE_AREA = 1e-12  # faces below this area (squared voxel units) count as degenerate
# the a-posteriori estimate (mtiso.analysis.estimate) up to this many faces: it takes about
# 4 us a face per thread and 48 bytes a face, 15x the rest of the report
ESTIMATE_FACES = 2_000_000
# up to this many faces a first run (the estimate's kernels neither compiled nor in numba's
# cache) skips the estimate rather than compiling it (about 20 s, where the README's quick
# start takes 4 s in all); bigger meshes come from compiled extractions, which took longer
ESTIMATE_COMPILES_FROM = 200_000
# components of at least this equivalent radius (voxels: 3 across) take the data estimate;
# smaller ones the sphere calibration, the prior for what lies below the sampling
THICK_RADIUS = 1.5


def degenerate_area(spacing) -> float:
    """The area (world units) up to which a face of a mesh on a lattice of ``spacing``
    counts as degenerate: :data:`DEGENERATE_AREA` squared voxels."""
    return DEGENERATE_AREA * float(np.prod(spacing)) ** (2.0 / 3.0)


def _number(x):
    """A JSON-safe float (NaN and infinities become None)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _rel_error(value, truth):
    return _number(value / truth - 1.0) if truth else None


def build_report(volume, surface, *, level, level_method, timing=None, argv=None,
                 postprocess=None) -> dict:
    """Measure a surface against its volume and against the truth where it is known.

    Parameters
    ----------
    volume : mtiso.Volume
        The volume the surface was extracted from. Its ``truth`` (phantoms), when it
        has a volume and area, gives the relative errors, and when it has a normal
        function, the reference normals; without one the reference normal is that of
        the tricubic reconstruction the estimate uses (where it was computed), else
        minus the volume's (trilinear) gradient.
    surface : mtiso.Surface
        The extracted surface (world coordinates, outward winding).
    level : float
        The iso-level used.
    level_method : str
        How it was chosen (``"given"``, ``"otsu"``, ``"phantom"``).
    timing : dict, optional
        Seconds per earlier step (e.g. ``{"load": 0.1, "extract": 0.5}``); the report
        adds ``"report"`` (and ``"calibration"`` when a table had to be computed).
    argv : list of str, optional
        The command line that produced the surface (default ``sys.argv``).
    postprocess : list of dict, optional
        The post-processing steps that made ``surface`` from the extracted one, as
        :func:`mtiso.pipeline.postprocess` records them; reported as they are.

    Returns
    -------
    dict
        JSON-serialisable: ``input``, ``level``, ``level_method``, ``scheme``, ``aux``,
        ``closed``, ``postprocess``, ``mesh``, ``volume``, ``area``, ``voxel_volume``,
        ``truth`` (or None), ``estimate`` (the a-posteriori estimate from the data, see
        :func:`mtiso.analysis.estimate.estimate_errors`, up to :data:`ESTIMATE_FACES`
        faces), ``components`` (each with the data estimate, the sphere calibration's
        and the combined figure), ``normals``, ``quality``, ``timing``,
        ``mtiso_version``, ``command_line``; all of the mesh are measured on ``surface``,
        the mesh written. ``voxel_volume`` (values >= level times the voxel volume) is
        None when ``--largest`` dropped components, and then
        ``voxel_volume_all_components`` has it. Relative errors are fractions,
        negative = too small.
    """
    start = time.perf_counter()
    vertices, faces = surface.vertices, surface.faces
    spacing = volume.spacing
    estimate_start = time.perf_counter()
    estimate, data_components = _data_estimate(volume, surface)
    normal_fn = volume.truth.normal if volume.truth is not None else None
    source = "analytic"
    if normal_fn is not None:
        reference = np.asarray(normal_fn(face_centroids(vertices, faces)), dtype=np.float64)
    else:  # the estimate's reconstruction where it was made, else the data's gradient
        reference = _reconstruction_reference(volume, surface) if estimate["computed"] else None
        source = "gradient" if reference is None else "reconstruction"
    estimate_seconds = time.perf_counter() - estimate_start
    stats = surface_statistics(vertices, faces, reference=reference, data=volume.data,
                               affine=volume.affine,
                               degenerate_area=degenerate_area(spacing))
    mesh_volume = float(stats["component_volume"].sum())
    steps = [dict(step) for step in postprocess or []]
    voxel_volume = _number(_inside_points(volume, surface, level) * volume.voxel_volume)
    dropped = any(step["step"] == "largest" and step["applied"]
                  and step["components_after"] < step["components_before"] for step in steps)
    report = {
        "input": {"source": str(volume.source), "format": volume.format,
                  "shape": list(volume.shape), "dtype": str(volume.data.dtype),
                  "spacing": [float(s) for s in spacing], "space": volume.space,
                  **({"resampled": volume.meta["resampled"]}
                     if volume.meta.get("resampled") else {})},
        "level": float(level),
        "level_method": level_method,
        "scheme": surface.scheme,
        "aux": surface.aux,
        "closed": bool(surface.closed),
        "refined": bool(surface.refined),
        "inside": surface.inside,
        "postprocess": steps,
        "mesh": mesh_summary(stats, len(vertices), len(faces)),
        "volume": _number(mesh_volume),
        "area": _number(stats["area"]),
        # the voxels of the whole volume: not those of the one component kept
        "voxel_volume": None if dropped else voxel_volume,
        # a phantom's truth is that of its inside above the level
        "truth": _truth(volume.truth, mesh_volume, stats["area"])
        if surface.inside == "above" else None,
    }
    if dropped:
        report["voxel_volume_all_components"] = voxel_volume
    report["estimate"] = estimate
    calibration_start = time.perf_counter()
    report["components"] = _components(stats["component_faces"], stats["component_volume"],
                                       stats["component_area"], spacing, surface.scheme,
                                       surface.aux, data_components)
    calibration_seconds = time.perf_counter() - calibration_start
    report["normals"] = _normals(stats, source)
    report["quality"] = _quality(stats["quality"])
    report["timing"] = {k: float(v) for k, v in (timing or {}).items()}
    if report["estimate"]["computed"]:
        report["timing"]["estimate"] = estimate_seconds
    if report["components"]["calibration"] == "computed":
        report["timing"]["calibration"] = calibration_seconds
    report["timing"]["report"] = time.perf_counter() - start
    report["mtiso_version"] = __version__
    report["command_line"] = shlex.join(sys.argv if argv is None else list(argv))
    return report


def _inside_points(volume, surface, level):
    """Values inside (>= level, or <= level for ``inside`` "below"): as the extraction
    counted them, else counted again."""
    if surface.inside_points is not None and surface.level == level:
        return surface.inside_points
    if surface.inside == "below":
        return int(np.count_nonzero(volume.data <= level))
    return count_at_least(volume.data, level)


def _truth(truth, mesh_volume, mesh_area):
    if truth is None or truth.volume is None or truth.area is None:
        return None
    true_volume, true_area = float(truth.volume), float(truth.area)
    return {"volume": true_volume, "area": true_area,
            "volume_rel_error": _rel_error(mesh_volume, true_volume),
            "area_rel_error": _rel_error(mesh_area, true_area)}


def _data_estimate(volume, surface):
    """The report's summary of the a-posteriori estimate, and its per-component arrays
    (None where it was not computed, with the reason in the summary)."""
    from mtiso.analysis.estimate import estimate_errors

    m = len(surface.faces)
    if m == 0:
        return {"computed": False, "reason": "the surface is empty"}, None
    if m > ESTIMATE_FACES:
        return {"computed": False,
                "reason": f"{m} faces, more than the {ESTIMATE_FACES} it is computed for "
                          f"(about 4 us a face)"}, None
    from mtiso.kernels import NotCompiled, cached_only

    try:
        try:
            with cached_only():
                est = estimate_errors(volume.data, surface)
        except NotCompiled:
            if m <= ESTIMATE_COMPILES_FROM:
                return {"computed": False,
                        "reason": "its kernels are not compiled yet: a first run, which "
                                  "skips the estimate rather than compiling them for about "
                                  "20 s; the next --report has it"}, None
            est = estimate_errors(volume.data, surface)
    except ValueError as err:  # a mesh made elsewhere, not on this volume's lattice
        return {"computed": False, "reason": str(err)}, None
    summary = {"computed": True, **{key: est[key] for key in (
        "volume_estimate", "area_estimate", "volume_rel_error", "area_rel_error",
        "trustworthy", "reasons", "points", "skipped_nonfinite", "skipped_flat",
        "unconverged", "far", "flipped", "thin_share", "gap_share",
        "mean_displacement_voxels", "rms_displacement_voxels", "max_displacement_voxels")}}
    summary["unreliable"] = _unreliable(est["trustworthy"], est["volume_rel_error"],
                                        est["area_rel_error"])
    return summary, est["components"]


def _reconstruction_reference(volume, surface):
    """The reconstruction's outward normal at each face centroid (the normals' reference
    on data), or None where its kernel is not compiled yet (a first run)."""
    from mtiso.analysis.estimate import reconstruction_normals
    from mtiso.kernels import NotCompiled, cached_only

    try:
        with cached_only():
            return reconstruction_normals(volume.data, surface,
                                          face_centroids(surface.vertices, surface.faces))
    except NotCompiled:
        return None


def _unreliable(trustworthy, volume_error, area_error):
    """An estimate not to act on: untrustworthy, or errors over the calibration's bound."""
    return bool(not trustworthy or any(
        error is None or abs(error) > calibration.UNRELIABLE_ABOVE
        for error in (volume_error, area_error)))


def _components(face_count, comp_volume, comp_area, spacing, scheme, aux, data=None):
    """The largest components by volume, each with its error estimates: from the data
    (``data``, the estimate's per-component arrays, or None), from the sphere calibration
    at its equivalent radius, and the combined figure: the data's where it is
    trustworthy and the component is at least :data:`THICK_RADIUS` voxels across, else
    the calibration's."""
    count = len(face_count)
    if count == 0:
        return {"count": 0, "listed": [], "rest": 0, "calibration": None}
    order = np.argsort(-np.abs(comp_volume), kind="stable")[:LISTED_COMPONENTS]
    table = calibration.calibration_table(scheme, aux)
    voxel_size = float(np.prod(spacing)) ** (1.0 / 3.0)  # geometric-mean spacing
    listed = []
    for index in order:
        radius = (3.0 * abs(comp_volume[index]) / (4.0 * math.pi)) ** (1.0 / 3.0) / voxel_size
        est = calibration.estimate(table, radius)
        entry = {
            "faces": int(face_count[index]),
            "volume": _number(comp_volume[index]),
            "area": _number(comp_area[index]),
            "equivalent_radius_voxels": _number(radius),
            "calibration_volume_rel_error": est["volume_bias"],
            "calibration_volume_rel_rms": est["volume_rms"],
            "calibration_area_rel_error": est["area_bias"],
            "calibration_area_rel_rms": est["area_rms"],
        }
        trusted = False
        if data is not None:
            entry["data_volume_rel_error"] = _number(data["volume_rel_error"][index])
            entry["data_area_rel_error"] = _number(data["area_rel_error"][index])
            entry["data_trustworthy"] = bool(data["trustworthy"][index])
            trusted = entry["data_trustworthy"] and radius >= THICK_RADIUS
        if trusted:
            volume_error, area_error = entry["data_volume_rel_error"], entry["data_area_rel_error"]
            unreliable = _unreliable(True, volume_error, area_error)
        else:
            volume_error, area_error = est["volume_bias"], est["area_bias"]
            unreliable = bool(max(est["volume_rms"], est["area_rms"])
                              > calibration.UNRELIABLE_ABOVE) or (
                data is not None and not entry["data_trustworthy"])
        entry.update({"estimated_volume_rel_error": volume_error,
                      "estimated_area_rel_error": area_error,
                      "estimate_source": "data" if trusted else "calibration",
                      "unreliable": unreliable})
        listed.append(entry)
    return {"count": int(count), "listed": listed, "rest": int(count - len(listed)),
            "calibration": table["cached"]}


def _normals(stats, source):
    """Accuracy against the true normal, and smoothness across edges (degrees)."""
    (acc_mean, (acc_p95,)), (smooth_mean, (smooth_p95,)) = stats["accuracy"], stats["smoothness"]
    return {"reference": source,
            "accuracy": {"mean_deg": acc_mean, "p95_deg": acc_p95},
            "smoothness": {"mean_deg": smooth_mean, "p95_deg": smooth_p95}}


def _quality(quality):
    """Smallest-angle percentiles (to 0.01 degrees) and the share of slivers under 10 deg."""
    share, (p5, p50, p95) = quality
    return {"min_angle_p5_deg": p5, "min_angle_p50_deg": p50, "min_angle_p95_deg": p95,
            "share_under_10deg": share}


def _pct(x, digits=2):
    return "n/a" if x is None else f"{100 * x:+.{digits}f} %"


def _deg(x):
    return "n/a" if x is None else f"{x:.2f}°"


def _step_text(step):
    """One post-processing step in a few words."""
    what = {"largest": lambda: f"largest of {step['components_before']} components",
            "smooth": lambda: f"smooth {step['iterations']} Taubin passes",
            "decimate": lambda: f"decimate {step['reduction']:g}"}[step["step"]]()
    if not step["applied"]:
        return f"{what} NOT applied (it would have broken the mesh)"
    return f"{what}: {step['faces_before']} -> {step['faces_after']} faces"


def _estimate_text(estimate):
    """The a-posteriori estimate in one line."""
    if not estimate["computed"]:
        return f"from the data: not computed ({estimate['reason']})"
    text = (f"from the data: volume {_pct(estimate['volume_rel_error'], 3)}, area "
            f"{_pct(estimate['area_rel_error'], 3)}")
    if not estimate["trustworthy"]:
        return f"{text}, NOT trustworthy: {'; '.join(estimate['reasons'])}"
    return text + (", unreliable (over 5 %)" if estimate["unreliable"] else "")


def format_report(report) -> str:
    """The report as a short table for the terminal (one line per topic)."""
    inp, mesh = report["input"], report["mesh"]
    spacing = "x".join(f"{s:g}" for s in inp["spacing"])
    shape = "x".join(str(s) for s in inp["shape"])
    lines = [
        ("input", f"{inp['source']} ({inp['format']}, {shape}, {inp['dtype']}, "
                  f"spacing {spacing}, {inp['space']})"),
        *([("resampled", inp["resampled"])] if inp.get("resampled") else []),
        ("extraction", f"level {report['level']:g} ({report['level_method']}), scheme "
                       f"{report['scheme']}, aux {report['aux']}"
                       + (", refined" if report.get("refined") else "")
                       + (f", step size {report['step_size']}"
                          if report.get("step_size", 1) > 1 else "")),
        ("mesh", f"{mesh['vertices']} vertices ({mesh['duplicate_vertices']} at the position "
                 f"of another), {mesh['faces']} faces, {mesh['components']} components, "
                 f"euler {mesh['euler_characteristic']}"),
        ("topology", f"{'watertight' if mesh['watertight'] else 'NOT watertight'}, "
                     f"{'manifold' if mesh['manifold'] else 'NOT manifold'} (vertices at "
                     f"equal positions merged): {mesh['boundary_edges']} boundary / "
                     f"{mesh['nonmanifold_edges']} non-manifold edges "
                     f"({mesh['misoriented_edges']} misoriented), "
                     f"{mesh['nonmanifold_vertices']} non-manifold vertices, "
                     f"{mesh['degenerate_faces']} degenerate faces"),
        ("volume", f"{report['volume']:.6g} (voxels >= level: " + (
            f"{report['voxel_volume']:.6g})" if report["voxel_volume"] is not None else
            f"{report['voxel_volume_all_components']:.6g} in all components, of which "
            f"--largest kept one)")),
        ("area", f"{report['area']:.6g}"),
    ]
    if report.get("postprocess"):
        lines.insert(3, ("postprocess", "; ".join(_step_text(step)
                                                  for step in report["postprocess"])))
    mask = report.get("mask")
    if mask:  # the pipeline adds it (extract --mask)
        lines.insert(3, ("mask", f"{mask['file']}: {mask['points_in_mask']} of {mask['points']} "
                                 f"points; only cells with all 8 corners in it are meshed, so "
                                 f"the surface is open at its border and its volume encloses "
                                 f"nothing there"))
    truth = report["truth"]
    if truth:
        lines.append(("truth", f"volume {truth['volume']:.6g} (error "
                               f"{_pct(truth['volume_rel_error'], 3)}), area "
                               f"{truth['area']:.6g} (error {_pct(truth['area_rel_error'], 3)})"))
    estimate = report.get("estimate")
    if estimate is not None:
        lines.append(("estimate", _estimate_text(estimate)))
    normals = report["normals"]
    acc, smooth = normals["accuracy"], normals["smoothness"]
    lines.append(("normals", f"accuracy vs {normals['reference']} mean {_deg(acc['mean_deg'])}, "
                             f"p95 {_deg(acc['p95_deg'])}; smoothness mean "
                             f"{_deg(smooth['mean_deg'])}, p95 {_deg(smooth['p95_deg'])}"))
    quality = report["quality"]
    if quality["min_angle_p5_deg"] is not None:
        lines.append(("quality", f"min angle p5 {_deg(quality['min_angle_p5_deg'])}, median "
                                 f"{_deg(quality['min_angle_p50_deg'])}; "
                                 f"{100 * quality['share_under_10deg']:.1f} % under 10°"))
    lines.append(("timing", ", ".join(f"{k} {v:.3f} s" for k, v in report["timing"].items())))
    width = max(len(k) for k, _ in lines)
    out = [f"{k:<{width}}  {v}" for k, v in lines]
    comps = report["components"]
    if comps["listed"]:
        out.append(f"components (largest {len(comps['listed'])} of {comps['count']}; "
                   f"estimated errors from the data where trustworthy, else from the "
                   f"sphere calibration):")
        out.append(f"  {'#':>3} {'volume':>12} {'area':>12} {'radius vox':>10} "
                   f"{'est. vol err':>13} {'est. area err':>13}  from")
        for n, c in enumerate(comps["listed"], 1):
            flag = "  unreliable" if c["unreliable"] else ""
            out.append(f"  {n:>3} {c['volume']:>12.6g} {c['area']:>12.6g} "
                       f"{c['equivalent_radius_voxels']:>10.2f} "
                       f"{_pct(c['estimated_volume_rel_error']):>13} "
                       f"{_pct(c['estimated_area_rel_error']):>13}  "
                       f"{'data' if c['estimate_source'] == 'data' else 'sphere'}{flag}")
        if comps["rest"]:
            out.append(f"  ... and {comps['rest']} smaller components")
    return "\n".join(out)


def build_label_report(volume, surfaces, *, scheme, lut=None, paths=None) -> dict:
    """The report of a label run (:func:`mtiso.extract_labels`): per label, in the order
    of ``surfaces``, its name and colour (from ``lut``, label -> ``LabelInfo``; else the
    number and None), the file it went to (``paths``), its voxels (the surface's
    ``inside_points``, as extract_labels counted them) and their volume, the volume and
    area of its mesh, and the mesh's topology after merging vertices at equal positions
    (``mesh``, as in :func:`build_report`; None for an empty surface).
    """
    entries = []
    for label, surface in surfaces.items():
        info = (lut or {}).get(label)
        mesh_volume, area = surface.measures()
        entries.append({
            "label": int(label),
            "name": info.name if info else str(label),
            "color": list(info.color) if info and info.color else None,
            "path": (paths or {}).get(label),
            "voxels": int(surface.inside_points),
            "voxel_volume": surface.inside_points * volume.voxel_volume,
            "volume": mesh_volume,
            "area": area,
            "mesh": None if surface.is_empty else mesh_summary(mesh_topology(
                surface.vertices, surface.faces,
                degenerate_area=degenerate_area(surface.spacing)),
                len(surface.vertices), len(surface.faces)),
        })
    return {"mtiso_version": __version__, "source": volume.source, "scheme": scheme,
            "space": volume.space, "labels": entries}
