"""Slab reads of volumes on storage (:mod:`mtiso.io.sources`) against the libraries' own.

A CT-like 256^3 int16 volume (``bench_cli.make_volume``) is written as a zarr v3 store
(chunks 64^3, zarr's default compressor), a ``.nii.gz`` and a ``.nii``; one pass of
16-layer slabs along axis 0 is timed through ``Source.read`` and, for zarr, through
``array[a:b]``; for NIfTI, through nibabel's proxy (``dataobj[a:b]``), and its
whole-volume read for scale. gzip is not seekable:
without nibabel's optional ``indexed_gzip`` every slab decompresses the file from its
start (run once with indexed_gzip importable to compare; it is not a dependency).
Run: ``python benchmarks/bench_sources.py [--size N] [--slab L]``.
"""

import argparse
import os
import tempfile

import numpy as np

from bench_cli import make_volume
from timing import best_of


def slab_pass(read, n, slab):
    """Read layers 0..n-1 in slabs of ``slab``: the checksum, so that nothing is skipped."""
    return sum(int(read(first, min(first + slab, n))[0, 0, 0]) for first in range(0, n, slab))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--slab", type=int, default=16)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    import nibabel as nib
    import zarr

    from mtiso.io.sources import open_source

    try:
        import indexed_gzip  # noqa: F401  (nibabel uses it for .gz when importable)
        gzip_note = "with indexed_gzip"
    except ImportError:
        gzip_note = "without indexed_gzip"
    n, slab = args.size, args.slab
    volume = make_volume(n)
    slabs = -(-n // slab)
    with tempfile.TemporaryDirectory() as folder:
        store = os.path.join(folder, "ct.zarr")
        array = zarr.create_array(store, shape=volume.shape, chunks=(64, 64, 64),
                                  dtype=volume.dtype, zarr_format=3)
        array[:] = volume
        array = zarr.open_array(store, mode="r")
        source = open_source(store)
        print(f"{n}^3 int16, {slab}-layer slabs ({slabs} per pass), best of {args.repeat}")
        print(f"zarr v3 chunks 64^3 {array.compressors[0]}:")
        for name, read in (("Source.read", source.read),
                           ("zarr arr[a:b]", lambda a, b: array[a:b])):
            seconds, _ = best_of(args.repeat, lambda: slab_pass(read, n, slab))
            print(f"  {name:<16} {seconds * 1e3 / slabs:8.2f} ms per slab, "
                  f"{seconds:6.2f} s per pass")
        seconds, _ = best_of(args.repeat, lambda: array[:])
        print(f"  {'zarr arr[:]':<16} {seconds:6.2f} s whole volume")
        for suffix in (".nii", ".nii.gz"):
            path = os.path.join(folder, "ct" + suffix)
            nib.save(nib.Nifti1Image(volume, np.eye(4)), path)
            source = open_source(path)
            note = f" ({gzip_note})" if suffix == ".nii.gz" else ""
            print(f"NIfTI {suffix}{note}, {os.path.getsize(path) / 1e6:.1f} MB:")
            seconds, _ = best_of(args.repeat, lambda: source.read(0, slab))
            print(f"  {'first slab':<16} {seconds * 1e3:8.2f} ms")
            seconds, _ = best_of(args.repeat, lambda: source.read(n - slab, n))
            print(f"  {'last slab':<16} {seconds * 1e3:8.2f} ms")
            seconds, _ = best_of(1, lambda: slab_pass(source.read, n, slab))
            print(f"  {'Source.read':<16} {seconds * 1e3 / slabs:8.2f} ms per slab, "
                  f"{seconds:6.2f} s per pass")
            proxy = nib.load(path).dataobj  # one image, as a process would keep it
            for first in (0, n - slab):
                seconds, _ = best_of(1, lambda: np.asarray(proxy[first:first + slab]))
                print(f"  {'proxy[a:b]':<16} {seconds * 1e3:8.2f} ms, layers {first}.."
                      f"{first + slab - 1}")
            seconds, _ = best_of(args.repeat, lambda: np.asarray(nib.load(path).dataobj))
            print(f"  {'nibabel whole':<16} {seconds:6.2f} s whole volume")


if __name__ == "__main__":
    main()
