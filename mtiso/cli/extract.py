"""``mtiso extract``: volume(s) in, mesh file(s) and report out."""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent import futures

import click

from mtiso.cli import exitcodes
from mtiso.cli.options import Progress, extraction_options, handle_errors, run_extraction
from mtiso.errors import OutputError, UnavailableError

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


def output_path(template, input, *, scheme, level=None) -> str:
    """``template`` with ``{stem}``, ``{scheme}`` and ``{level}`` filled in."""
    values = {"stem": input_stem(input), "scheme": scheme,
              "level": "{level}" if level is None else f"{level:g}"}
    try:
        return template.format(**values)
    except (KeyError, IndexError, ValueError) as err:
        raise click.UsageError(f"bad output template {template!r}: use {{stem}}, {{scheme}}, "
                               f"{{level}} ({err})") from None


def _plan_outputs(inputs, output, out_dir, report, json_out, scheme):
    """Output and report templates per input; usage errors before any work."""
    if output is None and out_dir is None and report is None and not json_out:
        raise click.UsageError("nothing to write: give -o OUTPUT, --out-dir, --report or --json")
    if out_dir is not None:
        output = os.path.join(out_dir, output or "{stem}.ply")
    if len(inputs) > 1:
        for name, template in (("-o/--out-dir", output), ("--report", report)):
            if template is not None:
                paths = [output_path(template, i, scheme=scheme) for i in inputs]
                if len(set(paths)) < len(paths):
                    raise click.UsageError(
                        f"{len(inputs)} inputs would write the same {name} file {paths[0]!r}: "
                        f"use a template with {{stem}} or --out-dir")
    return output, report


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
    from mtiso.io import meshops

    steps = [name for name, on in (("largest", largest), ("smooth", smooth),
                                   ("decimate", decimate)) if on]
    with progress.stage("postprocess", f"{', '.join(steps)}"):
        if largest:
            surface = meshops.largest_component(surface)
        if smooth:
            surface = meshops.smooth_taubin(surface, iterations=smooth)
        if decimate:
            surface = meshops.decimate(surface, reduction=decimate)
    progress.detail(f"      now {len(surface.vertices)} vertices, {len(surface.faces)} triangles")
    return surface


def _extract_one(input, opts, *, output, report_path, ascii, largest, smooth, decimate,
                 json_out, force, argv):
    from mtiso.io.export import check_target, mesh_format, save, write_atomic

    started = time.perf_counter()
    if output is not None:
        mesh_format(output)
        if "{level}" not in output:
            check_target(output, force=force)
    if report_path is not None and "{level}" not in report_path:
        check_target(report_path, force=force)
    with_report = report_path is not None or json_out
    stages = 2 + bool(largest or smooth or decimate) + (output is not None) + with_report
    progress = Progress(stages, quiet=opts.quiet, verbose=opts.verbose)
    result = run_extraction(input, opts, progress)
    surface = result.surface
    if largest or smooth or decimate:
        surface = _postprocess(surface, largest=largest, smooth=smooth, decimate=decimate,
                               progress=progress)
        result.surface = surface
    writing = None
    if output is not None:
        output = output.replace("{level}", f"{result.level:g}")
        mesh_options = dict(ascii=ascii, force=force, space=result.volume.space)
        if with_report:  # the report needs no file: it is measured while the mesh is written
            writing = progress.background("write", f"write {output}", save, surface, output,
                                          **mesh_options)
        else:
            with progress.stage("write", f"write {output}"):
                save(surface, output, **mesh_options)
    report = None
    try:
        if with_report:
            with progress.stage("report", "report"):
                report = _report(result, dict(progress.timing), argv)
    finally:
        if writing is not None:  # an error in the report must not leave it half written
            futures.wait([writing])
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
            report_path = report_path.replace("{level}", f"{result.level:g}")
            write_atomic(report_path, text.encode(), force=force)
    if report is not None and not json_out:  # the report as a table on the terminal
        from mtiso.analysis.report import format_report

        progress.note(format_report(report))
    elif not opts.quiet:  # the measures cost time on big meshes
        progress.note(f"{output or input}: {len(surface.vertices)} vertices, "
                      f"{len(surface.faces)} triangles, level {result.level:g} "
                      f"({result.level_method}), scheme {surface.scheme}, aux {surface.aux}, "
                      f"space {result.volume.space}, volume {surface.volume:.6g} mm^3, "
                      f"area {surface.area:.6g} mm^2")
    return report


@click.command(epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("inputs", nargs=-1, required=True, metavar="INPUT...")
@click.option("-o", "--output", default=None, metavar="PATH",
              help="Mesh file; the suffix picks the format: .ply (binary) .obj .stl .off .glb. "
                   "With several inputs a template with {stem}, {scheme}, {level}.")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None,
              help="Folder for the meshes ({stem}.ply, or the -o template inside it).")
@click.option("--ascii", is_flag=True, help="Text PLY/STL instead of binary.")
@click.option("--largest", is_flag=True, help="Keep only the largest connected component.")
@click.option("--smooth", type=click.IntRange(min=1), default=None, metavar="N",
              help="N passes of Taubin smoothing (keeps the volume).")
@click.option("--decimate", type=click.FloatRange(0, 1, min_open=True, max_open=True),
              default=None, metavar="FRACTION",
              help="Remove this fraction of the triangles by quadric decimation (0.9 keeps 10%).")
@click.option("--report", "report_path", default=None, metavar="PATH.json",
              help="Write the accuracy report (JSON).")
@click.option("--json", "json_out", is_flag=True, help="Print the report (JSON) to stdout.")
@click.option("--force", is_flag=True, help="Overwrite existing output files.")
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
    output, report_path = _plan_outputs(inputs, output, out_dir, report_path, json_out,
                                        opts.scheme)
    if out_dir is not None and not os.path.isdir(out_dir):
        try:
            os.makedirs(out_dir)
        except OSError as err:
            raise OutputError(out_dir, f"cannot create folder: {err.strerror}") from None
    argv = list(sys.argv)
    reports = []
    for input in inputs:
        target = None if output is None else output_path(output, input, scheme=opts.scheme)
        report_target = (None if report_path is None
                         else output_path(report_path, input, scheme=opts.scheme))
        reports.append(_extract_one(input, opts, output=target, report_path=report_target,
                                    ascii=ascii, largest=largest, smooth=smooth,
                                    decimate=decimate, json_out=json_out, force=force,
                                    argv=argv))
    if json_out:
        payload = reports[0] if len(reports) == 1 else reports
        click.echo(json.dumps(payload, indent=2, default=_json_default))
