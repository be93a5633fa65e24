"""``mtiso study sphere``: the paper's sphere experiments (Charts 1 and 2)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import click

from mtiso.cli.options import Command, FiniteFloatRange, handle_errors, scheme_list_option
from mtiso.errors import UnavailableError
from mtiso.schemes import AUX, SCHEMES
from mtiso.study.charts import FORMATS, QUANTITIES, chart_images, pyplot
from mtiso.study.sphere import (CENTERS, VALUE_TYPES, csv_text, parse_radii, run_sphere_study,
                                scene_count)

CSV_NAME = "sphere_study.csv"


def output_names(formats):
    """The files a study writes: the CSV, then each chart in each format."""
    return (CSV_NAME,) + tuple(f"{quantity}_error.{kind}" for quantity in QUANTITIES
                               for kind in formats)


def _split(ctx, param, value):
    return tuple(v.strip() for v in value.split(",") if v.strip())


def _formats(ctx, param, value):
    formats = _split(ctx, param, value.lower())
    for kind in formats:
        if kind not in FORMATS:
            raise click.BadParameter(f"{kind!r} is not a chart format; use "
                                     f"{', '.join(FORMATS)}")
    if not formats:
        raise click.BadParameter(f"give at least one of {', '.join(FORMATS)}")
    return tuple(dict.fromkeys(formats))


def _radii(ctx, param, value):
    try:
        return parse_radii(value)
    except ValueError as err:
        raise click.BadParameter(str(err)) from None


@click.group()
def study():
    """Reproducible experiments of the paper."""


@study.command(cls=Command)
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), metavar="DIR",
              default=Path("study"), show_default=True,
              help="Output folder (created if missing).")
@click.option("--radii", callback=_radii, default="0.1:20:0.1", show_default=True,
              help="Sphere radii in voxels, a:b:step (inclusive).")
@click.option("--values", callback=_split, default=",".join(VALUE_TYPES), show_default=True,
              help="Value types: real (float32 r - d) and/or int (int16 round(s * (r - d))).")
@click.option("--int-scale", type=FiniteFloatRange(min=0, min_open=True), default=1.0,
              show_default=True, help="Scale s of the integer values.")
@click.option("--center", type=click.Choice(CENTERS), default=CENTERS[0],
              show_default=True, help="Sphere centre: on an even lattice point (the paper), "
                                      "a cell centre, or random sub-voxel offsets.")
@click.option("--samples", type=click.IntRange(min=1), default=8, show_default=True,
              help="With --center random: offsets per radius (mean and spread).")
@click.option("--seed", type=int, default=0, show_default=True,
              help="With --center random: random seed.")
@click.option("--schemes", callback=scheme_list_option,
              default=",".join(SCHEMES), show_default=True,
              help="Schemes, comma-separated (aliases allowed).")
@click.option("--aux", callback=_split, default=",".join(AUX), show_default=True,
              help="Auxiliary-point rules, comma-separated.")
@click.option("--with-mc", is_flag=True,
              help="Add scikit-image marching cubes as a reference (needs scikit-image).")
@click.option("--format", "formats", callback=_formats, default="png", show_default=True,
              help=f"Chart formats, comma-separated: {', '.join(FORMATS)} (e.g. png,svg).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=os.cpu_count() or 1,
              show_default="the number of CPUs", help="Worker processes.")
@click.option("-f", "--force", is_flag=True, help="Overwrite existing outputs in DIR.")
@click.option("-q", "--quiet", is_flag=True, help="No progress or summary on stderr.")
@handle_errors
def sphere(out_dir, radii, values, int_scale, center, samples, seed, schemes, aux, with_mc,
           formats, jobs, force, quiet):
    """Relative volume and area error of spheres, r = 0.1 .. 20 voxels.

    Writes DIR/sphere_study.csv, DIR/volume_error.png and DIR/area_error.png (and
    the charts in each --format). DIR is made only when they are written.

    \b
    Example:
      mtiso study sphere --out-dir study --center random --samples 8
    """
    for value_type in values:
        if value_type not in VALUE_TYPES:
            raise click.BadParameter(f"{value_type!r} is not {' or '.join(VALUE_TYPES)}",
                                     param_hint="--values")
    for rule in aux:
        if rule not in AUX:
            raise click.BadParameter(f"{rule!r} is not {' or '.join(AUX)}", param_hint="--aux")
    if with_mc:
        _require_skimage()
    _require_matplotlib()
    names = output_names(formats)
    _check_outputs(out_dir, names, force)

    start = time.perf_counter()
    total = scene_count(radii, values, center, samples)
    with click.progressbar(length=total, label="sphere study", file=sys.stderr,
                           hidden=quiet) as bar:
        rows = run_sphere_study(radii=radii, values=values, int_scale=int_scale, center=center,
                                samples=samples, seed=seed, schemes=schemes, aux=aux,
                                with_mc=with_mc, jobs=jobs, on_scene=bar.update)
    elapsed = time.perf_counter() - start
    paths = _write_outputs(rows, out_dir, names, formats, force)
    if not quiet:
        click.echo(f"{len(rows)} extractions of {total} scenes in {elapsed:.2f} s", err=True)
        for path in paths:
            click.echo(f"wrote {path}", err=True)


def _require_matplotlib():
    pyplot()


def _require_skimage():
    try:
        import skimage  # noqa: F401
    except ImportError:
        raise UnavailableError("--with-mc", "scikit-image is not installed; install it with "
                                            "pip install 'mtiso[bench]'") from None


def _check_outputs(out_dir, names, force):
    # imported here: `mtiso --help` imports every command module
    from mtiso.io.export import check_output

    for name in names:
        check_output(out_dir / name, force=force)


def _write_outputs(rows, out_dir, names, formats, force):
    """Stage the CSV and the charts beside their targets (the folder made now, so that a
    study that fails leaves none), then put them all in place."""
    from mtiso.io.export import make_folder, stage

    contents = {CSV_NAME: csv_text(rows).encode(), **chart_images(rows, formats)}
    make_folder(out_dir / CSV_NAME)
    staged = []
    try:
        for name in names:
            staged.append(stage(out_dir / name, contents[name], force=force))
        for write in staged:
            write.commit()
    finally:
        for write in staged:
            write.discard()
    return [out_dir / n for n in names]
