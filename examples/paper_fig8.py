"""Reproduce the layout of the paper's Figs. 8 and 9: scheme 6 against scheme 24 on a head.

Top row: the whole head; bottom row: a zoomed detail of the right ear (the paper's
Fig. 9), both rows with one camera shared by their two panels.

    python examples/paper_fig8.py                    # a built-in head-like phantom
    python examples/paper_fig8.py head.nii.gz --level 60 -o fig8.png
    python examples/paper_fig8.py --size 1000x800 --colors 256 -o docs/fig8-phantom.png

A NIfTI head is read in RAS space (x right, y anterior, z superior); the ear is found
as the right-most point of the surface. Needs ``pip install 'mtiso[render]'``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

import mtiso
from mtiso.cli import exitcodes
from mtiso.errors import MtisoError, OutputError
from mtiso.io.render import render_image, write_png

SCHEMES = ("6", "24")
PHANTOM_SPACING = 2.0  # mm: coarse, like a clinical MRI, so the schemes differ visibly


def _ellipsoid(points, centre, radii):
    """Approximate signed distance (mm, negative inside) to an axis-aligned ellipsoid."""
    scaled = np.linalg.norm((points - centre) / radii, axis=-1)
    return (scaled - 1.0) * min(radii)


def _smooth_union(a, b, blend):
    """Polynomial smooth minimum: joins two shapes with a fillet of about ``blend`` mm."""
    h = np.clip(0.5 + 0.5 * (b - a) / blend, 0.0, 1.0)
    return b + (a - b) * h - blend * h * (1.0 - h)


def _smooth_cut(a, b, blend):
    """``a`` with ``b`` carved out, with a fillet of about ``blend`` mm."""
    return -_smooth_union(-a, b, blend)


def head_phantom(size=100, spacing=PHANTOM_SPACING) -> mtiso.Volume:
    """A bumpy head-like blob in RAS millimetres: skull, face, nose, lips, eye sockets,
    ears and neck, with an MRI-like blurred edge (values 0 outside to 100 inside, the
    surface at 50).

    Returns
    -------
    Volume
        ``data`` of shape (size, size, size) float32, RAS affine centred on the origin.
    """
    axis = (np.arange(size) - (size - 1) / 2) * spacing
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    distance = _ellipsoid(points, (0, -5, 15), (68, 86, 78))  # cranium
    distance = _smooth_union(distance, _ellipsoid(points, (0, 28, -35), (52, 52, 48)), 12)
    distance = _smooth_union(distance, _ellipsoid(points, (0, 0, -75), (38, 38, 40)), 10)
    distance = _smooth_union(distance, _ellipsoid(points, (0, 84, -12), (9, 16, 22)), 6)
    for lip_z, lip_y in ((-52, 74), (-62, 71)):
        distance = _smooth_union(distance,
                                 _ellipsoid(points, (0, lip_y, lip_z), (20, 8, 5)), 3)
    for side in (-1, 1):
        distance = _smooth_cut(distance, _ellipsoid(points, (side * 28, 76, 2), (13, 9, 9)), 4)
        ear = _ellipsoid(points, (side * 70, -8, -8), (9, 17, 27))
        ear = _smooth_cut(ear, _ellipsoid(points, (side * 78, -5, -12), (5, 9, 12)), 2)
        distance = _smooth_union(distance, ear, 3)
    x, y, z = np.moveaxis(points, -1, 0)
    distance += 1.2 * np.sin(x / 9.0) * np.sin(y / 11.0) * np.sin(z / 7.0)  # skin bumps
    data = (100.0 / (1.0 + np.exp(distance / 1.5))).astype(np.float32)  # partial volume
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = axis[0]
    return mtiso.Volume(data, affine, space="RAS", source="head phantom", format="phantom",
                        truth=mtiso.GroundTruth(level=50.0))


def _level(volume, given):
    if given is not None:
        return given
    if volume.truth is not None:
        return float(volume.truth.level)
    from mtiso.analysis.levels import otsu_threshold

    return otsu_threshold(volume.data, source=volume.source)


def _size(text):
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size like 1200x1000") from None
    return width, height


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("head", nargs="?", help="a NIfTI head volume (default: a phantom)")
    parser.add_argument("--level", type=float, help="iso-level (default: Otsu's threshold)")
    parser.add_argument("-o", "--output", default="paper_fig8.png")
    parser.add_argument("--size", type=_size, default="1200x1000",
                        help="whole picture, WxH pixels")
    parser.add_argument("--zoom", type=float, default=2.5, help="magnification of the detail")
    parser.add_argument("--colors", type=int, help="palette PNG of this many colours "
                                                   "(smaller file, e.g. 256 for docs/)")
    parser.add_argument("--force", action="store_true", help="overwrite the output")
    args = parser.parse_args(argv)
    width, height = args.size
    try:
        if os.path.exists(args.output) and not args.force:  # before the work, not after
            raise OutputError(args.output, "exists (use --force to overwrite)")
        volume = mtiso.load(args.head) if args.head else head_phantom()
        if volume.space == "LPS":  # a DICOM-ordered volume: work in RAS like the paper
            from mtiso.volume import to_space

            volume = to_space(volume, "ras")
        level = _level(volume, args.level)
        print(f"{volume.source}: shape {volume.shape}, level {level:g}", file=sys.stderr)
        surfaces = [mtiso.extract(volume.data, level, scheme=scheme, affine=volume.affine,
                                  close=True) for scheme in SCHEMES]
        captions = [f"scheme {s.scheme}  {len(s.faces):,} triangles" for s in surfaces]
        ear = surfaces[0].vertices[np.argmax(surfaces[0].vertices[:, 0])]  # right-most
        common = {"captions": captions, "space": "RAS", "size": (width, height // 2),
                  "source": args.output}
        whole = render_image(surfaces, view="iso", **common)
        detail = render_image(surfaces, view="right", focus=ear, zoom=args.zoom, **common)
        write_png(np.vstack([whole, detail]), args.output, force=args.force,
                  colors=args.colors)
    except MtisoError as err:
        print(f"Error: {err}", file=sys.stderr)
        return exitcodes.code_for(err)
    except ValueError as err:  # a bad option value (zoom, size)
        print(f"Error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
