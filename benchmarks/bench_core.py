"""mtiso.extract against scikit-image and VTK on the same volumes, same run.

    python benchmarks/bench_core.py [--size 256] [--repeat 3] [--cases sphere,...]
                                    [--skip-memory] [--skip-start]
    python benchmarks/bench_core.py --cases refine --skip-memory --skip-start

Prints warm times (best of --repeat), ratios to the anchors and triangle counts for
a float32 sphere distance field, a smooth random field and a folded, brain-like
phantom the size of a 1 mm MRI brain template (float32; quantized to uint8 at an
integer level, where lattice and auxiliary values tie with the level along the
surface; and as a 0/1 mask at 0.5, where face and body centres tie everywhere on
it); then the peak RSS of a 512^3 int16 extraction (in a fresh process) against the
memory budget, and the cold (empty numba cache) and warm start of a first extract()
call. ``--cases`` picks some of the volumes (e.g. ``--cases sphere,folded``);
``refine`` times ``extract(refine=True)`` against ``extract`` on the sphere and the
smooth random field (aux cubic, schemes 6, 24 and 48), alternating the two.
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


def folded_brain(shape=(197, 233, 189), seed=0):
    """A gyrified blob the size of a 1 mm brain template: (float32 intensities 0..255, level).

    An ellipsoid (radii 68 x 84 x 62 voxels) whose radius is modulated by a few low-order
    waves on the sphere (lobes), cut by sulci: grooves 8 voxels deep along the zero set
    of a random wave field of angular order 16 (a network of curves, like a cortex's
    sulci). The signed depth goes through a sigmoid 2 voxels wide, as the blurred
    boundary of an averaged template; level 80.3 is near the boundary and no value
    equals it. About 900k triangles with scheme 6; deterministic for a given seed.
    """
    rng = np.random.default_rng(seed)
    radii = np.array([68.0, 84.0, 62.0])
    mean_radius = np.float32(np.cbrt(radii.prod()))
    axes = [(np.arange(n, dtype=np.float32) - (n - 1) / 2) / np.float32(r)
            for n, r in zip(shape, radii)]
    r = np.sqrt(axes[0][:, None, None] ** 2 + axes[1][None, :, None] ** 2
                + axes[2][None, None, :] ** 2)
    depth = (1 - r) * mean_radius  # about the distance inside the ellipsoid, in voxels
    near = np.nonzero(np.abs(depth) < 24)  # elsewhere the sigmoid is flat: skip the waves
    direction = [axes[a][near[a]] / r[near] for a in range(3)]

    def waves(count, order, amplitude):  # sum of plane waves on the unit sphere
        k = rng.standard_normal((count, 3))
        k *= order / np.linalg.norm(k, axis=1, keepdims=True)
        phases = rng.uniform(0, 2 * np.pi, count)
        total = np.zeros(direction[0].shape, dtype=np.float32)
        for (k0, k1, k2), phase in zip(k.astype(np.float32), phases.astype(np.float32)):
            total += np.cos(k0 * direction[0] + k1 * direction[1] + k2 * direction[2] + phase)
        return total * np.float32(amplitude / np.sqrt(count / 2))

    d = depth[near] + waves(8, 3.0, 0.05 * mean_radius)
    folds = waves(24, 16.0, 1.0)
    sulcus_depth = 8.0
    floor = np.clip((d + sulcus_depth + 6) / 6, 0, 1)  # the sulci end inside, smoothly
    d -= sulcus_depth * np.exp(-(folds / 0.25) ** 2) * floor
    depth[near] = d
    return (255.0 / (1.0 + np.exp(-depth / 2.0))).astype(np.float32), 80.3


def quantized(v, level):
    """``v`` rounded to uint8, at the integer level nearest ``level`` (ties along the surface)."""
    return np.rint(v).astype(np.uint8), float(round(level))


def binary_mask(v, level):
    """The 0/1 uint8 mask ``v >= level``, at level 0.5."""
    return (v >= level).astype(np.uint8), 0.5


def zero_area_faces(surface):
    """Triangles of ``surface`` whose area is exactly 0 (coinciding crossings)."""
    a, b, c = (surface.vertices[surface.faces[:, r]] for r in range(3))
    return int(np.count_nonzero(~np.cross(b - a, c - a).any(axis=1)))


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


ALL_SCHEMES = (("6", "linear"), ("5e", "linear"), ("12", "linear"), ("24", "linear"),
               ("48", "linear"), ("6", "cubic"), ("48", "cubic"))
TIE_SCHEMES = (("6", "linear"), ("24", "linear"), ("48", "linear"))


def compare(name, v, level, repeat, schemes=ALL_SCHEMES, count_degenerate=False):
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
    for scheme, aux in schemes:
        mtiso.extract(v[::16, ::16, ::16], level, scheme=scheme, aux=aux)  # JIT warm-up
        t, s = best_of(repeat, lambda: mtiso.extract(v, level, scheme=scheme, aux=aux))
        ratios = "  ".join(f"{t / at:5.2f}x {label.split()[0]}" for label, (at, _) in anchors.items())
        zero = f"  ({zero_area_faces(s):,d} zero-area)" if count_degenerate else ""
        print(f"  mtiso {scheme:>3s} {aux:6s}      {t * 1e3:8.1f} ms  {len(s.faces):>10,d} triangles"
              f"   time ratio: {ratios}{zero}")


def refine_cost(name, v, level, repeat, schemes=("6", "24", "48")):
    """The time ``refine=True`` adds to ``extract``: both timed in turn, best of
    ``repeat`` each, and the ratio of the added time to the extraction's."""
    import mtiso

    print(f"\n== refine, {name}: {v.shape} {v.dtype}, level {level:.4g}")
    for scheme in schemes:
        small = v[::16, ::16, ::16]
        mtiso.extract(small, level, scheme=scheme, aux="cubic", refine=True)  # JIT warm-up
        plain, refined = [], []
        for _ in range(repeat):
            plain.append(best_of(1, lambda: mtiso.extract(v, level, scheme=scheme,
                                                          aux="cubic"))[0])
            t, s = best_of(1, lambda: mtiso.extract(v, level, scheme=scheme, aux="cubic",
                                                    refine=True))
            refined.append(t)
        t_plain, t_refined = min(plain), min(refined)
        print(f"  mtiso {scheme:>3s} cubic  extract {t_plain * 1e3:8.1f} ms  refine=True "
              f"{t_refined * 1e3:8.1f} ms  {len(s.vertices):>10,d} vertices  refining adds "
              f"{(t_refined - t_plain) / t_plain:5.2f}x")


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


CASES = ("sphere", "random", "folded", "folded-uint8", "folded-mask", "refine")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--memory-size", type=int, default=512)
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument("--skip-start", action="store_true")
    parser.add_argument("--cases", default=",".join(CASES),
                        help=f"comma-separated volumes among {', '.join(CASES)} (default: all)")
    args = parser.parse_args()
    cases = args.cases.split(",")
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown case {', '.join(unknown)}; choose among {', '.join(CASES)}")
    import numba

    print(f"threads: {numba.get_num_threads()}; load average {os.getloadavg()[0]:.2f}")
    if "sphere" in cases:
        compare("sphere distance field", *sphere(args.size), args.repeat)
    if "random" in cases:
        compare("smooth random field", *smooth_random(args.size), args.repeat)
    if "refine" in cases:
        refine_cost("sphere distance field", *sphere(args.size), args.repeat)
        refine_cost("smooth random field", *smooth_random(args.size), args.repeat)
    if {"folded", "folded-uint8", "folded-mask"} & set(cases):
        brain, level = folded_brain()
        if "folded" in cases:
            compare("folded brain-like phantom", brain, level, args.repeat)
        if "folded-uint8" in cases:
            compare("folded phantom, uint8 (ties)", *quantized(brain, level), args.repeat,
                    TIE_SCHEMES, count_degenerate=True)
        if "folded-mask" in cases:
            compare("folded phantom, 0/1 mask", *binary_mask(*quantized(brain, level)),
                    args.repeat, TIE_SCHEMES, count_degenerate=True)
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")
    if not args.skip_memory:
        print(f"\n== memory: {args.memory_size}^3 int16")
        for scheme in ("6", "48"):
            memory(args.memory_size, scheme)
    if not args.skip_start:
        print("\n== start-up")
        start_times()


if __name__ == "__main__":
    main()
