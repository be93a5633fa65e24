"""Label maps: mtiso.extract_labels against zmesh and a scikit-image loop, same run (issue 14).

    python benchmarks/bench_labels.py [--size 256] [--labels 100] [--repeat 3] [--rounds 2]
                                      [--seed 0] [--skip-loop] [--loop-budget 300]

A synthetic atlas (an int16 ``--size``^3 map of ``--labels`` warped Voronoi cells inside a
warped ball, 0 outside) is written once to a temporary .npy; each method then runs in a
fresh process (``--one METHOD --atlas FILE``) so that its peak RSS is its own:

- mtiso: ``mtiso.extract_labels(atlas, scheme="6", close=True)``, all labels in one pass;
- zmesh: ``Mesher((1, 1, 1)).mesh(atlas, close=True)`` then ``get(label)`` of every label;
- loop: per label, ``skimage.measure.marching_cubes`` of the zero-padded 0/1 mask at 0.5
  (the labels come from ``np.unique``, not timed). If the first label projects the loop
  beyond ``--loop-budget`` seconds, evenly spaced labels are timed and the time and
  triangles scaled to all labels (said in the output).

Each method is warmed up on the atlas subsampled 8 times (numba compiles there), then
the best wall time of ``--repeat`` is kept, and the least CPU time (user + system, all
threads: mtiso runs on numba's threads, zmesh and the loop on one). mtiso and zmesh are
measured in ``--rounds`` alternating processes (the best of all kept), so that both see
the same load on a shared machine. It prints times, triangles, ratios and the peak RSS
after the warm-up (VmHWM, reset then; the highest of the rounds) against the budget
input + mtiso's meshes (float64 vertices, int64 faces) + 200 MB, and whether each goal
of issue 14 is met. ``--size 128 --labels 30`` is the quick run.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

MB = 2**20
METHODS = {"mtiso": "mtiso scheme 6", "zmesh": "zmesh", "loop": "skimage loop"}


def atlas(n, count, seed):
    """An (n, n, n) int16 map: ``count`` Voronoi cells (labels 1..count) inside a ball of
    radius 0.45 n, 0 outside, both in coordinates warped by smooth waves of wavelength
    n / 2 and amplitude up to 0.06 n, so that no boundary is planar."""
    rng = np.random.default_rng(seed)
    radius = np.float32(0.45 * n)
    seeds = rng.uniform(-1, 1, (20 * count, 3))
    seeds = (seeds[np.linalg.norm(seeds, axis=1) < 0.9][:count] * radius).astype(np.float32)
    wave_vectors = rng.standard_normal((3, 3, 3))  # component, wave, axis
    wave_vectors *= 4 * np.pi / n / np.linalg.norm(wave_vectors, axis=2, keepdims=True)
    wave_vectors = wave_vectors.astype(np.float32)
    phases = rng.uniform(0, 2 * np.pi, (3, 3)).astype(np.float32)
    amplitude = np.float32(0.02 * n)
    axis = np.arange(n, dtype=np.float32) - (n - 1) / 2
    plane = np.stack(np.meshgrid(axis, axis, indexing="ij")).reshape(2, -1)
    # |w - s|^2 - |w|^2 = (w, 1) . (-2 s, |s|^2): the nearest seed by one product
    scores = np.vstack([-2 * seeds.T, (seeds**2).sum(axis=1)])
    labels = np.empty((n, n, n), dtype=np.int16)
    for i in range(n):  # a plane at a time, its scores in cache-sized chunks
        points = np.vstack([np.full(n * n, axis[i]), plane])
        warped = points.copy()
        for c in range(3):
            for k, phase in zip(wave_vectors[c], phases[c]):
                warped[c] += amplitude * np.cos(k @ points + phase)
        homogeneous = np.column_stack([warped.T, np.ones(n * n, dtype=np.float32)])
        nearest = np.concatenate([np.argmin(homogeneous[j:j + 1024] @ scores, axis=1)
                                  for j in range(0, n * n, 1024)]) + 1
        nearest[(warped**2).sum(axis=0) >= radius**2] = 0
        labels[i] = nearest.reshape(n, n)
    return labels


def peak_rss():
    """VmHWM of this process, in bytes."""
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmHWM:"))


def reset_peak_rss():
    """Reset VmHWM to the current RSS (Linux: clear_refs 5); return it."""
    with open("/proc/self/clear_refs", "w") as refs:
        refs.write("5")
    return peak_rss()


def best_of(repeat, run):
    """(shortest wall time, least CPU time of this process, the last result) of ``repeat``
    calls of ``run()``."""
    walls, cpus, result = [], [], None
    for _ in range(repeat):
        cpu, start = time.process_time(), time.perf_counter()
        result = run()
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    return min(walls), min(cpus), result


def mesh_stats(meshes):
    """(triangles, bytes of vertices and faces) of (vertices, faces) pairs."""
    meshes = list(meshes)
    return (sum(len(f) for _, f in meshes), sum(v.nbytes + f.nbytes for v, f in meshes))


def mtiso_labels(labels):
    import mtiso

    surfaces = mtiso.extract_labels(labels, scheme="6", close=True)
    return mesh_stats((s.vertices, s.faces) for s in surfaces.values())


def zmesh_labels(labels):
    import zmesh

    mesher = zmesh.Mesher((1, 1, 1))
    mesher.mesh(labels, close=True)
    meshes = [mesher.get(label, normals=False) for label in mesher.ids()]
    return mesh_stats((m.vertices, m.faces) for m in meshes)


def skimage_loop(labels, chosen):
    from skimage.measure import marching_cubes

    meshes = []
    for label in chosen:
        mask = np.pad((labels == label).astype(np.uint8), 1)
        vertices, faces, _, _ = marching_cubes(mask, 0.5)
        meshes.append((vertices, faces))
    return mesh_stats(meshes)


def run_one(method, path, repeat, loop_budget):
    """Time one method on the atlas at ``path`` in this process; print its result as JSON."""
    labels = np.load(path)
    present = np.unique(labels)
    present = present[present != 0]
    if method == "loop":
        skimage_loop(labels[::8, ::8, ::8], present[:2])  # warm-up
        base = reset_peak_rss()  # peak RSS from here on
        start = time.perf_counter()
        skimage_loop(labels, present[:1])
        projected = (time.perf_counter() - start) * len(present)
        chosen = present
        if projected > loop_budget:
            count = max(2, min(len(present), int(loop_budget / projected * len(present))))
            chosen = present[np.linspace(0, len(present) - 1, count).astype(int)]
            repeat = 1
        t, cpu, (triangles, mesh) = best_of(repeat, lambda: skimage_loop(labels, chosen))
        scale = len(present) / len(chosen)
        t, cpu, triangles, mesh = t * scale, cpu * scale, round(triangles * scale), round(
            mesh * scale)
    else:
        run = mtiso_labels if method == "mtiso" else zmesh_labels
        run(labels[::8, ::8, ::8])  # warm-up (numba compiles here)
        base = reset_peak_rss()
        chosen = present
        t, cpu, (triangles, mesh) = best_of(repeat, lambda: run(labels))
    print(json.dumps({"time": t, "cpu": cpu, "triangles": triangles, "mesh": mesh, "base": base,
                      "peak": peak_rss(), "timed": len(chosen), "labels": len(present)}))


def measure(method, path, args):
    out = subprocess.run([sys.executable, __file__, "--one", method, "--atlas", path,
                          "--repeat", str(args.repeat), "--loop-budget", str(args.loop_budget)],
                         check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.splitlines()[-1])


def best_result(results):
    """One method's results of several rounds as one: the best times, the highest peak."""
    best = dict(min(results, key=lambda r: r["time"]))
    best["cpu"] = min(r["cpu"] for r in results)
    best["peak"] = max(r["peak"] for r in results)
    return best


def verdict(ok):
    return "MET" if ok else "NOT MET"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--labels", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2,
                        help="alternating processes of mtiso and zmesh (the loop: one)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-loop", action="store_true")
    parser.add_argument("--loop-budget", type=float, default=300.0,
                        help="seconds the loop may take before it is timed on a subset")
    parser.add_argument("--one", choices=METHODS, help=argparse.SUPPRESS)
    parser.add_argument("--atlas", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        return run_one(args.one, args.atlas, args.repeat, args.loop_budget)
    import numba

    print(f"threads: mtiso {numba.get_num_threads()} (numba), zmesh and loop 1; "
          f"load average {os.getloadavg()[0]:.2f}")
    start = time.perf_counter()
    labels = atlas(args.size, args.labels, args.seed)
    present = np.unique(labels)
    print(f"atlas {labels.shape} {labels.dtype}: {np.count_nonzero(present)} labels, "
          f"{np.count_nonzero(labels) / labels.size:.0%} of voxels labelled "
          f"(built in {time.perf_counter() - start:.1f} s); best of {args.repeat} "
          f"x {args.rounds} rounds")
    methods = [m for m in METHODS if not (args.skip_loop and m == "loop")]
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "atlas.npy")
        np.save(path, labels)
        rounds = {m: [] for m in methods}
        for round_number in range(args.rounds):
            for m in methods:
                if m != "loop" or round_number == 0:
                    rounds[m].append(measure(m, path, args))
    results = {m: best_result(r) for m, r in rounds.items()}
    budget = labels.nbytes + results["mtiso"]["mesh"] + 200 * MB
    for m, r in results.items():
        note = (f"  (extrapolated from {r['timed']} of {r['labels']} labels)"
                if r["timed"] < r["labels"] else "")
        print(f"  {METHODS[m]:15s} {r['time']:8.2f} s (CPU {r['cpu']:6.2f} s)  "
              f"{r['triangles']:>11,d} triangles  "
              f"peak RSS {r['peak'] / MB:6,.0f} MB ({r['base'] / MB:,.0f} before){note}")
    mtiso_time = results["mtiso"]["time"]
    ratios = {m: mtiso_time / results[m]["time"] for m in methods if m != "mtiso"}
    cpu_ratios = {m: results["mtiso"]["cpu"] / results[m]["cpu"] for m in ratios}
    print("  time ratio mtiso/" + "  mtiso/".join(f"{m}: {x:.3f}" for m, x in ratios.items()))
    print("  CPU ratio  mtiso/" + "  mtiso/".join(f"{m}: {x:.3f}"
                                                  for m, x in cpu_ratios.items()))
    peak = results["mtiso"]["peak"]
    print(f"  budget input {labels.nbytes / MB:,.0f} MB + mtiso meshes "
          f"{results['mtiso']['mesh'] / MB:,.0f} MB + 200 MB = {budget / MB:,.0f} MB")
    goals = [("mtiso/zmesh < 1", f"{ratios['zmesh']:.3f}", ratios["zmesh"] < 1)]
    if "loop" in ratios:
        goals.append(("mtiso/loop <= 0.1", f"{ratios['loop']:.3f}", ratios["loop"] <= 0.1))
    goals.append(("peak RSS <= budget", f"{peak / MB:,.0f} MB", peak <= budget))
    for i, (goal, value, ok) in enumerate(goals):
        print(f"{'goals:' if i == 0 else '':6s} {goal:20s} {value:>9s}  {verdict(ok)}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
