"""``mtiso extract``: volume(s) in, mesh file(s) and report out."""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent import futures

import click

from mtiso.cli import exitcodes
from mtiso.cli.options import (Command, FiniteFloatRange, Progress, check_distinct, check_suffix,
                               check_template, extraction_options, handle_errors, run_extraction)
from mtiso.errors import UnavailableError
from mtiso.io import export

EPILOG = """\b
Examples:
  mtiso extract phantom:sphere:radius=10 -o sphere.ply --report report.json
  mtiso extract brain.nii.gz -l 300 -s 24 --aux cubic --largest -o brain.stl
  mtiso extract ct_series/ --space lps --smooth 10 --decimate 0.8 -o ct.obj
  mtiso extract a.nii b.nii --out-dir meshes/          (meshes/a.ply, meshes/b.ply)
  mtiso extract *.nii.gz -o '{stem}_{scheme}_{level}.ply'
  mtiso extract scan.raw --shape 256x256x128 --dtype int16 --spacing 0.5x0.5x1 -o s.ply

""" + exitcodes.help_text()


def input_stem(input) -> str:
    """A short name for ``input`` used in ``{stem}``: file name without its suffixes."""
    text = str(input)
    if text.startswith("phantom:"):
        return text.split(":")[1] or "phantom"
    name = os.path.basename(os.path.normpath(text))
    for suffix in (".nii.gz", ".nii", ".mgz", ".mgh", ".npy", ".raw", ".bin", ".dcm", ".gz"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def output_path(template, input, *, scheme) -> str:
    """``template`` (checked by :func:`check_template`) with ``{stem}`` and ``{scheme}``
    filled in; ``{level}`` stays until the level is known."""
    return template.format(stem=input_stem(input), scheme=scheme, level="{level}")


def _plan_outputs(inputs, *, output, out_dir, report, json_out, ascii, scheme):
    """The mesh and report path (templates) of each input; usage errors before any work."""
    if output is None and out_dir is None and report is None and not json_out:
        raise click.UsageError("nothing to write: give -o OUTPUT, --out-dir, --report or --json")
    for hint, template in ((["-o", "--output"], output), (["--report"], report)):
        if template is not None:
            check_template(template, hint)
    if out_dir is not None:  # a brace in the folder's name is no field
        output = os.path.join(out_dir.replace("{", "{{").replace("}", "}}"),
                              output or "{stem}.ply")
    plan = [(None if output is None else output_path(output, i, scheme=scheme),
             None if report is None else output_path(report, i, scheme=scheme)) for i in inputs]
    if output is not None:
        check_suffix(plan[0][0], export.FORMATS, ["-o", "--output"], "mesh")
    if ascii and (output is None or os.path.splitext(output)[1].lower() not in (".ply", ".stl")):
        raise click.UsageError("Option '--ascii' applies only to a .ply or .stl output (-o).")
    for name, column in (("-o/--out-dir", 0), ("--report", 1)):
        paths = [row[column] for row in plan]
        if len(inputs) > 1 and paths[0] is not None and len(set(paths)) < len(paths):
            raise click.UsageError(
                f"{len(inputs)} inputs would write the same {name} file {paths[0]!r}: "
                f"use a template with {{stem}} or --out-dir")
    check_distinct([(name, path) for row in plan for name, path in zip(("-o", "--report"), row)],
                   inputs)
    return plan


def _json_default(value):
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _report(result, timing, argv):
    try:
        from mtiso.analysis.report import build_report
    except ImportError as err:
        raise UnavailableError("--report", f"the report builder is not available ({err})") from None
    report = build_report(result.volume, result.surface, level=result.level,
                          level_method=result.level_method, timing=timing, argv=argv)
    report.setdefault("space", result.volume.space)
    return report


def _postprocess(surface, *, largest, smooth, decimate, progress):
    from mtiso.analysis import meshops

    steps = [name for name, on in (("largest", largest), ("smooth", smooth),
                                   ("decimate", decimate)) if on]
    with progress.stage("postprocess", f"{', '.join(steps)}"):
        if largest:
            surface = meshops.largest_component(surface)
        if smooth:
            try:
                surface = meshops.smooth_taubin(surface, iterations=smooth)
            except ValueError as err:
                raise click.BadParameter(str(err), param_hint="'--smooth'") from None
        if decimate:
            surface = meshops.decimate(surface, reduction=decimate)
    progress.detail(f"      now {len(surface.vertices)} vertices, {len(surface.faces)} triangles")
    return surface


def _extract_one(input, opts, *, output, report_path, ascii, largest, smooth, decimate,
                 json_out, force, argv):
    started = time.perf_counter()
    for path in (output, report_path):
        if path is not None and "{level}" not in path:
            export.check_output(path, force=force)
    with_report = report_path is not None or json_out
    stages = 2 + bool(largest or smooth or decimate) + (output is not None) + with_report
    progress = Progress(stages, quiet=opts.quiet, verbose=opts.verbose)
    result = run_extraction(input, opts, progress)
    surface = result.surface
    if largest or smooth or decimate:
        surface = _postprocess(surface, largest=largest, smooth=smooth, decimate=decimate,
                               progress=progress)
        result.surface = surface
    if "{level}" in (output or "") + (report_path or ""):
        output, report_path = (path and path.replace("{level}", f"{result.level:g}")
                               for path in (output, report_path))
        check_distinct([("-o", output), ("--report", report_path)], [input])
        for path in (output, report_path):
            if path is not None:
                export.check_output(path, force=force)
    for path in (output, report_path):
        if path is not None:
            export.make_folder(path)  # missing folders are made once the surface exists
    writing = None
    staged = []  # outputs in temporary files, put in place only once all are written
    try:
        if output is not None:
            mesh_options = dict(ascii=ascii, force=force, space=result.volume.space)
            if with_report or not opts.quiet:  # report or summary measured during the write
                writing = progress.background("write", f"write {output}", export.stage_mesh,
                                              surface, output, **mesh_options)
            else:
                with progress.stage("write", f"write {output}"):
                    staged.append(export.stage_mesh(surface, output, **mesh_options))
        report = measures = None
        try:
            if with_report:
                with progress.stage("report", "report"):
                    report = _report(result, dict(progress.timing), argv)
            elif not opts.quiet:
                measures = surface.measures()
        finally:
            if writing is not None:  # an error in the report must not leave it half written
                futures.wait([writing])
                if writing.exception() is None:
                    staged.append(writing.result())
        if writing is not None:
            writing.result()  # raises the write's error
        if with_report:
            if "write" in progress.timing:
                report["timing"]["write"] = progress.timing["write"]
            report["timing"]["total"] = time.perf_counter() - started
            if output is not None:
                report.setdefault("output", output)
            text = json.dumps(report, indent=2, default=_json_default) + "\n"
            if report_path is not None:
                staged.append(export.stage(report_path, text.encode(), force=force))
        for pending in sorted(staged, key=lambda s: s.how != "stream"):
            pending.commit()  # streams first: a FIFO without a reader fails before any file
    finally:
        for pending in staged:  # a step failed: no temporary file of this input is left
            pending.discard()
    if report is not None and not json_out:  # the report as a table on the terminal
        from mtiso.analysis.report import format_report

        progress.note(format_report(report))
    elif measures is not None:
        progress.note(f"{output or input}: {len(surface.vertices)} vertices, "
                      f"{len(surface.faces)} triangles, level {result.level:g} "
                      f"({result.level_method}), scheme {surface.scheme}, aux {surface.aux}, "
                      f"space {result.volume.space}, volume {measures[0]:.6g} mm^3, "
                      f"area {measures[1]:.6g} mm^2")
    return report


@click.command(cls=Command, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("inputs", nargs=-1, required=True, metavar="INPUT...")
@click.option("-o", "--output", default=None, metavar="PATH",
              help="Mesh file; the suffix picks the format: .ply (binary) .obj .stl .off .glb. "
                   "With several inputs a template with {stem}, {scheme}, {level}. "
                   "Missing folders are created.")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Folder for the meshes ({stem}.ply, or the -o template inside it); "
                   "created if missing.")
@click.option("--ascii", is_flag=True, help="Text PLY/STL instead of binary (.ply, .stl).")
@click.option("--largest", is_flag=True, help="Keep only the largest connected component.")
@click.option("--smooth", type=click.IntRange(min=1), default=None, metavar="N",
              help="N passes of Taubin smoothing (keeps the volume).")
@click.option("--decimate", type=FiniteFloatRange(0, 1, min_open=True, max_open=True),
              default=None, metavar="FRACTION",
              help="Remove this fraction of the triangles by quadric decimation (0.9 keeps 10%).")
@click.option("--report", "report_path", default=None, metavar="PATH.json",
              help="Write the accuracy report (JSON); a template like -o.")
@click.option("--json", "json_out", is_flag=True, help="Print the report (JSON) to stdout.")
@click.option("-f", "--force", is_flag=True, help="Overwrite existing output files.")
@extraction_options
@handle_errors
def extract(inputs, output, out_dir, ascii, largest, smooth, decimate, report_path, json_out,
            force, opts):
    """Extract the isosurface of each INPUT and write it as a mesh.

    INPUT is a NIfTI (.nii, .nii.gz), MGH (.mgz), DICOM folder or file, raw (.raw,
    .bin with --shape and --dtype), .npy file, or phantom:NAME[:key=value,...]
    (sphere, ellipsoid, torus; e.g. phantom:sphere:radius=10,spacing=0.5).
    Vertices are in millimetres in the chosen --space, triangles wound outward.
    """
    from mtiso.analysis.meshops import check_available

    plan = _plan_outputs(inputs, output=output, out_dir=out_dir, report=report_path,
                         json_out=json_out, ascii=ascii, scheme=opts.scheme)
    check_available(smooth=bool(smooth), decimate=bool(decimate))
    argv = list(sys.argv)
    reports = []
    for input, (target, report_target) in zip(inputs, plan):
        reports.append(_extract_one(input, opts, output=target, report_path=report_target,
                                    ascii=ascii, largest=largest, smooth=smooth,
                                    decimate=decimate, json_out=json_out, force=force,
                                    argv=argv))
    if json_out:
        payload = reports[0] if len(reports) == 1 else reports
        click.echo(json.dumps(payload, indent=2, default=_json_default))
