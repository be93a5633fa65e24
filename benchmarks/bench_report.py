"""What the error report costs next to a plain extraction, on the same 256^3 volume.

Prints, in one run:

* library level, per scheme: ``mtiso.extract`` alone, ``build_report`` alone on its
  surface, and their ratio (the report's share of an extract + report); for the first
  scheme also extract + report with an empty calibration cache (the first report in a
  process reads the shipped calibration) and with the cache warm (every later report);
* user level: the command ``mtiso extract IN -o out.ply`` against the same with
  ``--report r.json``, on the volume saved as float32 ``.npy`` and as int16 ``.nii.gz``,
  in this process (the command's own time, warm) and as whole processes (start-up,
  imports and kernel cache loading included);
* as anchors, trimesh computing just the watertightness, Euler number and components
  of the same mesh, and scikit-image's marching cubes.

The issue's target, "the report adds at most 25 % to the time of a plain extract", is
checked on the command as users run it (whole processes) and printed at the end.

    python benchmarks/bench_report.py [--size 256] [--schemes 6,24,48] [--aux linear]
                                      [--repeat 5] [--no-cli]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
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


def interleaved(repeat, runs):
    """Best wall time of each of ``runs`` (name -> callable), the calls interleaved so
    that a slow spell of the machine hits all of them alike."""
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):
        for name, run in runs.items():
            seconds, _ = best_of(1, run)
            best[name] = min(best[name], seconds)
    return best


def library_level(args, schemes):
    import mtiso
    from mtiso.analysis import calibration
    from mtiso.analysis.report import build_report

    data = blobs(args.size)
    volume = mtiso.Volume(data=data, source=f"blobs {args.size}^3")
    # compile the kernels and the report's numba code on a small copy of the scene (the
    # corner of the big one is empty, which would leave the per-face code cold)
    small_data = blobs(32)
    for scheme in schemes:
        small = mtiso.extract(small_data, 0.0, scheme=scheme, aux=args.aux)
        build_report(mtiso.Volume(data=small_data), small, level=0.0, level_method="given")
    calibration._memory.clear()
    for path in calibration.cache_dir().glob("*.json"):
        path.unlink()

    print(f"library level: volume {args.size}^3 float32, aux {args.aux}, best of "
          f"{args.repeat}, {_threads()}")
    for n, scheme in enumerate(schemes):
        def extract(scheme=scheme):
            return mtiso.extract(data, 0.0, scheme=scheme, aux=args.aux)

        surface = extract()
        if n == 0:
            start = time.perf_counter()
            build_report(volume, extract(), level=0.0, level_method="given")
            cold = time.perf_counter() - start
        best = interleaved(args.repeat, {
            "extract": extract,
            "report": lambda: build_report(volume, surface, level=0.0, level_method="given"),
            "both": lambda: build_report(volume, extract(), level=0.0, level_method="given"),
        })
        report = build_report(volume, surface, level=0.0, level_method="given")
        plain, alone, both = best["extract"], best["report"], best["both"]
        print(f"  scheme {scheme:>3}: {report['mesh']['faces']:8d} faces, "
              f"{report['mesh']['components']} components")
        print(f"    plain extract                 {plain:8.3f} s   1.00x")
        if n == 0:
            print(f"    extract + report, cold cache  {cold:8.3f} s   {cold / plain:.2f}x  "
                  f"(reads the shipped sphere calibration)")
        print(f"    extract + report, warm cache  {both:8.3f} s   {both / plain:.2f}x  "
              f"(report adds {100 * (both / plain - 1):+.1f} %)")
        print(f"    report alone                  {alone:8.3f} s   {alone / plain:.2f}x  "
              f"(report / extract {100 * alone / plain:.0f} %)")
        if n == 0:
            anchors(args, data, surface, plain, alone)


def anchors(args, data, surface, plain, report_only):
    try:
        import trimesh  # noqa: F401
    except ImportError:
        pass
    else:
        def trimesh_topology():
            mesh = surface.to_trimesh()
            return mesh.is_watertight, mesh.euler_number, len(mesh.split(only_watertight=False))

        t_tri, _ = best_of(1, trimesh_topology)
        print(f"    anchor: trimesh watertight + euler + components only  {t_tri:8.3f} s   "
              f"report/trimesh {report_only / t_tri:.2f}x")
    try:
        from skimage import measure
    except ImportError:
        pass
    else:
        t_mc, _ = best_of(args.repeat, lambda: measure.marching_cubes(data, 0.0))
        print(f"    anchor: scikit-image marching_cubes                   {t_mc:8.3f} s   "
              f"extract/skimage {plain / t_mc:.2f}x")


def user_level(args, scheme):
    """``mtiso extract IN -o out.ply`` with and without ``--report``, in and out of process."""
    import nibabel as nib

    from mtiso.cli.main import cli

    data = blobs(args.size)
    with tempfile.TemporaryDirectory() as folder:
        inputs = {"npy float32": os.path.join(folder, "blobs.npy"),
                  "nii.gz int16": os.path.join(folder, "blobs.nii.gz")}
        np.save(inputs["npy float32"], data)
        nib.save(nib.Nifti1Image(np.rint(8 * data).astype(np.int16), np.eye(4)),
                 inputs["nii.gz int16"])
        out, report = os.path.join(folder, "out.ply"), os.path.join(folder, "r.json")

        def command(path, with_report):
            argv = ["extract", path, "-l", "0", "-s", scheme, "--aux", args.aux, "-o", out,
                    "--force", "-q"] + (["--report", report] if with_report else [])
            return argv

        def in_process(argv):
            return lambda: cli.main(args=argv, prog_name="mtiso", standalone_mode=False)

        def process(argv):
            return lambda: subprocess.run([sys.executable, "-m", "mtiso", *argv], check=True,
                                          capture_output=True)

        verdicts = []
        print(f"user level: mtiso extract IN -o out.ply [--report r.json], {args.size}^3, "
              f"scheme {scheme}, aux {args.aux}, level 0, best of {args.repeat}, warm")
        for name, path in inputs.items():
            plain, reported = command(path, False), command(path, True)
            for argv in (plain, reported):  # warm: kernels, calibration cache, page cache
                in_process(argv)()
            best = interleaved(args.repeat, {"plain": in_process(plain),
                                             "report": in_process(reported)})
            print(f"  {name:13} in process   plain {best['plain']:7.3f} s   --report "
                  f"{best['report']:7.3f} s   {best['report'] / best['plain']:.2f}x "
                  f"(report adds {100 * (best['report'] / best['plain'] - 1):+.1f} %)")
            with open(report) as handle:  # the last run's stages, as the report has them
                stages = json.load(handle)["timing"]
            print(f"  {'':13} stages of the last run: " + ", ".join(
                f"{stage} {seconds:.3f}" for stage, seconds in stages.items()))
            if args.processes:
                best = interleaved(args.repeat, {"plain": process(plain),
                                                 "report": process(reported)})
                added = 100 * (best["report"] / best["plain"] - 1)
                print(f"  {name:13} processes    plain {best['plain']:7.3f} s   --report "
                      f"{best['report']:7.3f} s   {best['report'] / best['plain']:.2f}x "
                      f"(report adds {added:+.1f} %)")
                verdicts.append(f"{name} {added:+.1f} % ({'met' if added <= 25 else 'NOT met'})")
    if verdicts:
        print("target, the report adds at most 25 % to the command (whole processes): "
              + ", ".join(verdicts))


def _threads():
    import numba

    return f"{numba.get_num_threads()} numba threads"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--schemes", default="6,24,48")
    parser.add_argument("--aux", default="linear")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--no-cli", dest="cli", action="store_false",
                        help="Skip the user-level (command line) timings.")
    parser.add_argument("--no-processes", dest="processes", action="store_false",
                        help="User level in this process only.")
    args = parser.parse_args()
    os.environ["MTISO_CACHE_DIR"] = tempfile.mkdtemp(prefix="mtiso-bench-cache-")
    schemes = [s.strip() for s in args.schemes.split(",") if s.strip()]
    library_level(args, schemes)
    if args.cli:
        user_level(args, schemes[0])


if __name__ == "__main__":
    main()
