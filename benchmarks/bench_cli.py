"""End-to-end ``mtiso extract`` of a 256^3 int16 NIfTI to binary PLY, against a script
doing the same with nibabel + scikit-image + trimesh, on the same file in the same run.

Prints the split load / extract / write and the total for both (in process), their
ratios, both again as whole processes (imports and kernel cache loading included), and
the CLI's own start-up time (``mtiso --version`` and ``mtiso schemes``, which import
the package and the lazy command). Run: ``python benchmarks/bench_cli.py [--size N]``.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from timing import best_of


def make_volume(n, seed=0):
    """A CT-like int16 volume: a noisy ellipsoidal 'head' with denser blobs inside."""
    rng = np.random.default_rng(seed)
    axis = np.linspace(-1, 1, n, dtype=np.float32)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij", sparse=True)
    head = (x / 0.8) ** 2 + (y / 0.9) ** 2 + (z / 0.75) ** 2 < 1
    volume = np.where(head, 40, -1000).astype(np.float32)
    for _ in range(12):
        c = rng.uniform(-0.5, 0.5, 3)
        r = rng.uniform(0.05, 0.2)
        volume[(x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2 < r * r] = 700
    volume += rng.normal(0, 20, volume.shape).astype(np.float32)
    return volume.astype(np.int16)


def anchor(path, out, level):
    """The reference script: nibabel + scikit-image marching cubes + trimesh PLY."""
    import nibabel as nib
    import trimesh
    from skimage import measure

    split = {}
    start = time.perf_counter()
    image = nib.load(path)
    data = np.asanyarray(image.dataobj)
    split["load"] = time.perf_counter() - start
    start = time.perf_counter()
    verts, faces, _, _ = measure.marching_cubes(data, level)
    verts = verts @ image.affine[:3, :3].T + image.affine[:3, 3]
    split["extract"] = time.perf_counter() - start
    start = time.perf_counter()
    trimesh.Trimesh(verts, faces, process=False).export(out)
    split["write"] = time.perf_counter() - start
    split["total"] = sum(split.values())
    return split, len(faces)


def ours(path, out, level, scheme):
    import mtiso
    from mtiso.io.export import save

    split = {}
    start = time.perf_counter()
    volume = mtiso.load(path)
    split["load"] = time.perf_counter() - start
    start = time.perf_counter()
    surface = mtiso.extract(volume.data, level, scheme=scheme, affine=volume.affine, close=True)
    split["extract"] = time.perf_counter() - start
    start = time.perf_counter()
    save(surface, out, force=True, space="RAS")
    split["write"] = time.perf_counter() - start
    split["total"] = sum(split.values())
    return split, len(surface.faces)


ANCHOR_SCRIPT = """
import sys
import nibabel as nib, numpy as np, trimesh
from skimage import measure

image = nib.load(sys.argv[1])
verts, faces, _, _ = measure.marching_cubes(np.asanyarray(image.dataobj), float(sys.argv[3]))
verts = verts @ image.affine[:3, :3].T + image.affine[:3, 3]
trimesh.Trimesh(verts, faces, process=False).export(sys.argv[2])
"""


def run_anchor_script(path, out, level):
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", ANCHOR_SCRIPT, path, out, str(level)], check=True,
                   capture_output=True)
    return time.perf_counter() - start


def run_cli(args):
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mtiso", *args], check=True, capture_output=True)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scheme", default="6")
    args = parser.parse_args()
    import nibabel as nib

    level = -300.0
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "head.nii.gz")
        nib.save(nib.Nifti1Image(make_volume(args.size), np.diag([0.9, 0.9, 1.2, 1])), path)
        out = os.path.join(folder, "mesh.ply")
        ours(path, out, level, args.scheme)  # compile / warm the kernels and caches
        anchor(path, out, level)
        rows = []
        for name, fn in (("mtiso (library)", lambda: ours(path, out, level, args.scheme)),
                         ("nibabel+skimage+trimesh", lambda: anchor(path, out, level))):
            splits = [fn() for _ in range(args.repeats)]
            best = min(splits, key=lambda s: s[0]["total"])
            rows.append((name, best[0], best[1]))
        cli_args = ["extract", path, "-l", str(level), "-s", args.scheme, "-o", out, "--force",
                    "-q"]
        cli_total, _ = best_of(args.repeats, lambda: run_cli(cli_args))
        script_total, _ = best_of(args.repeats, lambda: run_anchor_script(path, out, level))
        startup = {cmd: statistics.median(run_cli(cmd.split()) for _ in range(5))
                   for cmd in ("--version", "schemes")}

    print(f"volume {args.size}^3 int16 NIfTI (gzip), level {level}, scheme {args.scheme}, "
          f"best of {args.repeats}, warm")
    print(f"{'':26}{'load':>9}{'extract':>9}{'write':>9}{'total':>9}{'faces':>11}")
    for name, split, faces in rows:
        print(f"{name:26}" + "".join(f"{split[k]:9.3f}" for k in ("load", "extract", "write",
                                                                   "total")) + f"{faces:11d}")
    (_, mine, _), (_, ref, _) = rows
    print(f"{'ratio mtiso/anchor':26}" + "".join(f"{mine[k] / ref[k]:9.2f}"
                                                 for k in ("load", "extract", "write", "total")))
    print(f"processes end to end: mtiso extract {cli_total:.3f} s, anchor script "
          f"{script_total:.3f} s, ratio {cli_total / script_total:.2f}")
    for cmd, seconds in startup.items():
        print(f"start-up: mtiso {cmd}: {seconds:.3f} s (target < 1.5 s)")


if __name__ == "__main__":
    main()
