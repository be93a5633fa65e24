"""``mtiso compare``: one input, several schemes and aux rules, reports side by side."""

from __future__ import annotations

import json
import sys
import time

import click

from mtiso.cli.options import (OPTION_NAMES, Command, ExtractionOptions, Progress, check_distinct,
                               check_suffix, extraction_options, handle_errors,
                               scheme_list_option)
from mtiso.schemes import AUX


def _shared_options_except(*excluded):
    """Decorator: the shared extraction options, without those this command redefines."""
    probe = extraction_options(lambda **kwargs: None)
    params = [p for p in probe.__click_params__ if p.name not in excluded]

    def decorate(command):
        command.__click_params__ = getattr(command, "__click_params__", []) + params
        return command

    return decorate


def _split(ctx, param, value):
    return tuple(v.strip() for v in value.split(",") if v.strip())


COLUMNS = (  # header, width, function of a report
    ("scheme", 6, lambda r: r["scheme"]),
    ("aux", 6, lambda r: r["aux"]),
    ("faces", 9, lambda r: str(r["mesh"]["faces"])),
    ("volume", 11, lambda r: f"{r['volume']:.6g}"),
    ("area", 11, lambda r: f"{r['area']:.6g}"),
    ("vol err", 9, lambda r: _pct((r["truth"] or {}).get("volume_rel_error"))),
    ("area err", 9, lambda r: _pct((r["truth"] or {}).get("area_rel_error"))),
    ("normal acc", 10, lambda r: _deg(r["normals"]["accuracy"]["mean_deg"])),
    ("smooth", 8, lambda r: _deg(r["normals"]["smoothness"]["mean_deg"])),
    ("minang p5", 9, lambda r: _deg(r["quality"]["min_angle_p5_deg"])),
    # as a reader that merges vertices at equal positions sees the mesh
    ("tight", 5, lambda r: "yes" if r["mesh"]["watertight"] else "no"),
    ("manifold", 8, lambda r: "yes" if r["mesh"]["manifold"] else "no"),
    ("degen", 6, lambda r: str(r["mesh"]["degenerate_faces"])),
    ("extract s", 9, lambda r: f"{r['timing'].get('extract', 0.0):.3f}"),
)


def _pct(x):
    return "-" if x is None else f"{100 * x:+.3f}%"


def _deg(x):
    return "-" if x is None else f"{x:.2f}°"


def format_comparison(reports):
    """One row per report: scheme, aux, faces, measures, truth errors, normals, quality."""
    lines = [" ".join(f"{h:>{w}}" for h, w, _ in COLUMNS)]
    for report in reports:
        lines.append(" ".join(f"{fn(report):>{w}}" for _, w, fn in COLUMNS))
    return "\n".join(lines)


@click.command(cls=Command)
@click.argument("input")
@click.option("--schemes", callback=scheme_list_option,
              default="6,24,48", show_default=True,
              help="Schemes to compare, comma-separated (aliases allowed).")
@click.option("--aux", callback=_split, default=",".join(AUX), show_default=True,
              help="Auxiliary-point rules to compare, comma-separated.")
@click.option("-o", "--output", "output", type=click.Path(dir_okay=False), default=None,
              help="Write all reports as one JSON file.")
@click.option("--json", "as_json", is_flag=True, help="Print the reports as JSON on stdout.")
@click.option("--render", "render_path", type=click.Path(dir_okay=False), default=None,
              help="Render the surfaces side by side into this PNG (needs the render extra).")
@click.option("-f", "--force", is_flag=True, help="Overwrite existing output files.")
@_shared_options_except("scheme", "aux")
@handle_errors
def compare(input, schemes, aux, output, as_json, render_path, force, **options):
    """Extract INPUT with several schemes and aux rules; compare their error reports.

    One row per scheme x aux: faces, volume, area, error against the truth (phantoms),
    normal accuracy and smoothness (mean angle), triangle quality, watertight and
    manifold once vertices at equal positions are merged, degenerate faces, time.

    \b
    Example:
      mtiso compare phantom:sphere:radius=3 --schemes 6,24,48 --aux linear,cubic
    """
    from mtiso.analysis.report import build_report
    from mtiso.io.export import check_output, make_folder, write_atomic
    from mtiso.pipeline import choose_level, extract_surface, load_volume

    for rule in aux:
        if rule not in AUX:
            raise click.BadParameter(f"{rule!r} is not {' or '.join(AUX)}", param_hint="--aux")
    if not aux:
        raise click.UsageError("give at least one aux rule")
    if render_path is not None:
        check_suffix(render_path, (".png",), ["--render"], "image")
    check_distinct([("-o", output), ("--render", render_path)], [input])
    for path in (output, render_path):
        if path is not None:
            check_output(path, force=force)
    opts = ExtractionOptions(**{n: options[n] for n in OPTION_NAMES if n in options})
    runs = [(s, a) for s in schemes for a in aux]
    progress = Progress(1 + len(runs) + (render_path is not None), quiet=opts.quiet,
                        verbose=opts.verbose)
    volume = load_volume(input, opts.pipeline(), progress)
    level, method = choose_level(volume, opts.level)
    reports, surfaces = [], []
    argv = ["mtiso"] + sys.argv[1:]
    for scheme, rule in runs:
        with progress.stage(f"{scheme}/{rule}", f"extract and report: scheme {scheme}, "
                                                f"aux {rule}"):
            start = time.perf_counter()
            surface = extract_surface(volume, level, scheme=scheme, aux=rule, close=opts.close,
                                          inside=opts.inside)
            timing = {"load": progress.timing["load"], "extract": time.perf_counter() - start}
            reports.append(build_report(volume, surface, level=level, level_method=method,
                                        timing=timing, argv=argv))
            surfaces.append(surface)
    for path in (output, render_path):
        if path is not None:
            make_folder(path)
    if render_path is not None:
        with progress.stage("render", f"render {render_path}"):
            _render(surfaces, [f"{s} / {a}" for s, a in runs], render_path, force)
    document = {"input": reports[0]["input"], "level": level, "level_method": method,
                "reports": reports}
    text = json.dumps(document, indent=2) + "\n"
    if output is not None:
        write_atomic(output, text.encode(), force=force)
    click.echo(text if as_json else format_comparison(reports), nl=not as_json)


def _render(surfaces, captions, path, force):
    from mtiso.errors import UnavailableError

    try:
        from mtiso.io.render import render_meshes
    except ImportError as err:
        raise UnavailableError("--render", f"rendering needs the render extra: pip install "
                                           f"'mtiso[render]' ({err})") from None
    render_meshes(surfaces, path, captions=captions, force=force)
