"""``mtiso render``: meshes (files, or volumes extracted on the fly) side by side in a PNG."""

from __future__ import annotations

import os

import click

from mtiso.cli.options import (Command, FiniteFloatRange, Progress, TripleType, check_distinct,
                               check_suffix, extraction_options, handle_errors, scheme_list_option)

VIEW_CHOICES = ("front", "back", "left", "right", "top", "bottom", "iso")


class SizeType(click.ParamType):
    """An image size written ``WIDTHxHEIGHT``."""

    name = "WxH"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            width, height = (int(part) for part in str(value).lower().split("x"))
        except ValueError:
            self.fail(f"{value!r} is not a size like 1600x800", param, ctx)
        if not (16 <= width <= 16384 and 16 <= height <= 16384):
            self.fail(f"{value!r}: width and height must be 16 to 16384 pixels", param, ctx)
        return width, height


class ColorType(click.ParamType):
    """A colour name or ``#rrggbb``, checked without importing VTK."""

    name = "COLOR"

    def convert(self, value, param, ctx):
        from mtiso.io.render import parse_color

        try:
            parse_color(value)
        except ValueError as err:
            self.fail(str(err), param, ctx)
        return value


@click.command(cls=Command)
@click.argument("inputs", nargs=-1, required=True, metavar="INPUT_OR_MESH...")
@click.option("-o", "--output", required=True, metavar="PNG",
              help="The PNG to write (missing folders are created).")
@click.option("--schemes", default=None, metavar="LIST", callback=scheme_list_option,
              help="Extract each volume with each of these schemes (e.g. 6,24); "
                   "overrides --scheme.")
@click.option("--view", type=click.Choice(VIEW_CHOICES), default="iso", show_default=True,
              help="Camera direction; anatomical (front = face) in RAS/LPS space.")
@click.option("--zoom", type=FiniteFloatRange(min=0, min_open=True), default=1.0,
              show_default=True, help="Magnification; 1 shows everything.")
@click.option("--focus", type=TripleType(float), default=None, metavar="X,Y,Z",
              help="World point (mm) to centre, e.g. an ear for a detail view.")
@click.option("--size", type=SizeType(), default="1600x800", show_default=True,
              help="Image size in pixels.")
@click.option("--shading", type=click.Choice(("flat", "smooth")), default="flat",
              show_default=True, help="flat shows the triangles; smooth hides them.")
@click.option("--edges", is_flag=True, help="Draw triangle edges.")
@click.option("--background", type=ColorType(), default="white", show_default=True,
              help="Background colour: a name (white, black, gray, ...) or #rrggbb.")
@click.option("-f", "--force", is_flag=True, help="Overwrite the PNG if it exists.")
@extraction_options
@handle_errors
def render(inputs, output, schemes, view, zoom, focus, size, shading, edges, background,
           force, opts):
    """Render meshes side by side into one PNG, all with the same camera.

    Each INPUT_OR_MESH is a mesh file (PLY, OBJ, STL, OFF, GLB) or a volume / phantom,
    extracted on the fly with the extraction options below. Each panel's caption names
    the file or scheme/aux and the number of faces. Views are anatomical in RAS/LPS
    (a volume's space; for mesh files, the SPACE=RAS|LPS their header states, as mtiso
    and 3D Slicer write it, else say --space ras or lps).

    \b
    Examples:
      mtiso render head.nii.gz --schemes 6,24 --view front -o head.png
      mtiso render head.nii.gz --schemes 6,24 --focus 70,-10,5 --zoom 4 --edges -o ear.png
      mtiso render a.ply b.ply --shading smooth -o ab.png
    """
    import numpy as np

    from mtiso.io.export import check_output, make_folder
    from mtiso.io.meshread import is_mesh_file, load_mesh
    from mtiso.io.render import render_meshes
    from mtiso.pipeline import choose_level, extract_surface, load_volume

    check_suffix(output, (".png",), ["-o", "--output"], "image")
    check_distinct([("-o", output)], inputs)
    check_output(output, force=force)
    schemes = schemes or [opts.scheme]
    volumes = [path for path in inputs if not is_mesh_file(path)]
    stages = len(inputs) - len(volumes) + len(volumes) * (1 + len(schemes)) + 1
    progress = Progress(stages, quiet=opts.quiet, verbose=opts.verbose)
    several_inputs = len(inputs) > 1
    meshes, captions, spaces, mesh_spaces = [], [], [], []
    for path in inputs:
        name = os.path.basename(str(path).rstrip("/")) or str(path)
        if is_mesh_file(path):
            with progress.stage("load", f"load {path}"):
                mesh, stated = load_mesh(path)
            meshes.append(mesh)
            mesh_spaces.append((mesh, stated))
            captions.append(f"{name}  {len(mesh.faces):,} faces")
            continue
        volume = load_volume(path, opts.pipeline(), progress)
        spaces.append(volume.space)
        level, method = choose_level(volume, opts.level)
        for scheme in schemes:
            with progress.stage("extract", f"extract level {level:g} ({method}), scheme "
                                           f"{scheme}, aux {opts.aux}"):
                surface = extract_surface(volume, level, scheme=scheme, aux=opts.aux,
                                          close=opts.close, inside=opts.inside)
            meshes.append(surface)
            prefix = f"{name}  " if several_inputs else ""
            captions.append(f"{prefix}{scheme}/{opts.aux}  {len(surface.faces):,} faces")
    # the anatomical space: the volumes' (after --space), else --space for mesh files,
    # else the space the first mesh file states (SPACE=RAS|LPS, as Slicer reads it)
    space = spaces[0] if spaces else {"ras": "RAS", "lps": "LPS", "voxel": "voxel",
                                      None: None}[opts.space]
    if space is None:
        space = next((stated for _, stated in mesh_spaces if stated), None)
    for mesh, stated in mesh_spaces:  # a mesh stated in the other anatomical space
        if {stated, space} == {"RAS", "LPS"}:
            mesh.apply_transform(np.diag([-1.0, -1.0, 1.0, 1.0]))
    make_folder(output)
    with progress.stage("render", f"render {len(meshes)} panel(s), {size[0]}x{size[1]}, "
                                  f"view {view}"):
        render_meshes(meshes, output, captions=captions, view=view, zoom=zoom, focus=focus,
                      size=size, flat=shading == "flat", edges=edges, background=background,
                      space=space, force=force)
    progress.note(f"wrote {output}")
