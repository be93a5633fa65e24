"""Chunked extraction of zarr volumes bigger than memory (issue 17): peak memory, time and
throughput of ``mtiso extract --block`` against the in-memory ``mtiso extract`` of the same
data, in the same run, with identical output bytes.

    python benchmarks/bench_chunked.py [--size 1024] [--big 2048] [--block 64] [--dir DIR]

1. A ``size``^3 int16 zarr (chunks 64^3, zarr's default codec), a CT-like phantom (air
   -1000 HU, a body, lungs, a spine and ribs ~740 HU with partial-volume edges, noise),
   written chunk row by chunk row, never whole in memory.
2. ``mtiso extract ct.zarr -l 300 -o mem.ply -q`` (the whole volume loaded) and
   ``mtiso extract ct.zarr -l 300 --block B -o blocks.ply -q``, each a process under
   ``/usr/bin/time -v`` (peak RSS), alternating; the two files compared byte for byte.
3. A ``big``^3 uint8 zarr (a segmentation-like phantom, the same shapes, no noise),
   chunked only (the in-memory run would need the whole 8 GiB).

Prints wall time, peak RSS, voxels/s and triangles/s of each run, the time ratio
chunked / in-memory (decoding included in both), and zmesh's published figure for
comparison (about 120 M voxels/s on one thread, on its connectomics volume: a label
map, meshed without decoding). ``--big 0`` skips step 3.
"""

import argparse
import filecmp
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

ZMESH_VOXELS_PER_SECOND = 120e6  # zmesh's README, one thread


def ct_layers(n, first, stop, noise=True):
    """Layers ``first..stop-1`` of the (n, n, n) CT-like phantom, int16 HU (or, without
    ``noise``, the tissue classes 0-3 as uint8)."""
    centre = (n - 1) / 2
    y = (np.arange(n, dtype=np.float32)[:, None] - centre) / n
    x = (np.arange(n, dtype=np.float32)[None, :] - centre) / n
    width = 1.5 / n  # partial-volume ramp of 1.5 voxels

    def inside(distance):  # signed distance (negative inside) -> 0..1
        return np.clip(0.5 - distance / width, 0, 1)

    body = inside(np.sqrt((x / 0.42) ** 2 + (y / 0.30) ** 2) * 0.30 - 0.30)
    lungs = inside(np.sqrt(((np.abs(x) - 0.17) / 0.12) ** 2 + (y / 0.17) ** 2) * 0.12 - 0.12)
    ribs = inside(np.abs(np.sqrt((x / 0.36) ** 2 + ((y - 0.05) / 0.25) ** 2) - 1) * 0.25
                  - 0.012) * body
    spine_distance = np.sqrt(x ** 2 + (y - 0.18) ** 2) - 0.04
    soft = -1000 + 1040 * body - 800 * lungs * body
    rng = np.random.default_rng(n)
    tile = rng.normal(0, 12, (16, n, n)).astype(np.float32) if noise else None
    out = np.empty((stop - first, n, n), np.int16 if noise else np.uint8)
    for i in range(first, stop):
        z = (i - centre) / n
        bone = inside(spine_distance - 0.01 * np.sin(40 * z))
        if np.sin(60 * z) > 0.3:  # a rib here
            np.maximum(bone, ribs, out=bone)
        if noise:
            hu = soft + 700 * bone + tile[i % 16]
            out[i - first] = np.clip(np.round(hu), -1024, 3071)
        else:
            out[i - first] = (body > 0.5) + (lungs * body > 0.5) + 2 * (bone > 0.5)
    return out


def write_zarr(path, n, noise):
    """The phantom as a zarr array of chunks 64^3, written a row of chunks at a time."""
    import zarr

    array = zarr.create_array(path, shape=(n, n, n), chunks=(64, 64, 64),
                              dtype=np.int16 if noise else np.uint8)
    for first in range(0, n, 64):
        array[first:first + 64] = ct_layers(n, first, min(first + 64, n), noise)
    return array


def timed_run(command):
    """(wall seconds, peak RSS bytes, stderr) of ``command`` under /usr/bin/time -v."""
    start = time.perf_counter()
    done = subprocess.run(["/usr/bin/time", "-v", *command], capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}): {' '.join(command)}\n{done.stderr[-3000:]}")
    peak = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", done.stderr).group(1))
    return wall, peak * 1024, done.stderr


def faces_of(ply):
    with open(ply, "rb") as f:
        header = f.read(400).split(b"end_header")[0].decode()
    return int(re.search(r"element face (\d+)", header).group(1))


def report(name, n, wall, peak, faces):
    voxels = n ** 3
    print(f"  {name:10s} {wall:7.1f} s  peak {peak / 2**30:5.2f} GiB  "
          f"{voxels / wall / 1e6:6.1f} M voxels/s  {faces / wall / 1e6:5.2f} M triangles/s  "
          f"({voxels / wall / ZMESH_VOXELS_PER_SECOND:.2f}x zmesh's published rate)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--big", type=int, default=2048)
    parser.add_argument("--block", type=int, default=64)
    parser.add_argument("--dir", default=None, help="where the zarr arrays go (default: a "
                                                    "temporary folder, removed after)")
    args = parser.parse_args()
    folder = args.dir or tempfile.mkdtemp(prefix="mtiso-chunked-")
    mtiso = [sys.executable, "-m", "mtiso", "extract"]
    cap = 1.5 * 2**30

    ct = os.path.join(folder, f"ct{args.size}.zarr")
    if not os.path.exists(ct):
        start = time.perf_counter()
        write_zarr(ct, args.size, noise=True)
        print(f"wrote {ct} ({args.size}^3 int16) in {time.perf_counter() - start:.0f} s")
    memory_ply, blocks_ply = (os.path.join(folder, name) for name in ("mem.ply", "blocks.ply"))
    print(f"{args.size}^3 int16 CT phantom, level 300 (bone), scheme 6, close:")
    blocks = timed_run(mtiso + [ct, "-l", "300", "--block", str(args.block), "-o", blocks_ply,
                                "-q", "-f"])
    memory = timed_run(mtiso + [ct, "-l", "300", "-o", memory_ply, "-q", "-f"])
    faces = faces_of(memory_ply)
    report("in memory", args.size, memory[0], memory[1], faces)
    report(f"--block {args.block}", args.size, blocks[0], blocks[1], faces)
    same = filecmp.cmp(memory_ply, blocks_ply, shallow=False)
    print(f"  identical files: {same}; chunked / in-memory time {blocks[0] / memory[0]:.2f} "
          f"(goal <= 1.3); chunked peak {'under' if blocks[1] < cap else 'OVER'} 1.5 GiB")
    for path in (memory_ply, blocks_ply):
        os.remove(path)

    if args.big:
        labels = os.path.join(folder, f"seg{args.big}.zarr")
        if not os.path.exists(labels):
            start = time.perf_counter()
            write_zarr(labels, args.big, noise=False)
            print(f"wrote {labels} ({args.big}^3 uint8) in {time.perf_counter() - start:.0f} s")
        big_ply = os.path.join(folder, "big.ply")
        print(f"{args.big}^3 uint8 phantom ({args.big ** 3 / 2**30:.0f} GiB), level 0.5 (body), "
              f"scheme 6, close, chunked only:")
        big = timed_run(mtiso + [labels, "-l", "0.5", "--block", str(args.block), "-o", big_ply,
                                 "-q", "-f"])
        report(f"--block {args.block}", args.big, big[0], big[1], faces_of(big_ply))
        print(f"  peak {'under' if big[1] < cap else 'OVER'} 1.5 GiB")
        os.remove(big_ply)


if __name__ == "__main__":
    main()
