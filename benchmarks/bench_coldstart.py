"""Cold start of the command line: numba compilation on a first run, as whole processes.

    python benchmarks/bench_coldstart.py [--repeat 1]

In a temporary NUMBA_CACHE_DIR and MTISO_CACHE_DIR (so nothing is cached), times
README's quick start cold, then the same command on new input dtypes (int16 and uint8
.npy volumes of the same sphere), each cold and then warm, then the quick start warm,
and prints issue 10's targets: quick start cold <= 10 s, a new dtype adds <= 4 s to
its warm run; and the report's share of each cold run (its ``timing.report``, which
holds any compilation of the report's numba code). Volumes that small run the kernels
interpreted on a cold cache, so it then times a first volume too big for that (a 64^3
float32 sphere: the compile), a new dtype after it (int16), and the quick start once
more, now with the compiled kernels in the cache. ``--repeat`` repeats
everything in fresh caches and keeps the best.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

QUICK_START = ["extract", "phantom:sphere:radius=10", "-o", "sphere.ply", "--report",
               "report.json"]


def sphere(dtype, n=22, radius=10.0):
    """The quick start's sphere as a volume of ``dtype``: 100 inside, 0 outside, graded."""
    x = np.arange(n) - (n - 1) / 2
    d = np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + x[None, None, :] ** 2)
    return np.clip(50 + 10 * (radius - d), 0, 100).astype(dtype)


def timed(args, folder, env):
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mtiso", *args, "--force", "-q"], cwd=folder, env=env,
                   check=True)
    return time.perf_counter() - start


def report_seconds(args, folder):
    """The report's own time in the run of ``args`` (the last argument is its file)."""
    with open(os.path.join(folder, args[-1])) as handle:
        return json.load(handle)["timing"]["report"]


def one_round():
    with tempfile.TemporaryDirectory() as folder:
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(folder, "numba"),
                   MTISO_CACHE_DIR=os.path.join(folder, "mtiso"))
        times = {"quick start, cold": timed(QUICK_START, folder, env),
                 "  of which the report": report_seconds(QUICK_START, folder)}
        for dtype in ("int16", "uint8"):
            np.save(os.path.join(folder, f"{dtype}.npy"), sphere(dtype))
            args = ["extract", f"{dtype}.npy", "-l", "49.5", "-o", f"{dtype}.ply", "--report",
                    f"{dtype}.json"]
            times[f"{dtype} .npy, cold"] = timed(args, folder, env)
            times[f"  of which the {dtype} report"] = report_seconds(args, folder)
            times[f"{dtype} .npy, warm"] = timed(args, folder, env)
        times["quick start, warm"] = timed(QUICK_START, folder, env)
        for dtype in ("float32", "int16"):
            np.save(os.path.join(folder, f"big_{dtype}.npy"), sphere(dtype, n=64, radius=28))
            args = ["extract", f"big_{dtype}.npy", "-l", "49.5", "-o", f"big_{dtype}.ply"]
            times[f"64^3 {dtype}, cold"] = timed(args, folder, env)
            times[f"64^3 {dtype}, warm"] = timed(args, folder, env)
        times["quick start, compiled"] = timed(QUICK_START, folder, env)
    return times


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    best = {}
    for _ in range(args.repeat):
        for name, seconds in one_round().items():
            best[name] = min(best.get(name, seconds), seconds)
    for name, seconds in best.items():
        print(f"{name:29s} {seconds:6.2f} s")
    cold = best["quick start, cold"]
    print(f"target: quick start cold <= 10 s: {cold:.2f} s, {'met' if cold <= 10 else 'NOT met'}")
    for name in ("int16 .npy", "uint8 .npy", "64^3 int16"):
        added = best[f"{name}, cold"] - best[f"{name}, warm"]
        print(f"target: a new dtype ({name}) adds <= 4 s: {added:+.2f} s, "
              f"{'met' if added <= 4 else 'NOT met'}")
    print(f"not a target: the first volume that compiles adds "
          f"{best['64^3 float32, cold'] - best['64^3 float32, warm']:.1f} s")


if __name__ == "__main__":
    main()
