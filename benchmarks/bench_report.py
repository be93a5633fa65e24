"""What the error report costs next to a plain extraction, on the same 256^3 volume.

Prints, in one run: plain extract; extract + report with a cold calibration cache (first
use of a scheme/aux on a machine); extract + report with the cache warm (every later
report); the report alone; and, as anchors, trimesh computing just the watertightness,
Euler number and components of the same mesh, and scikit-image's marching cubes.

    python benchmarks/bench_report.py [--size 256] [--scheme 6] [--aux linear] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from timing import best_of


def blobs(size):
    """Three overlapping smooth blobs (a distance-like field, level 0), float32."""
    axis = np.linspace(-1.0, 1.0, size, dtype=np.float32)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij", sparse=True)
    field = np.full((size, size, size), -1.0, dtype=np.float32)
    for (cx, cy, cz), r in (((-0.2, 0.1, 0.0), 0.55), ((0.35, -0.2, 0.1), 0.4),
                            ((0.1, 0.4, -0.35), 0.3)):
        field = np.maximum(field, r - np.sqrt((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2))
    return field * (size / 2)  # in voxels


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--scheme", default="6")
    parser.add_argument("--aux", default="linear")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    os.environ["MTISO_CACHE_DIR"] = tempfile.mkdtemp(prefix="mtiso-bench-cache-")

    import mtiso
    from mtiso.analysis import build_report, calibration

    data = blobs(args.size)
    volume = mtiso.Volume(data=data, source=f"blobs {args.size}^3")

    def extract():
        return mtiso.extract(data, 0.0, scheme=args.scheme, aux=args.aux)

    # compile the kernels and the report's numba code on a small copy of the scene (the
    # corner of the big one is empty, which would leave the per-face code cold)
    small_data = blobs(32)
    small = mtiso.extract(small_data, 0.0, scheme=args.scheme, aux=args.aux)
    build_report(mtiso.Volume(data=small_data), small, level=0.0, level_method="given")
    calibration._memory.clear()
    for path in calibration.cache_dir().glob("*.json"):
        path.unlink()

    plain, surface = best_of(args.repeat, extract)
    start = time.perf_counter()
    surface = extract()
    build_report(volume, surface, level=0.0, level_method="given")
    cold = time.perf_counter() - start
    report_only, report = best_of(args.repeat, lambda: build_report(
        volume, surface, level=0.0, level_method="given"))
    warm, _ = best_of(args.repeat, lambda: build_report(volume, extract(), level=0.0,
                                                        level_method="given"))

    print(f"volume {args.size}^3 float32, scheme {args.scheme}, aux {args.aux}: "
          f"{report['mesh']['faces']} faces, {report['mesh']['components']} components")
    print(f"plain extract                 {plain:8.3f} s   1.00x")
    print(f"extract + report, cold cache  {cold:8.3f} s   {cold / plain:.2f}x  "
          f"(computes the sphere calibration once)")
    print(f"extract + report, warm cache  {warm:8.3f} s   {warm / plain:.2f}x  "
          f"(report adds {100 * (warm / plain - 1):+.1f} %)")
    print(f"report alone                  {report_only:8.3f} s   {report_only / plain:.2f}x")

    try:
        import trimesh  # noqa: F401
    except ImportError:
        pass
    else:
        def trimesh_topology():
            mesh = surface.to_trimesh()
            return mesh.is_watertight, mesh.euler_number, len(mesh.split(only_watertight=False))

        t_tri, _ = best_of(1, trimesh_topology)
        print(f"anchor: trimesh watertight + euler + components only  {t_tri:8.3f} s   "
              f"report/trimesh {report_only / t_tri:.2f}x")
    try:
        from skimage import measure
    except ImportError:
        pass
    else:
        t_mc, _ = best_of(args.repeat, lambda: measure.marching_cubes(data, 0.0))
        print(f"anchor: scikit-image marching_cubes                   {t_mc:8.3f} s   "
              f"extract/skimage {plain / t_mc:.2f}x")


if __name__ == "__main__":
    main()
