"""``mtiso theory``: the closed-form single-voxel errors of the paper, checked by the kernels."""

from __future__ import annotations

import json

import click

from mtiso.cli.options import Command, FiniteFloatRange, handle_errors


@click.command(cls=Command)
@click.option("--radius", type=FiniteFloatRange(min=0, min_open=True), default=0.4,
              show_default=True, help="Radius (voxels) of the scenes measured by the kernels.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@handle_errors
def theory(radius, as_json):
    """Closed-form errors of a circle / sphere inside one voxel (paper Figs. 4-7).

    For each case: the relative area (2D) or volume (3D) error from its closed-form
    expression, the error measured by running the contourer or the kernels, and the
    paper's figure.

    \b
    Example:
      mtiso theory --json
    """
    from mtiso.study.theory import format_theory, theory_table

    rows = theory_table(radius=radius)
    click.echo(json.dumps(rows, indent=2) if as_json else format_theory(rows))
