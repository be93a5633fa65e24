"""Validate the a-posteriori error estimate (mtiso.analysis.estimate) on shapes of known
truth, against the sphere calibration, and time it on a ~1M-face sphere.

Cases: sphere, ellipsoid, torus (analytic truth), a gyroid network and a sum of Gaussian
blobs (truth by Richardson from 2x and 4x finer sampling), at several sizes and random
sub-voxel positions and rotations, with real, integer (rounded) and noisy values, for
two scheme/aux pairs (mtiso.study.estimate). Prints a row per case (--verbose), then the
hit rates per family for volume and area: within 25 % of the true error, and with its
sign, over the objects at least 3 voxels thick (and over all); the same for the sphere
calibration; and where the estimate flagged itself untrustworthy.

    NUMBA_NUM_THREADS=1 python benchmarks/validate_estimate.py [--quick] [--verbose]
        [--sizes 4,6,9] [--positions 3] [--values real,int,noisy] [--timing 256]
        [--csv out.csv]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time

import numpy as np

from mtiso.study.estimate import (COLUMNS, FAMILIES, HIT, MIN_THICKNESS, SIZES, VALUES,
                                  run_cases, score, table_text)


def _row_text(r):
    return (f"{r['family']:9} {r['size']:4g} {r['position']} {r['values']:5} "
            f"{r['scheme']:>3}/{r['aux']:6} {r['thickness']:5.1f} {r['faces']:7d}  "
            f"V {100 * r['true_volume_error']:+8.4f} {100 * r['est_volume_error']:+8.4f} "
            f"{100 * r['cal_volume_error']:+8.4f}  A {100 * r['true_area_error']:+8.4f} "
            f"{100 * r['est_area_error']:+8.4f} {100 * r['cal_area_error']:+8.4f}  "
            f"{'ok' if r['trustworthy'] else 'FLAGGED'}")


def _timing(size):
    """The estimate's time on the sphere of radius ~0.45 size in a size^3 volume."""
    import mtiso
    from mtiso.analysis.estimate import estimate_errors
    from mtiso.analysis.spheres import sphere_truth

    radius = 0.45 * size
    axis = np.arange(size, dtype=np.float32) - size / 2 + 0.3
    data = radius - np.sqrt(axis[:, None, None] ** 2 + (axis[None, :, None] - 0.1) ** 2
                            + (axis[None, None, :] + 0.2) ** 2)
    surface = mtiso.extract(data, 0.0)
    estimate_errors(data[:16, :16, :16], mtiso.extract(data[:16, :16, :16] + radius - 5, 0.0))
    start = time.perf_counter()
    est = estimate_errors(data, surface)
    seconds = time.perf_counter() - start
    start = time.perf_counter()
    est_nc = estimate_errors(data, surface, components=False)
    seconds_nc = time.perf_counter() - start
    true_volume, true_area = sphere_truth(radius)
    print(f"\ntiming: {size}^3 sphere r = {radius:g}, {len(surface.faces)} faces: "
          f"{seconds:.2f} s ({seconds_nc:.2f} s without components); volume error true "
          f"{100 * (surface.volume / true_volume - 1):+.5f} %, estimated "
          f"{100 * est['volume_rel_error']:+.5f} %; area true "
          f"{100 * (surface.area / true_area - 1):+.5f} %, estimated "
          f"{100 * est['area_rel_error']:+.5f} %", "" if est_nc["trustworthy"] else "FLAGGED")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="sizes 4,6, one position, real and int values")
    parser.add_argument("--sizes", default=",".join(f"{s:g}" for s in SIZES))
    parser.add_argument("--positions", type=int, default=3)
    parser.add_argument("--values", default=",".join(VALUES))
    parser.add_argument("--families", default=",".join(FAMILIES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timing", type=int, default=0, metavar="N",
                        help="also time the estimate on an N^3 sphere (256: ~1M faces)")
    parser.add_argument("--csv", help="write the rows to this CSV file")
    parser.add_argument("--verbose", action="store_true", help="print a row per case")
    args = parser.parse_args(argv)
    sizes = [float(s) for s in args.sizes.split(",")]
    positions, values = args.positions, args.values.split(",")
    if args.quick:
        sizes, positions, values = [4.0, 6.0], 1, ["real", "int"]
    start = time.perf_counter()
    if args.verbose:
        print(f"{'family':9} {'size':>4} p {'vals':5} {'scheme':>10} {'thick':>5} {'faces':>7}"
              f"  V%  {'true':>8} {'est':>8} {'cal':>8}  A%  {'true':>8} {'est':>8} {'cal':>8}")
    rows = run_cases(families=args.families.split(","), sizes=sizes, positions=positions,
                     values=values, seed=args.seed,
                     progress=(lambda r: print(_row_text(r), flush=True)) if args.verbose
                     else None)
    print(f"\n{len(rows)} cases in {time.perf_counter() - start:.0f} s. 'within': the estimate "
          f"within {100 * HIT:g} % of the true error (relative to it); 'miss': the median of "
          f"|estimated / true - 1|; 'cal': the sphere calibration at the equivalent radius.")
    for label, thickness in ((f"objects at least {MIN_THICKNESS:g} voxels thick",
                              MIN_THICKNESS), ("all objects", None)):
        print(f"\n{label}:")
        print(table_text(rows, thickness))
    for kind in values:
        subset = [r for r in rows if r["values"] == kind]
        v = score(subset, quantity="volume", min_thickness=MIN_THICKNESS)[("all",)]
        a = score(subset, quantity="area", min_thickness=MIN_THICKNESS)[("all",)]
        print(f"{kind:6} values (>= {MIN_THICKNESS:g} voxels): volume within "
              f"{100 * v['within']:.1f} %, sign {100 * v['sign']:.1f} %; area within "
              f"{100 * a['within']:.1f} %, sign {100 * a['sign']:.1f} %")
    thick = [r for r in rows if r["thickness"] >= MIN_THICKNESS]
    thin = [r for r in rows if r["thickness"] < MIN_THICKNESS]
    print(f"\nflagged untrustworthy: {sum(not r['trustworthy'] for r in thick)} of "
          f"{len(thick)} thick cases, {sum(not r['trustworthy'] for r in thin)} of "
          f"{len(thin)} thin ones")
    trusted = [r for r in rows if r["trustworthy"]]
    if trusted:
        v = score(trusted, quantity="volume")[("all",)]
        a = score(trusted, quantity="area")[("all",)]
        print(f"cases not flagged ({len(trusted)}): volume within {100 * v['within']:.1f} %, "
              f"sign {100 * v['sign']:.1f} %; area within {100 * a['within']:.1f} %, sign "
              f"{100 * a['sign']:.1f} %")
    if args.csv:
        with open(args.csv, "w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
    if args.timing:
        _timing(args.timing)
    return 0


if __name__ == "__main__":
    sys.exit(main())
