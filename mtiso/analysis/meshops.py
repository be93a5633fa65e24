"""Mesh clean-up applied before export: largest component, Taubin smoothing, decimation.

Each returns a new :class:`mtiso.Surface` with the level, scheme, aux, affine and
closed flag of the input. :func:`topology` and :func:`damage` tell whether a step kept
the mesh as closed and manifold as it was (as a reader that merges vertices at equal
positions sees it).
"""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np

from mtiso.analysis.mesh import face_components, merge_positions, mesh_topology
from mtiso.analysis.report import DEGENERATE_AREA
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


def topology(surface):
    """:func:`mtiso.analysis.mesh.mesh_topology` of a surface, with the report's
    threshold for degenerate faces."""
    unit_area = float(np.prod(surface.spacing)) ** (2.0 / 3.0)
    return mesh_topology(surface.vertices, surface.faces,
                         degenerate_area=DEGENERATE_AREA * unit_area)


def damage(before, after, *, same_shape=True):
    """What a step broke, from the :func:`topology` before and after it.

    Parameters
    ----------
    before, after : dict
    same_shape : bool, keyword-only
        Whether the step is to keep the components and the genus (False for
        :func:`largest_component`, which drops components).

    Returns
    -------
    list of str
        Empty when the step added no boundary or non-manifold edge, non-manifold vertex
        or degenerate face, and, from a closed manifold mesh with ``same_shape``, kept
        its components and Euler characteristic; otherwise one phrase per thing broken.
    """
    problems = [f"{after[key] - before[key]} more {name}" for key, name in (
        ("boundary_edges", "boundary edges"), ("nonmanifold_edges", "non-manifold edges"),
        ("nonmanifold_vertices", "non-manifold vertices"),
        ("degenerate_faces", "degenerate faces")) if after[key] > before[key]]
    clean = same_shape and all(before[key] == 0 for key in ("boundary_edges", "nonmanifold_edges",
                                              "nonmanifold_vertices"))
    if clean and after["components"] != before["components"]:
        problems.append(f"{before['components']} components became {after['components']}")
    euler = [t["used_vertices"] - t["edges"] + t["faces"] for t in (before, after)]
    if clean and not problems and euler[0] != euler[1]:
        problems.append(f"the Euler characteristic went from {euler[0]} to {euler[1]}")
    return problems


def largest_component(surface):
    """The connected component with the most triangles (faces joined through vertices
    at equal positions, as the report counts components).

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
    merged, positions = merge_positions(surface.vertices)
    face_labels, count = face_components(merged[surface.faces], positions)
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
TAUBIN_LAMBDA, TAUBIN_NU = 0.5, 0.53  # the shrinking and (minus) the inflating step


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
        trimesh.smoothing.filter_taubin(mesh, lamb=TAUBIN_LAMBDA, nu=TAUBIN_NU, iterations=passes,
                                        laplacian_operator=laplacian)
        done += passes
        vertices = mesh.vertices
        if not (np.all(vertices >= low) and np.all(vertices <= high)):
            raise ValueError(f"smoothing diverges: after {done} of {int(iterations)} passes "
                             f"the mesh has grown beyond its bounds (by more than "
                             f"{SMOOTH_GROWTH:.0%} of their diagonal); use fewer passes")
    return _with_mesh(surface, mesh.vertices, mesh.faces)


DECIMATE_AGGRESSIVENESS = 7.0  # fast-simplification's default


def decimate(surface, *, reduction, aggressiveness=DECIMATE_AGGRESSIVENESS):
    """Quadric-error decimation with fast-simplification.

    It may join sheets that come close (non-manifold edges and vertices): check with
    :func:`damage`.

    Parameters
    ----------
    surface : Surface
    reduction : float, keyword-only
        Fraction of the triangles to remove, 0 < reduction < 1 (0.9 keeps ~10 %).
    aggressiveness : float, keyword-only
        fast-simplification's ``agg``: lower keeps the shape better and may not reach
        ``reduction``.

    Raises
    ------
    ValueError
        ``reduction`` outside (0, 1), ``aggressiveness`` negative.
    UnavailableError
        fast-simplification is not installed (extra ``mtiso[decimate]``).
    """
    if not 0 < float(reduction) < 1:
        raise ValueError(f"reduction must be between 0 and 1, got {reduction}")
    if not float(aggressiveness) >= 0:
        raise ValueError(f"aggressiveness must be at least 0, got {aggressiveness}")
    check_available(decimate=True)
    import fast_simplification

    vertices, faces = fast_simplification.simplify(
        surface.vertices.astype(np.float32), surface.faces.astype(np.int32),
        target_reduction=float(reduction), agg=float(aggressiveness))
    return _with_mesh(surface, vertices, faces)
