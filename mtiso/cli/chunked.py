"""``mtiso extract --block N``: a volume bigger than memory meshed slab by slab
(:func:`mtiso.pipeline.run_chunked`), the mesh written in place by the slabs."""

from __future__ import annotations

import json
import sys

import click

from mtiso.cli.options import Progress, refuse_options

# options of the in-memory mode that a chunked extraction does not have
NOT_WITH_BLOCKS = ("processes", "keep_going", "out_dir", "ascii", "largest", "smooth", "decimate",
                   "refine", "normals", "mask", "step_size", "labels", "lut", "scene",
                   "min_voxels", "input_list", "series", "resample", "shape", "dtype", "spacing",
                   "origin", "byte_order", "header_bytes", "order")


def check_block_options(ctx, inputs, output, report_path, json_out):
    """Usage errors for what ``--block`` does not take (before any work)."""
    refuse_options(ctx, NOT_WITH_BLOCKS, "--block")
    if len(inputs) != 1:
        raise click.UsageError("--block takes one INPUT.")
    if output is None and report_path is None and not json_out:
        raise click.UsageError("nothing to write: give -o OUTPUT (.ply or .stl), --report or "
                               "--json")
    if output is not None and not output.lower().endswith((".ply", ".stl")):
        raise click.BadParameter(f"{output!r}: --block writes binary .ply or .stl",
                                 param_hint=["-o", "--output"])


def extract_in_blocks(input, opts, *, block, scheduler, output, report_path, json_out, force):
    """Run the chunked pipeline on ``input`` with a bar over its tasks on stderr (a
    terminal, not ``--quiet``), then the summary (or the report as one JSON line)."""
    from mtiso import pipeline
    from mtiso.cli.extract import on_terminal

    options = opts.pipeline(output=output, report=report_path, build_report=json_out,
                            force=force, argv=list(sys.argv))
    progress = Progress(2, quiet=opts.quiet, verbose=opts.verbose)
    bar = None
    if not opts.quiet and on_terminal():
        from tqdm import tqdm

        # every task shown: a slab's task takes seconds, the throttle is for fast loops
        bar = tqdm(total=0, unit="task", file=sys.stderr, dynamic_ncols=True, leave=False,
                   mininterval=0)

    def on_block(done, total):
        if bar is not None:
            bar.total = total
            bar.update(done - bar.n)

    try:
        report = pipeline.run_chunked(input, options, block=block, scheduler=scheduler,
                                      on_stage=progress.show, on_block=on_block)
    except pipeline.OptionError as err:
        raise click.BadParameter(str(err), param_hint=f"'--{err.option}'") from None
    finally:
        if bar is not None:
            bar.close()
    if json_out:
        click.echo(json.dumps(report, default=pipeline.json_default))
    mesh = report["mesh"]
    progress.note(f"{output or input}: {mesh['vertices']} vertices, {mesh['faces']} triangles, "
                  f"level {report['level']:g}, scheme {report['scheme']}, aux {report['aux']}, "
                  f"space {report['space']}, volume {report['volume']:.6g} mm^3, "
                  f"area {report['area']:.6g} mm^2, {report['chunked']['slabs']} slabs")
