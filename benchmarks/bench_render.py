"""Time an offscreen render of a ~1M-triangle isosurface to a 1600x800 PNG.

    python benchmarks/bench_render.py [--faces 1000000] [--repeat 3]

The mesh is an mtiso isosurface (scheme 6) of a bumpy sphere, sized to about the
asked number of triangles. Prints the best of ``--repeat`` runs for flat shading,
smooth shading and flat with edges, split into render (to pixels) and PNG writing.
"""

from __future__ import annotations

import argparse
import os
import tempfile

import numpy as np

import mtiso
from mtiso.io.render import render_image, write_png

from timing import best_of


def _sphere_surface(radius: float):
    size = int(2 * radius * 1.2) + 4
    axis = np.arange(size) - (size - 1) / 2
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij", sparse=True)
    bumps = 0.04 * radius * np.sin(x / 4.0) * np.sin(y / 5.0) * np.sin(z / 3.0)
    values = radius + bumps - np.sqrt(x ** 2 + y ** 2 + z ** 2)
    return mtiso.extract(values.astype(np.float32), 0.0, scheme="6")


def bumpy_sphere(faces: int):
    """A scheme-6 isosurface of a bumpy sphere with about ``faces`` triangles."""
    probe_radius = 20.0  # the triangle count grows as radius squared: calibrate on a small one
    probe = len(_sphere_surface(probe_radius).faces)
    return _sphere_surface(probe_radius * np.sqrt(faces / probe))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--faces", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    surface = bumpy_sphere(args.faces)
    print(f"mesh: {len(surface.faces):,} triangles, {len(surface.vertices):,} vertices; "
          f"image 1600x800; best of {args.repeat}")
    with tempfile.TemporaryDirectory() as scratch:
        path = os.path.join(scratch, "bench.png")
        for label, options in (("flat", {}), ("smooth", {"flat": False}),
                               ("flat + edges", {"edges": True})):
            render_time, pixels = best_of(args.repeat, lambda: render_image(
                [surface], size=(1600, 800), **options))
            write_time, _ = best_of(args.repeat, lambda: write_png(pixels, path, force=True))
            print(f"{label:>13}: render {render_time:6.3f} s + PNG {write_time:6.3f} s "
                  f"= {render_time + write_time:6.3f} s")


if __name__ == "__main__":
    main()
