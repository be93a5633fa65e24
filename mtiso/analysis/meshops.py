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
from mtiso.analysis.report import degenerate_area
from mtiso.errors import UnavailableError


def _with_mesh(surface, vertices, faces):
    return dataclasses.replace(surface, vertices=np.ascontiguousarray(vertices, np.float64),
                               faces=np.ascontiguousarray(faces, np.int64), edge_ids=None,
                               normals=None)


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
    return mesh_topology(surface.vertices, surface.faces,
                         degenerate_area=degenerate_area(surface.spacing))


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
    face_labels, count = _components(surface)
    return _keep(surface, face_labels == np.argmax(np.bincount(face_labels, minlength=count)))


def drop_small_components(surface, min_volume):
    """The surface without the connected components (as :func:`largest_component` joins
    faces) that enclose less than ``min_volume`` (mm^3), cavities included: a cavity's
    surface encloses a negative volume, and dropping it fills the cavity.

    Parameters
    ----------
    surface : Surface
        Closed and wound outward (a label's surface, an extraction with ``close``).
    min_volume : float

    Returns
    -------
    Surface
        The kept components' triangles, vertices renumbered in their old order.
    """
    if surface.is_empty:
        return surface
    face_labels, count = _components(surface)
    p, q, r = (surface.vertices[surface.faces[:, k]] for k in range(3))
    six_volumes = np.bincount(face_labels, weights=np.einsum("ij,ij->i", p, np.cross(q, r)),
                              minlength=count)
    return _keep(surface, np.abs(six_volumes[face_labels]) >= 6.0 * min_volume)


def _components(surface):
    merged, positions = merge_positions(surface.vertices)
    return face_components(merged[surface.faces], positions)


def _keep(surface, keep):
    """The surface with the faces where ``keep`` is true, and their vertices."""
    keep_faces = surface.faces[keep]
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
    return _taubin(surface, mesh, trimesh.smoothing.laplacian_calculation(mesh), iterations)


def _taubin(surface, mesh, laplacian, iterations):
    """Taubin passes over ``mesh`` (of ``surface``) with the averaging operator
    ``laplacian``, stopped where they diverge."""
    import trimesh.smoothing

    low, high = surface.vertices.min(axis=0), surface.vertices.max(axis=0)
    margin = SMOOTH_GROWTH * float(np.linalg.norm(high - low))
    low, high = low - margin, high + margin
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


def smooth_jointly(surfaces, *, iterations):
    """:func:`smooth_taubin` of several surfaces that share vertices (the labels of
    :func:`mtiso.extract_labels`) as one mesh: a vertex at a position that several
    surfaces have moves once, for all of them, so that shared interfaces stay shared
    (3D Slicer's "joint smoothing").

    Parameters
    ----------
    surfaces : dict of Surface
    iterations : int, keyword-only

    Returns
    -------
    dict of Surface
        The same keys and faces; the vertices smoothed.

    Raises
    ------
    ValueError, UnavailableError
        As :func:`smooth_taubin`.
    """
    if int(iterations) < 1:
        raise ValueError(f"iterations must be at least 1, got {iterations}")
    check_available(smooth=True)
    full = [surface for surface in surfaces.values() if not surface.is_empty]
    if not full:
        return dict(surfaces)
    merged, count = merge_positions(np.concatenate([s.vertices for s in full]))
    positions = np.empty((count, 3))
    positions[merged] = np.concatenate([s.vertices for s in full])
    ids, start = {}, 0
    for key, surface in surfaces.items():
        if not surface.is_empty:
            ids[key] = merged[start:start + len(surface.vertices)]
            start += len(surface.vertices)
    from scipy.sparse import coo_matrix

    union = _with_mesh(full[0], positions,
                       np.concatenate([ids[key][surfaces[key].faces] for key in ids]))
    # each neighbour once, however many labels share the edge between them: for one
    # closed surface this is trimesh's operator (each edge once each way)
    edges = np.unique(np.sort(union.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1),
                      axis=0)
    both = np.concatenate([edges, edges[:, ::-1]])
    adjacency = coo_matrix((np.ones(len(both)), both.T), shape=(count, count)).tocsr()
    laplacian = adjacency.multiply(1.0 / adjacency.sum(axis=1)).tocsr()
    smoothed = _taubin(union, union.to_trimesh(), laplacian, iterations).vertices
    return {key: _with_mesh(surface, smoothed[ids[key]], surface.faces) if key in ids
            else surface for key, surface in surfaces.items()}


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
        surface.vertices, surface.faces.astype(np.int32), target_reduction=float(reduction),
        agg=float(aggressiveness))
    return _with_mesh(surface, vertices, faces)


DECIMATE_ROUNDS = 8  # of keeping more faces where decimation broke the mesh


def decimate_keeping_topology(surface, *, reduction, rounds=DECIMATE_ROUNDS):
    """:func:`decimate`, keeping the mesh as closed and manifold as it was.

    Where decimation breaks the mesh (see :func:`damage`: it joins sheets that come
    close), the input's faces near each defect are kept as they are and the rest is
    decimated again with its border fixed, the kept region growing each round by the
    cells (of two decimated edges) around the new defects.

    Parameters
    ----------
    surface : Surface
    reduction : float, keyword-only
        As :func:`decimate`; the faces kept as they are make the result a little larger.
    rounds : int, keyword-only
        How many times at most the kept region grows (>= 0).

    Returns
    -------
    surface : Surface
        The decimated surface, or the last try when ``problems``.
    details : dict
        ``rounds`` taken, ``kept_faces`` (left as they were), ``problems`` (what the
        last try broke, as :func:`damage` says; empty when it kept the mesh).

    Raises
    ------
    ValueError
        ``reduction`` outside (0, 1), ``rounds`` negative.
    UnavailableError
        fast-simplification is not installed (extra ``mtiso[decimate]``).
    """
    if int(rounds) < 0:
        raise ValueError(f"rounds must be at least 0, got {rounds}")
    before = topology(surface)
    target = max(1, round((1.0 - float(reduction)) * len(surface.faces)))
    result = decimate(surface, reduction=reduction)
    kept = np.zeros(len(surface.vertices), dtype=bool)
    labels, count = _components(surface)
    component_faces = np.bincount(labels, minlength=count)[labels]
    # a closed component needs 4 faces: small ones may be decimated away
    small = 8.0 / (1.0 - float(reduction))
    radius = None
    for done in range(int(rounds) + 1):
        after = mesh_topology(result.vertices, result.faces, defects=True,
                              degenerate_area=degenerate_area(surface.spacing))
        problems = damage(before, after)
        spots = result.vertices[after["defect_vertices"]]
        if not problems or done == int(rounds):
            break
        if len(spots):
            if radius is None:  # two edges of the first decimated mesh
                ends = result.vertices[result.faces[:, :2]]
                radius = 2.0 * float(np.mean(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)))
            kept |= _near(surface.vertices, spots, radius)
        else:  # no defect to point at: components lost (or the genus changed)
            kept[surface.faces[component_faces < small]] = True
            small *= 4.0
        result = _decimate_outside(surface, kept, target)
    kept_faces = int(np.count_nonzero(kept[surface.faces].any(axis=1)))
    return result, {"rounds": done, "kept_faces": kept_faces, "problems": problems}


def _near(vertices, spots, radius):
    """Which vertices lie in the grid cells (of side ``radius``) next to a spot's."""
    cells = np.floor(vertices / radius).astype(np.int64)
    around = np.floor(spots / radius).astype(np.int64)
    offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3)
    around = np.unique((around[:, None, :] + offsets[None]).reshape(-1, 3), axis=0)

    def key(c):  # a cell as one integer (cells of a mesh span far less than 2**21)
        c = c - low
        return (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]

    low = np.minimum(cells.min(axis=0), around.min(axis=0))
    return np.isin(key(cells), key(around))


def _decimate_outside(surface, kept, target):
    """Decimate the faces with no corner in ``kept`` to about ``target`` faces in all,
    their border with the kept faces fixed, and join the two again by position."""
    import fast_simplification

    hold = kept[surface.faces].any(axis=1)
    free = surface.faces[~hold]
    used, free = np.unique(free, return_inverse=True)
    vertices, faces = fast_simplification.simplify(
        surface.vertices[used], free.reshape(-1, 3).astype(np.int32),
        target_count=max(1, target - int(np.count_nonzero(hold))),
        agg=DECIMATE_AGGRESSIVENESS, preserve_border=True)
    vertices = np.vstack([vertices, surface.vertices])
    faces = np.vstack([faces, surface.faces[hold] + (len(vertices) - len(surface.vertices))])
    merged, count = merge_positions(vertices)
    first = np.zeros(count, dtype=np.int64)
    first[merged[::-1]] = np.arange(len(vertices))[::-1]  # the first vertex at each position
    faces = merged[faces]
    used = np.unique(faces)  # drop the kept part's vertices no face uses
    renumber = np.full(count, -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    return _with_mesh(surface, vertices[first[used]], renumber[faces])
