"""World spaces: RAS (NIfTI), LPS (DICOM), physical (raw) and voxel (index) space."""

from __future__ import annotations

import dataclasses

import numpy as np

# RAS <-> LPS: negate x and y
_FLIP_XY = np.diag([-1.0, -1.0, 1.0, 1.0])


def to_space(volume, space):
    """The same volume with its affine expressed in another world space.

    Parameters
    ----------
    volume : Volume
    space : {"ras", "lps", "voxel", None}
        Case-insensitive. ``None`` keeps the volume's own space. RAS and LPS convert
        into each other; ``voxel`` maps index to index (identity affine). A
        ``physical`` volume (raw/npy: spacing and origin, no orientation) asked for in
        RAS or LPS keeps its coordinates, which are taken to be in that space.

    Returns
    -------
    Volume
        A shallow copy (the data are shared). A ``meta["normal"]`` function
        (world points (n, 3) -> unit normals (n, 3)) is rewritten for the new space.

    Raises
    ------
    ValueError
        An unknown space, or ``voxel`` for a singular affine.
    """
    if space is None:
        return volume
    target = {"ras": "RAS", "lps": "LPS", "voxel": "voxel"}.get(str(space).lower())
    if target is None:
        raise ValueError(f"space must be ras, lps or voxel, got {space!r}")
    if target == volume.space:
        return volume
    if target == "voxel":
        try:
            change = np.linalg.inv(volume.affine)
        except np.linalg.LinAlgError:
            raise ValueError("the affine is singular: there is no voxel space") from None
    elif volume.space in ("RAS", "LPS"):
        change = _FLIP_XY
    else:  # physical or voxel coordinates, labelled with the space asked for
        change = np.eye(4)
    meta = dict(volume.meta)
    if callable(meta.get("normal")):
        meta["normal"] = _normal_in(meta["normal"], change)
    return dataclasses.replace(volume, affine=change @ volume.affine, space=target, meta=meta)


def _normal_in(normal, change):
    """``normal`` (old world) as a function of new-world points: normals are covectors."""
    linear, shift = change[:3, :3], change[:3, 3]
    back = np.linalg.inv(linear)

    def normal_new(points):
        points = np.asarray(points, dtype=np.float64)
        old = (points - shift) @ back.T
        n = np.asarray(normal(old)) @ back
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    return normal_new
