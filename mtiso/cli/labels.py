"""``mtiso extract --labels``: one mesh per label of a label map, by
:func:`mtiso.extract_labels` (one pass over the volume for all labels)."""

from __future__ import annotations

import os
import re
from collections import Counter

import click

from mtiso.cli.options import Progress, check_distinct, check_suffix, refuse_options

LABEL_TEMPLATE_FIELDS = ("stem", "scheme", "label", "name")
# options of the isosurface mode that mean nothing for a label map
NOT_WITH_LABELS = ("level", "aux", "largest", "decimate", "refine", "processes", "keep_going",
                   "inside", "mask", "step_size")
_ITEM = re.compile(r"^(\d+)(?:-(\d+))?$")


def parse_labels(ctx, param, value):
    """click callback: ``all`` stays ``"all"``; ``1,2,17`` and ``1-40`` become a tuple of
    inclusive ranges ``(first, last)``; None stays None."""
    if value is None or value == "all":
        return value
    ranges = []
    for item in str(value).split(","):
        match = _ITEM.match(item.strip())
        if not match:
            raise click.BadParameter(f"{item.strip()!r} is not a label or a range; write "
                                     "all, or a comma list of N and N-M (e.g. 1,2,10-40)")
        first = int(match.group(1))
        last = int(match.group(2) or first)
        if last < first:
            raise click.BadParameter(f"{item.strip()!r}: the range ends before it starts")
        ranges.append((first, last))
    return tuple(ranges)


def check_label_options(ctx, inputs, labels, output, out_dir, scene=None, *, space=None):
    """The output template of a label run (``{label}`` filled in later; None when only a
    ``scene`` file is written); usage errors for what label mode does not take."""
    refuse_options(ctx, NOT_WITH_LABELS, "--labels")
    if len(inputs) != 1:
        raise click.UsageError("--labels takes one INPUT.")
    if scene is not None:
        from mtiso.io.export import SCENE_FORMATS

        check_suffix(scene, SCENE_FORMATS, ["--scene"], "scene")
        if output is None and out_dir is None:
            return None
    if output is None and out_dir is None:
        raise click.UsageError("--labels writes one mesh per label: give -o TEMPLATE "
                               "(e.g. '{label}.ply'), --out-dir or --scene FILE")
    template = output or "{label}.ply"
    _check_fields(template)
    if out_dir is not None:
        template = os.path.join(out_dir.replace("{", "{{").replace("}", "}}"), template)
    single = labels != "all" and len(labels) == 1 and labels[0][0] == labels[0][1]
    if "{label}" not in template and "{name}" not in template and not single:
        raise click.BadParameter(f"{template!r}: several labels need {{label}} or {{name}} in "
                                 "the name",
                                 param_hint=["-o", "--output"])
    from mtiso.io.export import FORMATS

    check_suffix(template, FORMATS, ["-o", "--output"], "mesh")
    if str(space).lower() == "voxel" and template.lower().endswith(".gii"):
        raise click.BadParameter(f"voxel: {template!r} is a GIfTI surface, in RAS "
                                 f"millimetres; use ras or lps", param_hint=["--space"])
    return template


def _check_fields(template):
    import string

    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as err:
        raise click.BadParameter(f"{template!r}: {err} (write {{{{ and }}}} for braces)",
                                 param_hint=["-o", "--output"]) from None
    for _, name, spec, conversion in parts:
        if name is not None and (name not in LABEL_TEMPLATE_FIELDS or spec or conversion):
            raise click.BadParameter(
                f"{template!r}: {{{name}}} is not a field with --labels; use "
                f"{', '.join('{' + f + '}' for f in LABEL_TEMPLATE_FIELDS)}",
                param_hint=["-o", "--output"])


def extract_label_meshes(input, opts, labels, template, *, ascii, force, stem, lut=None,
                         min_voxels=None, smooth=None, scene=None, report_path=None,
                         json_out=False):
    """Load ``input``, extract the ``labels`` (``"all"`` or ranges) and write a mesh per
    label present (labels that are not present, or whose surface is empty, are named
    on stderr and skipped); names and colours from the lookup table file ``lut`` (or a
    Slicer segmentation's header), each label's pieces under ``min_voxels`` voxels
    dropped, ``smooth`` passes of joint smoothing (shared interfaces stay shared), the
    per-label report written to ``report_path`` and/or printed as one JSON line, and all
    labels in one ``scene`` file (``template`` None: only there)."""
    import json

    from mtiso import pipeline
    from mtiso.analysis.meshops import drop_small_components, smooth_jointly
    from mtiso.analysis.report import build_label_report
    from mtiso.errors import EmptySurfaceError, InputError
    from mtiso.io import export
    from mtiso.io.lut import read_lut, safe_name, segment_table
    from mtiso.labels import _extract

    def chosen(present):  # the labels present, known from extract's count pass
        if labels == "all":
            return [label for label in present if label != 0]
        return [label for label in present
                if any(first <= label <= last for first, last in labels)]

    table = read_lut(lut) if lut is not None else None
    progress = Progress(3 + (smooth is not None), quiet=opts.quiet, verbose=opts.verbose)
    volume = pipeline.load_volume(input, opts.pipeline(), progress)
    if table is None:  # a Slicer segmentation names its segments itself
        table = segment_table(volume.meta.get("nrrd", {}))
    try:
        with progress.stage("extract", f"extract labels, scheme {opts.scheme}, "
                                       f"space {volume.space}"):
            surfaces = _extract(volume, chosen, scheme=opts.scheme, close=opts.close)
            if labels != "all":
                missing = sorted({first for first, last in labels if first == last}
                                 - set(surfaces))
                if missing:
                    progress.note(f"labels not in the volume: "
                                  f"{', '.join(str(label) for label in missing)}")
                if not surfaces:
                    raise EmptySurfaceError(input, "none of the labels asked for is in the "
                                                   "volume: nothing written")
            if min_voxels is not None:
                surfaces = {label: drop_small_components(surface,
                                                         min_voxels * volume.voxel_volume)
                            for label, surface in surfaces.items()}
        if smooth is not None:
            with progress.stage("smooth", f"smooth jointly, {smooth} passes"):
                surfaces = smooth_jointly(surfaces, iterations=smooth)
    except ValueError as err:  # a map that is not labels (floats, NaN, ...)
        if isinstance(err, InputError):
            raise
        raise InputError(volume.source, str(err)) from None
    empty = [label for label, surface in surfaces.items() if surface.is_empty]
    if empty:
        progress.note(f"labels with an empty surface (not written): "
                      f"{', '.join(str(label) for label in empty)}")
    names = {label: table[label].name if label in table else str(label) for label in surfaces}
    full = [label for label, surface in surfaces.items() if not surface.is_empty]
    if not full:
        raise EmptySurfaceError(input, "no label has a surface: nothing written")
    paths = {} if template is None else {
        label: template.format(stem=stem, scheme=opts.scheme, label=label,
                               name=safe_name(names[label])) for label in full}
    outputs = ([("-o", path) for path in paths.values()]
               + [(option, path) for option, path in (("--scene", scene),
                                                      ("--report", report_path)) if path])
    check_distinct(outputs, [input])
    for _, path in outputs:
        export.check_output(path, force=force)
    report = None
    if report_path is not None or json_out:
        report = build_label_report(volume, surfaces, scheme=opts.scheme, lut=table,
                                    paths=paths)
    staged = []
    try:
        with progress.stage("write", f"write {len(outputs)} files"):
            for label, path in paths.items():
                export.make_folder(path)
                staged.append(export.stage_mesh(surfaces[label], path, ascii=ascii, force=force,
                                                space=volume.space))
            if scene is not None:
                export.make_folder(scene)
                staged.append(export.stage(scene, export.encode_scene(
                    _scene_parts(surfaces, full, names, table), scene, space=volume.space),
                    force=force))
            if report_path is not None:
                export.make_folder(report_path)
                text = json.dumps(report, indent=2, default=pipeline.json_default) + "\n"
                staged.append(export.stage(report_path, text.encode(), force=force))
        for pending in staged:
            pending.commit()
    finally:
        for pending in staged:  # a step failed: no temporary file is left
            pending.discard()
    if json_out:
        click.echo(json.dumps(report, default=pipeline.json_default))
    for label in full:
        surface = surfaces[label]
        volume_mm3, area = surface.measures()
        named = f" ({names[label]})" if label in table else ""
        progress.note(f"{paths.get(label, scene)}: label {label}{named}, "
                      f"{len(surface.vertices)} vertices, {len(surface.faces)} triangles, "
                      f"volume {volume_mm3:.6g} mm^3, area {area:.6g} mm^2")


def _scene_parts(surfaces, labels, names, table):
    """(name, surface, colour) of each label for a scene file; a name that several
    labels share gets its label appended, so that every node's name is its own."""
    counts = Counter(names[label] for label in labels)
    return [(names[label] if counts[names[label]] == 1 else f"{names[label]}_{label}",
             surfaces[label], table[label].color if label in table else None)
            for label in labels]
