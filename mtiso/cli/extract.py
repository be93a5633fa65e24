"""``mtiso extract``: volume(s) in, mesh file(s) and report out."""

from __future__ import annotations

import json
import os
import sys

import click

from mtiso.cli import exitcodes
from mtiso.cli.chunked import check_block_options, extract_in_blocks
from mtiso.cli.labels import check_label_options, extract_label_meshes, parse_labels
from mtiso.cli.options import (Command, FiniteFloatRange, Progress, check_distinct, check_suffix,
                               check_template, describe_error, extraction_options,
                               handle_errors)
from mtiso.errors import MtisoError

EPILOG = """\b
Examples:
  mtiso extract phantom:sphere:radius=10 -o sphere.ply --report report.json
  mtiso extract brain.nii.gz -l 300 -s 24 --aux cubic --largest -o brain.stl
  mtiso extract ct_series/ --space lps --smooth 10 --decimate 0.8 -o ct.obj
  mtiso extract a.nii b.nii --out-dir meshes/          (meshes/a.ply, meshes/b.ply)
  mtiso extract *.nii.gz -o '{stem}_{scheme}_{level}.ply'
  mtiso extract scan.raw --shape 256x256x128 --dtype int16 --spacing 0.5x0.5x1 -o s.ply
  mtiso extract aseg.nii.gz --labels 2,41,10-13 -o 'aseg_{label}.ply'
  mtiso extract ct.zarr -l 300 --block 64 -o ct.ply --report ct.json

""" + exitcodes.help_text()


def input_stem(input) -> str:
    """A short name for ``input`` used in ``{stem}``: file name without its suffixes."""
    text = str(input)
    if text.startswith("phantom:"):
        return text.split(":")[1] or "phantom"
    name = os.path.basename(os.path.normpath(text))
    for suffix in (".nii.gz", ".nii", ".mgz", ".mgh", ".seg.nrrd", ".nrrd", ".nhdr", ".mha",
                   ".mhd", ".mnc", ".hdr", ".img", ".par", ".rec", ".brik.gz", ".brik", ".head",
                   ".npy", ".raw", ".bin", ".dcm", ".ome.zarr", ".zarr", ".h5", ".hdf5",
                   ".he5", ".gz"):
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
        from mtiso.io.export import FORMATS

        check_suffix(plan[0][0], FORMATS, ["-o", "--output"], "mesh")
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


def _extract_one(input, opts, *, output, report_path, ascii, largest, smooth, decimate,
                 normals, refine, mask, step_size, json_out, force, argv, bar=None,
                 stage_lines=True):
    """Run the pipeline on ``input``: (its report or None, the summary to show or None).
    Stage lines go above ``bar`` (a progress bar over inputs), or nowhere without
    ``stage_lines``."""
    from mtiso import pipeline  # here: `mtiso --help` imports every command

    options = opts.pipeline(largest=largest, smooth=smooth, decimate=decimate, normals=normals,
                            refine=refine, mask=mask, step_size=step_size, output=output,
                            report=report_path,
                            build_report=json_out, summary=not opts.quiet, ascii=ascii,
                            force=force, argv=argv)
    progress = Progress(options.stage_count(), quiet=opts.quiet, verbose=opts.verbose, bar=bar)
    progress.live = progress.live and stage_lines
    try:
        result = pipeline.run(input, options, on_stage=progress.show)
    except pipeline.OptionError as err:
        if err.option is None:
            raise click.UsageError(str(err)) from None
        raise click.BadParameter(str(err), param_hint=f"'--{err.option}'") from None
    surface = result.surface
    summary = None
    if opts.quiet:
        pass
    elif result.report is not None and not json_out:  # the report as a table on the terminal
        from mtiso.analysis.report import format_report

        summary = format_report(result.report)
    elif result.measures is not None:
        summary = (f"{result.output or input}: {len(surface.vertices)} vertices, "
                   f"{len(surface.faces)} triangles, level {result.level:g} "
                   f"({result.level_method}), scheme {surface.scheme}, aux {surface.aux}, "
                   f"space {result.volume.space}, volume {result.measures[0]:.6g} mm^3, "
                   f"area {result.measures[1]:.6g} mm^2")
    return result.report, summary


def read_input_list(source) -> list:
    """The inputs listed one per line in the file ``source`` (``-``: stdin); blank lines
    and lines starting with ``#`` are skipped."""
    if source == "-":
        text = sys.stdin.read()
    else:
        try:
            with open(source, encoding="utf-8") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as err:
            reason = getattr(err, "strerror", None) or "not a UTF-8 text file"
            raise click.BadParameter(f"{source!r}: {reason}", param_hint="'--from-list'")
    return [line.strip() for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


@click.command(cls=Command, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("inputs", nargs=-1, required=False, metavar="INPUT...")
@click.option("--from-list", "input_list", default=None, metavar="FILE",
              help="Also read inputs from FILE, one per line ('-': stdin; # comments).")
@click.option("-j", "--jobs", "processes", type=click.IntRange(min=1), default=1, metavar="N",
              help="Run N inputs at once in worker processes; stdout and files are those of "
                   "-j 1 (stderr lines come as inputs finish).")
@click.option("--keep-going", is_flag=True,
              help="Go on after an input fails; exit with the highest code met and say how "
                   "many failed.")
@click.option("-o", "--output", default=None, metavar="PATH",
              help="Mesh file; the suffix picks the format: .ply (binary) .obj .stl .off .glb "
                   ".gii (GIfTI, e.g. brain.surf.gii). "
                   "With several inputs a template with {stem}, {scheme}, {level}. "
                   "Missing folders are created.")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Folder for the meshes ({stem}.ply, or the -o template inside it); "
                   "created if missing.")
@click.option("--ascii", is_flag=True, help="Text PLY/STL instead of binary (.ply, .stl).")
@click.option("--largest", is_flag=True, help="Keep only the largest connected component.")
@click.option("--smooth", type=click.IntRange(min=1), default=None, metavar="N",
              help="N passes of Taubin smoothing (keeps the volume); with --labels joint, "
                   "so that neighbouring labels still share their interface.")
@click.option("--decimate", type=FiniteFloatRange(0, 1, min_open=True, max_open=True),
              default=None, metavar="FRACTION",
              help="Remove this fraction of the triangles by quadric decimation (0.9 keeps 10%), "
                   "keeping the mesh closed and manifold.")
@click.option("--refine", is_flag=True,
              help="Move each vertex along its edge to the tricubic reconstruction's crossing "
                   "of the level: the same triangles, about half the volume error.")
@click.option("--normals", is_flag=True,
              help="Write vertex normals from the data gradient (as VTK computes them) to a "
                   ".ply, .obj or .glb mesh, for smooth shading. Not with --largest, --smooth, "
                   "--decimate.")
@click.option("--mask", default=None, metavar="FILE",
              help="Mesh only the cells whose 8 corners are nonzero in FILE, a volume on "
                   "the input's grid (any format INPUT may be): the surface ends, open, at "
                   "the mask's border.")
@click.option("--step-size", type=click.IntRange(min=1), default=1, metavar="N",
              help="Use every N-th voxel along each axis (as scikit-image's step_size): a "
                   "coarser, quicker preview with about N^2 times fewer triangles.")
@click.option("--report", "report_path", default=None, metavar="PATH.json",
              help="Write the accuracy report (JSON); a template like -o.")
@click.option("--json", "json_out", is_flag=True,
              help="Print each input's report to stdout as one JSON line (JSON Lines), as it "
                   "is done; a failed input's line has input, error and exit_code.")
@click.option("-f", "--force", is_flag=True, help="Overwrite existing output files.")
@click.option("--labels", default=None, metavar="all|N,M|N-M", callback=parse_labels,
              help="INPUT is a label map: write one mesh per label (all: every label but 0; "
                   "or a comma list of labels and ranges), all in one pass; -o is a template "
                   "with {label} or {name} (default {label}.ply in --out-dir). Not with "
                   "--level, --aux, --inside, --largest, --decimate, -j, "
                   "--keep-going.")
@click.option("--lut", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="With --labels: label names and colours, for {name} and the report "
                   "(FreeSurferColorLUT.txt or a Slicer colour table, ITK-SNAP label "
                   "descriptions, or CSV/TSV label,name[,r,g,b]).")
@click.option("--scene", default=None, metavar="FILE.glb|FILE.obj",
              help="With --labels: also (or, without -o/--out-dir, only) one file holding "
                   "every label, named (and coloured, in GLB) from --lut.")
@click.option("--min-voxels", type=click.IntRange(min=1), default=None, metavar="N",
              help="With --labels: drop each label's connected pieces (and cavities) that "
                   "enclose fewer than N voxels.")
@click.option("--block", type=click.IntRange(min=1), default=None, metavar="N",
              help="INPUT is bigger than memory (zarr, OME-Zarr, HDF5 file.h5:/path, NIfTI): "
                   "mesh it in slabs of N cell layers, on dask, the same mesh byte for byte, "
                   "written in place to a binary .ply or .stl (needs a numeric --level).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="With --block: run the slabs on this dask.distributed scheduler "
                   "(tcp://host:8786; the output folder must be one its workers share) "
                   "instead of dask's threads.")
@extraction_options
@handle_errors
def extract(inputs, input_list, processes, keep_going, output, out_dir, ascii, largest, smooth,
            decimate, refine, normals, mask, step_size, report_path, json_out, force, labels,
            lut, scene, min_voxels, block, scheduler, opts):
    """Extract the isosurface of each INPUT and write it as a mesh.

    INPUT is a NIfTI (.nii, .nii.gz), MGH (.mgz), Analyze, MINC, PAR/REC, AFNI, NRRD,
    MetaImage, DICOM folder or file, raw (.raw, .bin with --shape and --dtype), .npy
    file, or phantom:NAME[:key=value,...] (sphere, ellipsoid, torus; e.g.
    phantom:sphere:radius=10,spacing=0.5). Several inputs run one after the other;
    --keep-going goes on past a failed one.
    Vertices are in millimetres in the chosen --space, triangles wound outward.
    """
    from mtiso.analysis.meshops import check_available

    inputs = list(inputs) + (read_input_list(input_list) if input_list is not None else [])
    if not inputs:
        raise click.UsageError("Missing argument 'INPUT...' (or --from-list FILE).")
    if labels is not None:
        template = check_label_options(click.get_current_context(), inputs, labels, output,
                                       out_dir, scene, space=opts.space)
        extract_label_meshes(inputs[0], opts, labels, template, ascii=ascii, force=force,
                             stem=input_stem(inputs[0]), lut=lut, min_voxels=min_voxels,
                             smooth=smooth, scene=scene,
                             report_path=report_path, json_out=json_out)
        return
    if block is not None or scheduler is not None:
        check_block_options(click.get_current_context(), inputs, output, report_path, json_out)
        extract_in_blocks(inputs[0], opts, block=block, scheduler=scheduler, output=output,
                          report_path=report_path, json_out=json_out, force=force)
        return
    for name, value in (("--lut", lut), ("--scene", scene), ("--min-voxels", min_voxels)):
        if value is not None:
            raise click.UsageError(f"Option '{name}' applies only with --labels.")
    plan = _plan_outputs(inputs, output=output, out_dir=out_dir, report=report_path,
                         json_out=json_out, ascii=ascii, scheme=opts.scheme)
    check_available(smooth=bool(smooth), decimate=bool(decimate))
    argv = list(sys.argv)
    jobs = [(input, dict(output=target, report_path=report_target, ascii=ascii,
                         largest=largest, smooth=smooth, decimate=decimate, normals=normals,
                         refine=refine, mask=mask, step_size=step_size, json_out=json_out,
                         force=force, argv=argv))
            for input, (target, report_target) in zip(inputs, plan)]
    bar = _input_bar(len(jobs), opts.quiet)
    if processes > 1 and len(jobs) > 1:
        for _, options in jobs:  # the workers' stage lines would interleave
            options["stage_lines"] = False
        outcomes = _in_processes(jobs, opts, processes, click.get_current_context().params)
    else:
        outcomes = (_outcome(input, opts, dict(options, bar=bar), keep_going)
                    for input, options in jobs)
    say = (lambda line: bar.write(line, file=sys.stderr)) if bar is not None else (
        lambda line: click.echo(line, err=True))
    failed, worst = 0, 0
    try:
        for (input, _), outcome in zip(jobs, outcomes):
            if bar is not None:
                bar.update(1)
            if outcome[0] == "usage":
                raise click.UsageError(outcome[1])
            if outcome[0] == "ok":
                if outcome[2] is not None:
                    say(outcome[2])
                if json_out:  # one line per input, as it is done: a later failure loses nothing
                    click.echo(outcome[1])
                continue
            _, message, code = outcome
            say(f"Error: {message}")
            if not keep_going:
                sys.exit(code)
            if json_out:
                click.echo(json.dumps({"input": str(input), "error": message,
                                       "exit_code": code}))
            failed, worst = failed + 1, max(worst, code)
    finally:
        outcomes.close()  # a pool cancels the inputs not started
        if bar is not None:
            bar.close()
    if failed:
        click.echo(f"Error: {failed} of {len(inputs)} inputs failed", err=True)
        sys.exit(worst)


def _input_bar(count, quiet):
    """A progress bar over several inputs on a terminal (tqdm), else None."""
    if count < 2 or quiet or not on_terminal():
        return None
    from tqdm import tqdm

    return tqdm(total=count, unit="input", file=sys.stderr, dynamic_ncols=True)


def on_terminal() -> bool:
    """Whether stderr is a terminal (where a bar over several inputs is shown)."""
    return sys.stderr.isatty()


def _outcome(input, opts, options, keep_going=True, params=None):
    """("ok", the report as one JSON line or None, the summary or None), ("error",
    message, exit code) for a library error (raised instead without ``keep_going``,
    where handle_errors says it), or, in a worker process, ("usage", message)."""
    from mtiso.pipeline import json_default

    try:
        report, summary = _extract_one(input, opts, **options)
    except (MtisoError, MemoryError) as err:
        if not keep_going:
            raise
        return ("error", *describe_error(err, params))
    return "ok", None if report is None else json.dumps(report, default=json_default), summary


def _in_processes(jobs, opts, processes, params):
    """The outcomes of ``jobs`` (see :func:`_outcome`) computed by ``processes`` worker
    processes, yielded in the order of the jobs (so that stdout and the files are those
    of one process); the pool is shut down, unstarted jobs cancelled, when the caller
    stops asking."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawn: a forked numba thread pool can deadlock; workers load the cached kernels
    pool = ProcessPoolExecutor(max_workers=min(processes, len(jobs)),
                               mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = [pool.submit(_worker, input, opts, options, params) for input, options in jobs]
        for future in futures:
            yield future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _worker(input, opts, options, params):
    """:func:`_outcome` in a worker process, for :func:`_in_processes`."""
    with click.Context(extract, info_name="extract") as context:
        context.params.update(params)
        try:
            return _outcome(input, opts, options, params=params)
        except click.ClickException as err:
            return "usage", err.format_message()
