"""Reading mesh files (PLY, OBJ, STL, OFF, GLB through trimesh; GIfTI through nibabel), for
``mtiso render``, with the world space they state."""

from __future__ import annotations

import json
import os
import struct

import numpy as np

from mtiso.errors import InputError

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gii")
_HEADER_BYTES = 65536  # where a text header's comments may be: more than any writer puts


def is_mesh_file(path: str) -> bool:
    return os.path.splitext(str(path))[1].lower() in MESH_SUFFIXES


def load_mesh(path: str):
    """A mesh file as (trimesh.Trimesh, its world space or None), or InputError naming
    the file. The space is what the file states (see :func:`stated_space`); a GLB
    written by mtiso comes back in the coordinates it was written from."""
    import trimesh

    if not os.path.exists(path):
        raise InputError(path, "no such file or directory")
    try:
        if path.lower().endswith(".gii"):
            mesh, space, to_source = _gifti_mesh(path), "RAS", None
        else:
            mesh = trimesh.load(path, force="mesh")  # merges STL's per-face vertices
            space, to_source = stated_space(path)
    except Exception as err:  # trimesh raises many kinds for a corrupt file
        raise InputError(path, f"cannot read mesh: {err}") from None
    if len(getattr(mesh, "faces", ())) == 0:
        raise InputError(path, "the mesh has no triangles")
    if to_source is not None:
        mesh.apply_transform(to_source)
    return mesh, space


def _gifti_mesh(path):
    """A GIfTI surface's pointset and triangles as a trimesh.Trimesh (GIfTI is RAS mm)."""
    import nibabel
    import trimesh

    image = nibabel.load(path)
    points = image.get_arrays_from_intent("NIFTI_INTENT_POINTSET")
    triangles = image.get_arrays_from_intent("NIFTI_INTENT_TRIANGLE")
    if not points or not triangles:
        raise ValueError("a GIfTI file without a pointset and triangles: not a surface")
    return trimesh.Trimesh(points[0].data, triangles[0].data, process=False)


def stated_space(path: str):
    """(``"RAS"``, ``"LPS"`` or None, and for a GLB written by mtiso the 4x4 matrix back
    to its source coordinates, else None). Looks for ``SPACE=RAS`` / ``SPACE=LPS`` in the
    header as 3D Slicer does (PLY and OFF comments, OBJ's leading comments, STL's header)."""
    suffix = os.path.splitext(str(path))[1].lower()
    with open(path, "rb") as f:
        head = f.read(_HEADER_BYTES)
        size = os.fstat(f.fileno()).st_size
    if suffix == ".glb":
        return _glb_space(head, path)
    if suffix == ".stl":
        binary = len(head) >= 84 and 84 + 50 * struct.unpack("<I", head[80:84])[0] == size
        header = head[:80] if binary else head.split(b"\n", 1)[0]
    elif suffix == ".ply":
        header = head.split(b"end_header", 1)[0]
    else:  # OBJ, OFF: the comment lines at the top (OFF's after its first line)
        lines = head.split(b"\n")
        if suffix == ".off":
            lines = lines[1:]
        header = b"\n".join(line for line in _leading(lines) if line.startswith(b"#"))
    for space in ("RAS", "LPS"):  # Slicer's order
        if b"SPACE=" + space.encode() in header:
            return space, None
    return None, None


def _leading(lines):
    for line in lines:
        line = line.strip()
        if line and not line.startswith(b"#"):
            return
        yield line


def _glb_space(head, path):
    """A GLB's ``asset.extras.mtiso`` (see ``mtiso.io.export.encode_glb``)."""
    if len(head) < 20 or head[:4] != b"glTF":
        return None, None
    length = struct.unpack("<I", head[12:16])[0]
    if len(head) < 20 + length:  # a JSON chunk this big is not mtiso's: read it all
        with open(path, "rb") as f:
            head = f.read(20 + length)
    asset = json.loads(head[20:20 + length]).get("asset", {})
    extras = (asset.get("extras") or {}).get("mtiso")
    if not isinstance(extras, dict):
        return None, None
    space = extras.get("space") if extras.get("space") in ("RAS", "LPS") else None
    matrix = np.asarray(extras.get("to_source", np.eye(4)), dtype=np.float64)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise ValueError("asset.extras.mtiso.to_source is not a finite 4x4 matrix")
    return space, matrix
