"""Hash the meshes mtiso makes, to show a refactor changes no byte of them.

For every scheme x aux on a few volumes (a sphere phantom, a smooth random field, an
int16 volume, and a NIfTI from nibabel's test data through the command line) it prints
one SHA-256 of the vertices and faces bytes and of the written PLY and STL files.
Run it before and after a change and compare the output (``diff``).

    python scripts/mesh_hashes.py > before.txt
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile

import numpy as np


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part)
    return h.hexdigest()[:16]


def _file_digest(path) -> str:
    with open(path, "rb") as f:
        return _digest(f.read())


def _volumes():
    import mtiso

    sphere = mtiso.load("phantom:sphere:radius=6.3,size=18")
    rng = np.random.default_rng(12)
    field = rng.standard_normal((14, 15, 16))
    for axis in range(3):  # a smooth field: a few passes of a [1 2 1] filter per axis
        for _ in range(3):
            field = (np.roll(field, 1, axis) + 2 * field + np.roll(field, -1, axis)) / 4
    grid = np.indices((13, 12, 11)).astype(np.float64)
    int16 = (1000 * np.cos(grid[0] / 3) * np.cos(grid[1] / 2.5) + 300 * grid[2]).astype(np.int16)
    affine = np.diag([0.9, 1.1, 1.3, 1.0])
    affine[:3, 3] = (-4.0, 2.5, 7.0)
    return [("sphere", sphere.data, 0.0, sphere.affine, True),
            ("smooth", field, 0.01, np.eye(4), True),
            ("int16", int16, 1200.0, affine, False)]


def main():
    import mtiso
    from mtiso.io.export import save

    with tempfile.TemporaryDirectory() as folder:
        for name, data, level, affine, close in _volumes():
            for scheme in mtiso.SCHEMES:
                for aux in ("linear", "cubic"):
                    surface = mtiso.extract(data, level, scheme=scheme, aux=aux,
                                            affine=affine, close=close)
                    files = []
                    for suffix in (".ply", ".stl"):
                        path = os.path.join(folder, f"{name}_{scheme}_{aux}{suffix}")
                        save(surface, path, space="RAS")
                        files.append(_file_digest(path))
                    arrays = _digest(np.ascontiguousarray(surface.vertices).tobytes(),
                                     np.ascontiguousarray(surface.faces).tobytes())
                    print(f"{name:7} {scheme:3} {aux:6} faces={len(surface.faces):6d} "
                          f"arrays={arrays} ply={files[0]} stl={files[1]}")
        _cli_nifti(folder)


def _cli_nifti(folder):
    import nibabel

    import mtiso

    nifti = os.path.join(os.path.dirname(nibabel.__file__), "tests", "data", "anatomical.nii")
    for scheme in mtiso.SCHEMES:
        for aux in ("linear", "cubic"):
            files = []
            for suffix in (".ply", ".stl"):
                out = os.path.join(folder, f"cli_{scheme}_{aux}{suffix}")
                subprocess.run([sys.executable, "-m", "mtiso", "extract", nifti, "-l", "300",
                                "-s", scheme, "--aux", aux, "-o", out, "-q"], check=True)
                files.append(_file_digest(out))
            print(f"nifti   {scheme:3} {aux:6} cli ply={files[0]} stl={files[1]}")


if __name__ == "__main__":
    main()
