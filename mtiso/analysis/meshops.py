"""Mesh clean-up applied before export: largest component, Taubin smoothing, decimation.

Each returns a new :class:`mtiso.Surface` with the level, scheme, aux, affine and
closed flag of the input.
"""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np

from mtiso.analysis.mesh import face_components  # the labelling the report uses
from mtiso.errors import UnavailableError


def _with_mesh(surface, vertices, faces):
    return dataclasses.replace(surface, vertices=np.ascontiguousarray(vertices, np.float64),
                               faces=np.ascontiguousarray(faces, np.int64), edge_ids=None)


# option -> (module it needs, the package that has it, the extra that installs it)
_NEEDS = {"smooth": ("scipy", "scipy", "smooth"),  # trimesh's Taubin filter uses scipy.sparse
          "decimate": ("fast_simplification", "fast-simplification", "decimate")}


def check_available(*, smooth=False, decimate=False):
    """Raise :class:`UnavailableError` (naming the extra to install) when a package that
    the chosen steps need is missing; cheap, so it can run before any work."""
    for option, wanted in (("smooth", smooth), ("decimate", decimate)):
        module, package, extra = _NEEDS[option]
        if wanted and importlib.util.find_spec(module) is None:
            raise UnavailableError(f"--{option}", f"needs {package}: pip install "
                                                  f"'mtiso[{extra}]'")


def largest_component(surface):
    """The connected component with the most triangles.

    Parameters
    ----------
    surface : Surface

    Returns
    -------
    Surface
        Only that component's triangles, vertices renumbered in their old order.
    """
    if surface.is_empty:
        return surface
    face_labels, count = face_components(surface.faces, len(surface.vertices))
    largest = np.argmax(np.bincount(face_labels, minlength=count))
    keep_faces = surface.faces[face_labels == largest]
    used = np.unique(keep_faces)
    renumber = np.full(len(surface.vertices), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    return _with_mesh(surface, surface.vertices[used], renumber[keep_faces])


# Taubin smoothing slightly amplifies the smoothest shapes at every pass (its gain
# peaks at 1.0008 for lambda 0.5, mu -0.53), so many passes inflate a mesh without
# bound. It counts as diverging once a vertex leaves the input's bounding box grown
# by this fraction of its diagonal, checked every SMOOTH_CHECK passes.
SMOOTH_GROWTH = 0.05
SMOOTH_CHECK = 10


def smooth_taubin(surface, *, iterations):
    """Taubin (lambda|mu) smoothing, which keeps the volume close to the original.

    Parameters
    ----------
    surface : Surface
    iterations : int, keyword-only
        Number of smoothing passes (>= 1).

    Raises
    ------
    ValueError
        ``iterations`` < 1, or so many that the smoothing diverges: a vertex leaves
        the input's bounding box grown by 5 % of its diagonal (a sphere of radius 5 voxels
        gets there after about 1500 passes).
    UnavailableError
        scipy (needed by trimesh's smoothing) is not installed.
    """
    if int(iterations) < 1:
        raise ValueError(f"iterations must be at least 1, got {iterations}")
    check_available(smooth=True)
    import trimesh.smoothing

    mesh = surface.to_trimesh()
    if surface.is_empty:
        return _with_mesh(surface, mesh.vertices, mesh.faces)
    low, high = surface.vertices.min(axis=0), surface.vertices.max(axis=0)
    margin = SMOOTH_GROWTH * float(np.linalg.norm(high - low))
    low, high = low - margin, high + margin
    laplacian = trimesh.smoothing.laplacian_calculation(mesh)
    done = 0
    while done < int(iterations):
        passes = min(SMOOTH_CHECK, int(iterations) - done)
        trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=0.53, iterations=passes,
                                        laplacian_operator=laplacian)
        done += passes
        vertices = mesh.vertices
        if not (np.all(vertices >= low) and np.all(vertices <= high)):
            raise ValueError(f"smoothing diverges: after {done} of {int(iterations)} passes "
                             f"the mesh has grown beyond its bounds (by more than "
                             f"{SMOOTH_GROWTH:.0%} of their diagonal); use fewer passes")
    return _with_mesh(surface, mesh.vertices, mesh.faces)


def decimate(surface, *, reduction):
    """Quadric-error decimation with fast-simplification.

    Parameters
    ----------
    surface : Surface
    reduction : float, keyword-only
        Fraction of the triangles to remove, 0 < reduction < 1 (0.9 keeps ~10 %).

    Raises
    ------
    ValueError
        ``reduction`` outside (0, 1).
    UnavailableError
        fast-simplification is not installed (extra ``mtiso[decimate]``).
    """
    if not 0 < float(reduction) < 1:
        raise ValueError(f"reduction must be between 0 and 1, got {reduction}")
    check_available(decimate=True)
    import fast_simplification

    vertices, faces = fast_simplification.simplify(
        surface.vertices.astype(np.float32), surface.faces.astype(np.int32),
        target_reduction=float(reduction))
    return _with_mesh(surface, vertices, faces)
