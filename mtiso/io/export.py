"""Writing surfaces: PLY (binary by default), OBJ, STL, OFF and GLB via trimesh.

Writes are atomic (a temporary file in the target folder, then ``os.replace``), so
a failure leaves no partial file, and an existing file is only replaced when
``force`` is given. PLY and OBJ files state the world space in a header comment
(``SPACE=RAS`` or ``SPACE=LPS``) as 3D Slicer does.
"""

from __future__ import annotations

import os
import tempfile

from mtiso.errors import EmptySurfaceError, OutputError

FORMATS = (".ply", ".obj", ".stl", ".off", ".glb")


def mesh_format(path) -> str:
    """The format (suffix without the dot) of ``path``.

    Raises
    ------
    OutputError
        An unknown suffix.
    """
    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix not in FORMATS:
        raise OutputError(path, f"unknown mesh format {suffix or '(no suffix)'!r} "
                                f"(use {', '.join(FORMATS)})")
    return suffix[1:]


def check_target(path, *, force=False):
    """Check before any work that ``path`` can be written.

    Raises
    ------
    OutputError
        ``path`` exists and ``force`` is false, is a folder, or its folder is missing
        or not writable.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise OutputError(path, "is a folder")
    if os.path.exists(path) and not force:
        raise OutputError(path, "exists (use --force to overwrite)")
    if not os.path.isdir(folder):
        raise OutputError(path, f"folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise OutputError(path, f"folder {folder} is not writable")


def _encode(surface, kind, ascii, space):
    import trimesh.exchange.obj
    import trimesh.exchange.off
    import trimesh.exchange.ply
    import trimesh.exchange.stl

    mesh = surface.to_trimesh()
    header = f"SPACE={space}" if space in ("RAS", "LPS") else "mtiso"
    if kind == "ply":
        data = trimesh.exchange.ply.export_ply(mesh, encoding="ascii" if ascii else "binary",
                                               vertex_normal=False)
        return data.replace(b"comment https://github.com/mikedh/trimesh",
                            f"comment {header}".encode(), 1)
    if kind == "obj":
        return trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_color=False,
                                               include_texture=False, header=header).encode()
    if kind == "stl":
        if ascii:
            return trimesh.exchange.stl.export_stl_ascii(mesh).encode()
        return trimesh.exchange.stl.export_stl(mesh)
    if kind == "off":
        return trimesh.exchange.off.export_off(mesh).encode()
    return mesh.export(file_type="glb")


def write_atomic(path, data: bytes, *, force=False):
    """Write ``data`` to ``path`` through a temporary file in the same folder.

    Raises
    ------
    OutputError
        The target exists (without ``force``) or cannot be written; nothing is left
        behind.
    """
    check_target(path, force=force)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    temp = None
    try:
        handle, temp = tempfile.mkstemp(dir=folder, prefix=f".{os.path.basename(path)}.",
                                        suffix=".part")
        with os.fdopen(handle, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(temp, 0o666 & ~_umask())
        if not force and os.path.exists(path):
            raise OutputError(path, "exists (use --force to overwrite)")
        os.replace(temp, path)
        temp = None
    except OSError as err:
        raise OutputError(path, f"cannot write: {err.strerror or err}") from None
    finally:
        if temp is not None and os.path.exists(temp):
            os.unlink(temp)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save(surface, path, *, ascii=False, force=False, space=None):
    """Write ``surface`` to ``path`` in the format of its suffix.

    Parameters
    ----------
    surface : Surface
        Vertices (n, 3) in world mm, faces (m, 3) wound outward; written as they are.
    path : str or path-like
        ``.ply`` (binary, or text with ``ascii``), ``.obj``, ``.stl`` (binary, or text
        with ``ascii``), ``.off`` or ``.glb``.
    ascii : bool, keyword-only
        Text PLY/STL instead of binary (OBJ and OFF are always text, GLB binary).
    force : bool, keyword-only
        Replace an existing file.
    space : {"RAS", "LPS", None}, keyword-only
        Stated as ``SPACE=...`` in the PLY/OBJ header comment.

    Raises
    ------
    OutputError
        Unknown suffix, existing file without ``force``, or a write failure (nothing
        is left behind).
    EmptySurfaceError
        The surface has no triangles.
    """
    kind = mesh_format(path)
    check_target(path, force=force)
    if surface.is_empty:
        raise EmptySurfaceError(path, "the surface is empty: nothing written")
    write_atomic(path, _encode(surface, kind, ascii, space), force=force)
