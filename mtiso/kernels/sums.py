"""A mesh's enclosed volume and area in one pass over its faces, with no temporaries of
their size (``Surface.measures``, and ``mtiso.chunked``'s sums per slab), and the sums
of a mirrored part of a sphere (``mtiso.study.sphere``)."""

import numpy as np

from mtiso.kernels import jit

_BLOCK = 4096  # faces summed apart before they join the total, to keep rounding pairwise-like


@jit(cache=True, nogil=True)
def volume_and_area(vertices, faces):
    o0 = o1 = o2 = 0.0  # the vertex centroid, the origin of the volume's cones
    for v in range(vertices.shape[0]):
        o0 += vertices[v, 0]
        o1 += vertices[v, 1]
        o2 += vertices[v, 2]
    n = max(vertices.shape[0], 1)
    return volume_and_area_about(vertices, faces, np.array([o0 / n, o1 / n, o2 / n]))


@jit(cache=True, nogil=True)
def volume_and_area_about(vertices, faces, origin):
    """(signed volume of the cones from ``origin`` to the triangles ``faces``, their
    area): the enclosed volume for a closed mesh; for a piece of one, what adds up with
    the other pieces' about the same origin."""
    o0, o1, o2 = origin[0], origin[1], origin[2]
    six_volume = twice_area = 0.0
    for start in range(0, faces.shape[0], _BLOCK):
        block_volume = block_area = 0.0
        for f in range(start, min(start + _BLOCK, faces.shape[0])):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            a0, a1, a2 = vertices[a, 0] - o0, vertices[a, 1] - o1, vertices[a, 2] - o2
            b0, b1, b2 = vertices[b, 0] - o0, vertices[b, 1] - o1, vertices[b, 2] - o2
            c0, c1, c2 = vertices[c, 0] - o0, vertices[c, 1] - o1, vertices[c, 2] - o2
            block_volume += (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2)
                             + a2 * (b0 * c1 - b1 * c0))  # a . (b x c)
            u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
            w0, w1, w2 = c0 - a0, c1 - a1, c2 - a2
            n0, n1, n2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
            block_area += np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)  # |(b - a) x (c - a)|
        six_volume += block_volume
        twice_area += block_area
    return six_volume / 6.0, 0.5 * twice_area


@jit(cache=True, nogil=True)
def mirrored_sums(vertices, faces, centre, mirrored_axes):
    """6 x volume, 2 x area and count of the whole surface from its part above the planes.

    A triangle whose centroid is above ``m`` mirror planes stands for itself and its
    mirror images (weight 2 per plane); one lying in a plane is counted once, since its
    mirror image is emitted by the cell on the other side; one below a plane is the
    mirror of another and counts 0. The volume of each piece is its cone from the
    centre: the planes pass through the centre, so they add no flux and the pieces add
    up to the enclosed volume exactly.
    """
    six_volume = twice_area = count = 0.0
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        weight = 1.0
        for axis in range(mirrored_axes):
            # three times the centroid's height above the plane, exact on the plane
            height = ((vertices[a, axis] - centre[axis]) + (vertices[b, axis] - centre[axis])
                      + (vertices[c, axis] - centre[axis]))
            if height < 0:
                weight = 0.0
                break
            if height > 0:
                weight *= 2.0
        if weight == 0.0:
            continue
        p, q, r = vertices[a], vertices[b], vertices[c]
        ax, ay, az = p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]
        ux, uy, uz = q[0] - p[0], q[1] - p[1], q[2] - p[2]
        vx, vy, vz = r[0] - p[0], r[1] - p[1], r[2] - p[2]
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        # a . (b x c) = a . ((b - a) x (c - a)): the cone volume from the one cross product
        six_volume += weight * (ax * nx + ay * ny + az * nz)
        twice_area += weight * np.sqrt(nx * nx + ny * ny + nz * nz)
        count += weight
    return six_volume, twice_area, count
