"""``mtiso schemes``: the tetrahedronization schemes."""

from __future__ import annotations

import json

import click

from mtiso.schemes import SCHEMES


@click.command(epilog="\b\nExample:\n  mtiso schemes\n  mtiso extract brain.nii -s 24 --aux cubic -o brain.ply",
               context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--json", "json_out", is_flag=True, help="Print the table as JSON.")
def schemes(json_out):
    """List the schemes with their tet counts and the points they use."""
    rows = [{"name": s.name, "tets": int(s.tets), "points": s.points,
             "aliases": list(s.aliases)} for s in SCHEMES.values()]
    if json_out:
        click.echo(json.dumps(rows, indent=2))
        return
    click.echo(f"{'scheme':<8}{'tets':>5}  {'points used':<48}aliases")
    for row in rows:
        click.echo(f"{row['name']:<8}{row['tets']:>5}  {row['points']:<48}"
                   f"{', '.join(row['aliases'])}")
