"""mtiso.extract against scikit-image and VTK on the same volumes, same run.

    python benchmarks/bench_core.py [--size 256] [--repeat 3] [--skip-memory]

Prints warm times (best of --repeat), ratios to the anchors and triangle counts for
a float32 sphere distance field and a smooth random field; then the peak RSS of a
512^3 int16 extraction (in a fresh process) against the memory budget, and the cold
(empty numba cache) and warm start of a first extract() call.
"""

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap

import numpy as np

from timing import best_of


def sphere(n):
    x = np.arange(n, dtype=np.float32) - (n - 1) / 2 + 0.3
    d = np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + x[None, None, :] ** 2)
    return (0.4 * n - d).astype(np.float32), 0.0


def smooth_random(n, seed=0):
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    v = gaussian_filter(rng.standard_normal((n, n, n), dtype=np.float32), 4.0)
    return v, float(np.median(v))


def skimage_mc(v, level):
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(v, level, method="lewiner")
    return len(faces)


def vtk_flying_edges(v, level):
    import vtk
    from vtk.util import numpy_support

    image = vtk.vtkImageData()
    image.SetDimensions(*v.shape[::-1])
    image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(v.ravel(), deep=False))
    fe = vtk.vtkFlyingEdges3D()
    fe.SetInputData(image)
    fe.SetValue(0, level)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    return fe.GetOutput().GetNumberOfCells()


def pymcubes(v, level):
    import mcubes

    _, faces = mcubes.marching_cubes(v, level)
    return len(faces)


def compare(name, v, level, repeat):
    import mtiso

    print(f"\n== {name}: {v.shape} {v.dtype}, level {level:.4g}")
    anchors = {}
    for label, fn in (("skimage lewiner", skimage_mc), ("vtkFlyingEdges3D", vtk_flying_edges),
                      ("PyMCubes", pymcubes)):
        try:
            anchors[label] = best_of(repeat, lambda: fn(v, level))
        except ImportError:
            print(f"  {label:22s} not installed")
    for label, (t, n) in anchors.items():
        print(f"  {label:22s} {t * 1e3:8.1f} ms  {n:>10,d} triangles")
    for scheme, aux in (("6", "linear"), ("5e", "linear"), ("12", "linear"), ("24", "linear"),
                        ("48", "linear"), ("6", "cubic"), ("48", "cubic")):
        mtiso.extract(v[::16, ::16, ::16], level, scheme=scheme, aux=aux)  # JIT warm-up
        t, s = best_of(repeat, lambda: mtiso.extract(v, level, scheme=scheme, aux=aux))
        ratios = "  ".join(f"{t / at:5.2f}x {label.split()[0]}" for label, (at, _) in anchors.items())
        print(f"  mtiso {scheme:>3s} {aux:6s}      {t * 1e3:8.1f} ms  {len(s.faces):>10,d} triangles"
              f"   time ratio: {ratios}")


MEMORY_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, mtiso

    def peak_rss():  # VmHWM: unlike ru_maxrss it does not inherit the parent's peak
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024

    n = int(sys.argv[1])
    x = np.arange(n, dtype=np.float32) - n / 2
    v = np.empty((n, n, n), dtype=np.int16)
    for i in range(n):  # built slab by slab so that building it costs no extra memory
        d = np.sqrt(x[i] ** 2 + x[:, None] ** 2 + x[None, :] ** 2)
        v[i] = (1000 * np.cos(d / 9.0)).astype(np.int16)
    mtiso.extract(v[:8, :8, :8], 0.5)
    base = peak_rss()
    s = mtiso.extract(v, 0.5, scheme=sys.argv[2])
    peak = peak_rss()
    mesh = s.vertices.nbytes + s.faces.nbytes
    print(v.nbytes, mesh, base, peak, len(s.faces))
""")


def memory(n, scheme):
    out = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, str(n), scheme], check=True,
                         capture_output=True, text=True).stdout.split()
    volume, mesh, base, peak, faces = map(int, out)
    budget = volume + 2 * mesh + 200 * 2**20
    print(f"  scheme {scheme:>3s}: {faces:,d} triangles; peak RSS {peak / 2**20:,.0f} MB "
          f"(before extract {base / 2**20:,.0f} MB); budget input + 2 x mesh + 200 MB = "
          f"{budget / 2**20:,.0f} MB -> {'OK' if peak < budget else 'OVER'}")


START_SCRIPT = textwrap.dedent("""
    import time
    t = time.perf_counter()
    import numpy as np, mtiso
    v = np.random.default_rng(0).random((32, 32, 32)).astype(np.float32)
    mtiso.extract(v, 0.5)
    print(time.perf_counter() - t)
""")


def start_times():
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold (empty numba cache)", "warm (cached kernels)"):
            out = subprocess.run([sys.executable, "-c", START_SCRIPT], env=env, check=True,
                                 capture_output=True, text=True).stdout
            print(f"  {label:26s} import + first extract: {float(out):6.2f} s")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--memory-size", type=int, default=512)
    parser.add_argument("--skip-memory", action="store_true")
    args = parser.parse_args()
    import numba

    print(f"threads: {numba.get_num_threads()}")
    compare("sphere distance field", *sphere(args.size), args.repeat)
    compare("smooth random field", *smooth_random(args.size), args.repeat)
    if not args.skip_memory:
        print(f"\n== memory: {args.memory_size}^3 int16")
        for scheme in ("6", "48"):
            memory(args.memory_size, scheme)
    print("\n== start-up")
    start_times()


if __name__ == "__main__":
    main()
