"""Reading mesh files (PLY, OBJ, STL, OFF) through trimesh, for ``mtiso render``."""

from __future__ import annotations

import os

from mtiso.errors import InputError

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")


def is_mesh_file(path: str) -> bool:
    return os.path.splitext(str(path))[1].lower() in MESH_SUFFIXES


def load_mesh(path: str):
    """A mesh file as a trimesh.Trimesh, or InputError naming the file."""
    import trimesh

    if not os.path.exists(path):
        raise InputError(path, "no such file or directory")
    try:
        mesh = trimesh.load(path, force="mesh")  # merges STL's per-face vertices
    except Exception as err:  # trimesh raises many kinds for a corrupt file
        raise InputError(path, f"cannot read mesh: {err}") from None
    if len(getattr(mesh, "faces", ())) == 0:
        raise InputError(path, "the mesh has no triangles")
    return mesh
