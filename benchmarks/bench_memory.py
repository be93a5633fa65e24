"""Peak memory and time of the ``mtiso extract`` command on big volumes (issue 11, section 4).

    python benchmarks/bench_memory.py [--sizes 512,768] [--schemes 6,48] [--period 32]

For each size, an int16 .npy volume (concentric shells, ``1000 cos(d / period)``) is
written to a temporary folder; then, as whole processes under ``/usr/bin/time -v``:

- ``mtiso extract v.npy -l 0.5 -s S -o out.ply --force -q`` (no summary),
- the same without ``-q`` (the one-line summary with the mesh's volume and area),
- the same with ``--report r.json`` (the accuracy report).

It prints each run's wall time and peak RSS against the budget
``input + 2 x mesh + 200 MB`` (mesh: float64 vertices and int64 faces, read from the
PLY header), and what the summary adds to the time of ``-q`` (target: at most 5 %).
Runs alternate and the best of ``--repeat`` is kept.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile

import numpy as np

MB = 2**20


def shells(n, period):
    """An (n, n, n) int16 field of concentric shells, built slab by slab."""
    x = np.arange(n, dtype=np.float32) - n / 2
    volume = np.empty((n, n, n), dtype=np.int16)
    for i in range(n):
        d = np.sqrt(x[i] ** 2 + x[:, None] ** 2 + x[None, :] ** 2)
        volume[i] = (1000 * np.cos(d / period)).astype(np.int16)
    return volume


def mesh_bytes(ply):
    """Bytes of the mesh in memory (float64 vertices, int64 faces), from the PLY header."""
    with open(ply, "rb") as f:
        header = f.read(512).split(b"end_header")[0].decode()
    vertices = int(re.search(r"element vertex (\d+)", header).group(1))
    faces = int(re.search(r"element face (\d+)", header).group(1))
    return 24 * vertices + 24 * faces, faces


def timed(argv):
    """(wall seconds, peak RSS bytes) of one whole process."""
    done = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}): {' '.join(argv)}\n{done.stderr[-2000:]}")
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", done.stderr)
    hours, minutes, seconds = (float(g) if g else 0.0 for g in wall.groups())
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", done.stderr).group(1))
    return 3600 * hours + 60 * minutes + seconds, rss * 1024


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="512,768")
    parser.add_argument("--schemes", default="6,48")
    parser.add_argument("--period", type=float, default=32.0)
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    mtiso = [sys.executable, "-m", "mtiso", "extract"]
    with tempfile.TemporaryDirectory() as tmp:
        timed(mtiso + ["phantom:sphere:radius=4", "-o", os.path.join(tmp, "w.ply"), "-q"])
        for n in map(int, args.sizes.split(",")):
            path = os.path.join(tmp, f"v{n}.npy")
            np.save(path, shells(n, args.period))
            input_bytes = os.path.getsize(path)
            print(f"== {n}^3 int16 shells (period {args.period:g}), input "
                  f"{input_bytes / MB:,.0f} MB")
            for scheme in args.schemes.split(","):
                out, report = os.path.join(tmp, "out.ply"), os.path.join(tmp, "r.json")
                base = mtiso + [path, "-l", "0.5", "-s", scheme, "-o", out, "--force"]
                variants = {"-q": base + ["-q"], "summary": base,
                            "report": base + ["--report", report, "-q"]}
                best = {name: (float("inf"), 0) for name in variants}
                for _ in range(args.repeat):
                    for name, argv in variants.items():
                        wall, rss = timed(argv)
                        best[name] = (min(wall, best[name][0]), max(rss, best[name][1]))
                mesh, faces = mesh_bytes(out)
                budget = input_bytes + 2 * mesh + 200 * MB
                print(f"  scheme {scheme}: {faces:,d} triangles, mesh {mesh / MB:,.0f} MB, "
                      f"budget input + 2 x mesh + 200 MB = {budget / MB:,.0f} MB")
                for name, (wall, rss) in best.items():
                    verdict = "OK" if rss <= budget else "OVER"
                    print(f"    {name:8s} {wall:7.2f} s   peak RSS {rss / MB:8,.0f} MB  {verdict}")
                added = best["summary"][0] / best["-q"][0] - 1
                print(f"    the summary adds {100 * added:+.1f} % to -q (target <= +5 %)")


if __name__ == "__main__":
    main()
