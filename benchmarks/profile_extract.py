"""Where mtiso.extract spends its time: the count pass, the emit pass and the rest.

    python benchmarks/profile_extract.py [--cases sphere,folded] [--schemes 6,24,48]
                                         [--threads 1] [--repeat 7] [--close]

Wraps the kernels ``count_layers`` and ``emit_layers`` (and, with ``--close``, the
padding copy) with timers, so it works whatever their arguments are. Each call is
timed in CPU time of its thread (``time.thread_time``) and the calls of one
extraction are summed, so the figures hold on a shared, loaded machine; the rest of
``extract`` (validation, prefix sums, output allocation, Python) is its CPU time
minus those (1 thread only; with several, the whole is wall time and the parts
are CPU time summed over the threads).
Beside them, vtkFlyingEdges3D and skimage's marching_cubes (both single-threaded)
on the same volume, in the same rounds. Prints the best of ``--repeat`` rounds,
and nanoseconds per triangle. cProfile cannot see inside the numba kernels.
"""

import argparse
import functools
import importlib
import os
import sys
import time

import bench_core


def timed(module, name, totals):
    """Replace ``module.name`` by a wrapper adding each call's thread CPU time to ``totals[name]``."""
    function = getattr(module, name)

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        start = time.thread_time()
        try:
            return function(*args, **kwargs)
        finally:
            totals[name] = totals.get(name, 0.0) + time.thread_time() - start

    setattr(module, name, wrapper)


def volumes(cases, size):
    made = {}
    if "sphere" in cases:
        made["sphere"] = bench_core.sphere(size)
    if {"folded", "folded-uint8", "folded-mask"} & set(cases):
        brain, level = bench_core.folded_brain()
        made["folded"] = brain, level
        made["folded-uint8"] = bench_core.quantized(brain, level)
        made["folded-mask"] = bench_core.binary_mask(*made["folded-uint8"])
    return {name: made[name] for name in cases}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="sphere,folded",
                        help="among sphere, folded, folded-uint8, folded-mask")
    parser.add_argument("--schemes", default="6,24,48")
    parser.add_argument("--aux", default="linear")
    parser.add_argument("--size", type=int, default=256, help="of the sphere")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--close", action="store_true", help="extract with close=True")
    args = parser.parse_args()
    cases = args.cases.split(",")
    unknown = sorted(set(cases) - {"sphere", "folded", "folded-uint8", "folded-mask"})
    if unknown:
        parser.error(f"unknown case {', '.join(unknown)}")
    import numba

    import mtiso
    from mtiso.kernels import march

    numba.set_num_threads(args.threads)
    # with several threads the caller waits for the kernels: the whole is wall time then
    clock = time.thread_time if args.threads == 1 else time.perf_counter
    extract_module = importlib.import_module("mtiso.extract")
    totals = {}
    timed(march, "count_layers", totals)
    timed(march, "emit_layers", totals)
    timed(extract_module, "pad_with_background", totals)
    print(f"threads: {args.threads}; load average {os.getloadavg()[0]:.2f}; "
          f"{'CPU' if args.threads == 1 else 'wall'} ms, best of {args.repeat} (each part's best "
          f"on its own)")
    for name, (v, level) in volumes(cases, args.size).items():
        runs = {"vtkFlyingEdges3D": lambda: bench_core.vtk_flying_edges(v, level),
                "skimage lewiner": lambda: bench_core.skimage_mc(v, level)}
        for label in list(runs):  # their imports are not their time
            runs[label]()
        for scheme in args.schemes.split(","):
            mtiso.extract(v[::16, ::16, ::16], level, scheme=scheme, aux=args.aux)  # JIT warm-up
            runs[scheme] = functools.partial(
                lambda s: len(mtiso.extract(v, level, scheme=s, aux=args.aux, close=args.close)
                              .faces), scheme)
        best, faces = {}, {}
        for _ in range(args.repeat):
            for label, run in runs.items():
                totals.clear()
                start = clock()
                faces[label] = run()
                parts = dict(totals, all=clock() - start)
                for part, t in parts.items():
                    best[label, part] = min(best.get((label, part), float("inf")), t)
        print(f"\n== {name}: {v.shape} {v.dtype}, level {level:.4g}")
        for label in runs:
            if label in ("vtkFlyingEdges3D", "skimage lewiner"):
                print(f"  {label:18s} {best[label, 'all'] * 1e3:7.1f} ms  {faces[label]:>10,d} "
                      f"triangles")
                continue
            count, emit = best[label, "count_layers"], best[label, "emit_layers"]
            pad = best.get((label, "pad_with_background"), 0.0)
            rest = best[label, "all"] - count - emit - pad if args.threads == 1 else float("nan")
            ratios = (f"{best[label, 'all'] / best['vtkFlyingEdges3D', 'all']:5.2f}x vtk  "
                      f"{best[label, 'all'] / best['skimage lewiner', 'all']:5.2f}x skimage")
            per_face = 1e9 / max(faces[label], 1)
            print(f"  mtiso {label:>3s} {args.aux:6s} {best[label, 'all'] * 1e3:8.1f} ms  "
                  f"{faces[label]:>10,d} triangles  {ratios} | count {count * 1e3:6.1f}  emit "
                  f"{emit * 1e3:6.1f}  pad {pad * 1e3:5.1f}  rest {rest * 1e3:5.1f} ms | "
                  f"ns/triangle: count {count * per_face:5.1f} emit {emit * per_face:5.1f}")
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    sys.exit(main())
