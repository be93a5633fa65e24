"""``mtiso study sphere``: the paper's sphere experiments (Charts 1 and 2); ``mtiso study
estimate``: the validation of the a-posteriori error estimate on shapes of known truth."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import click

from mtiso.cli.options import Command, FiniteFloatRange, handle_errors, scheme_list_option
from mtiso.errors import UnavailableError
from mtiso.schemes import AUX, SCHEMES
from mtiso.study import estimate as estimate_study
from mtiso.study.charts import FORMATS, QUANTITIES, chart_images, pyplot
from mtiso.study.sphere import (CENTERS, VALUE_TYPES, csv_text, gains_text, parse_radii,
                                refinement_gains, run_sphere_study, scene_count)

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
@click.option("--refine", is_flag=True,
              help="Add every surface refined (extract --refine) and print how much closer "
                   "it is than the unrefined one and than marching cubes (with --with-mc).")
@click.option("--format", "formats", callback=_formats, default="png", show_default=True,
              help=f"Chart formats, comma-separated: {', '.join(FORMATS)} (e.g. png,svg).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=os.cpu_count() or 1,
              show_default="the number of CPUs", help="Worker processes.")
@click.option("-f", "--force", is_flag=True, help="Overwrite existing outputs in DIR.")
@click.option("-q", "--quiet", is_flag=True, help="No progress or summary on stderr.")
@handle_errors
def sphere(out_dir, radii, values, int_scale, center, samples, seed, schemes, aux, with_mc,
           refine, formats, jobs, force, quiet):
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
                                with_mc=with_mc, refine=refine, jobs=jobs,
                                on_scene=bar.update)
    elapsed = time.perf_counter() - start
    contents = {CSV_NAME: csv_text(rows).encode(), **chart_images(rows, formats)}
    paths = _write_outputs(contents, out_dir, names, force)
    if refine:
        click.echo("refined surfaces: gain over the scenes, smallest / median (|error| of "
                   "the other / |error| refined)\n" + gains_text(refinement_gains(rows)))
    if not quiet:
        click.echo(f"{len(rows)} extractions of {total} scenes in {elapsed:.2f} s", err=True)
        for path in paths:
            click.echo(f"wrote {path}", err=True)


@study.command(cls=Command)
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), metavar="DIR",
              default=Path("study"), show_default=True,
              help="Output folder (created if missing).")
@click.option("--families", callback=_split, default=",".join(estimate_study.FAMILIES),
              show_default=True, help="Shapes: analytic sphere, ellipsoid, torus; folded "
                                      "gyroid and blobs (truth from finer samplings).")
@click.option("--sizes", callback=_split,
              default=",".join(f"{s:g}" for s in estimate_study.SIZES), show_default=True,
              help="Object scales in voxels (a sphere's radius), comma-separated.")
@click.option("--positions", type=click.IntRange(min=1), default=3, show_default=True,
              help="Random sub-voxel positions (and rotations) per shape and size.")
@click.option("--values", callback=_split, default=",".join(estimate_study.VALUES),
              show_default=True, help="Value types: real (float32), int (rounded, int16), "
                                      "noisy (real with Gaussian noise).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--format", "formats", callback=_formats, default="png", show_default=True,
              help=f"Chart formats, comma-separated: {', '.join(FORMATS)}.")
@click.option("-f", "--force", is_flag=True, help="Overwrite existing outputs in DIR.")
@click.option("-q", "--quiet", is_flag=True, help="No progress or summary on stderr.")
@handle_errors
def estimate(out_dir, families, sizes, positions, values, seed, formats, force, quiet):
    """How close the report's a-posteriori error estimate is to the truth.

    Meshes shapes of known volume and area at several sizes and sub-voxel positions
    (schemes 6 linear and 24 cubic), estimates each mesh's errors from its samples
    alone, and prints the hit rates per shape (estimate within 25 % of the true error,
    right sign) beside those of the sphere calibration. Writes
    DIR/estimate_validation.csv and DIR/estimate_validation.png (estimated against true
    error, one point per case). The defaults (270 cases) take about 2 minutes.

    \b
    Example:
      mtiso study estimate --out-dir study --families sphere,gyroid --sizes 6
    """
    for family in families:
        if family not in estimate_study.FAMILIES:
            raise click.BadParameter(f"{family!r} is not one of "
                                     f"{', '.join(estimate_study.FAMILIES)}",
                                     param_hint="--families")
    for kind in values:
        if kind not in estimate_study.VALUES:
            raise click.BadParameter(f"{kind!r} is not one of "
                                     f"{', '.join(estimate_study.VALUES)}", param_hint="--values")
    scales = []
    for size in sizes:
        try:
            scales.append(float(size))
        except ValueError:
            scales.append(float("nan"))
        if not 2.0 <= scales[-1] <= 40.0:
            raise click.BadParameter(f"{size!r} is not a size from 2 to 40 voxels",
                                     param_hint="--sizes")
    _require_matplotlib()
    names = (estimate_study.CSV_NAME,) + tuple(f"{estimate_study.CHART_STEM}.{kind}"
                                               for kind in formats)
    _check_outputs(out_dir, names, force)
    total = len(families) * len(scales) * positions * len(values) * 2
    start = time.perf_counter()
    with click.progressbar(length=total, label="estimate study", file=sys.stderr,
                           hidden=quiet) as bar:
        rows = estimate_study.run_cases(families=families, sizes=scales, positions=positions,
                                        values=values, seed=seed,
                                        progress=lambda row: bar.update(1))
    elapsed = time.perf_counter() - start
    contents = {estimate_study.CSV_NAME: estimate_study.csv_text(rows).encode(),
                **estimate_study.chart_images(rows, formats)}
    paths = _write_outputs(contents, out_dir, names, force)
    click.echo("\n\n".join(
        f"{label}:\n{estimate_study.table_text(rows, thickness)}" for label, thickness in (
            (f"objects at least {estimate_study.MIN_THICKNESS:g} voxels thick",
             estimate_study.MIN_THICKNESS), ("all objects", None))))
    if not quiet:
        click.echo(f"{len(rows)} cases in {elapsed:.2f} s", err=True)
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


def _write_outputs(contents, out_dir, names, force):
    """Stage ``contents`` (name -> bytes: the CSV and the charts) beside their targets (the
    folder made now, so that a study that fails leaves none), then put them all in place."""
    from mtiso.io.export import make_folder, stage

    make_folder(out_dir / names[0])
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
