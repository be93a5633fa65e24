"""Writing surfaces: PLY (binary by default; numpy), OBJ, STL, OFF and GLB (trimesh).

Writes are atomic (a temporary file in the target folder, then ``os.replace``), so
a failure leaves no partial file, and an existing file is only replaced when
``force`` is given. PLY and OBJ files state the world space in a header comment
(``SPACE=RAS`` or ``SPACE=LPS``) as 3D Slicer does.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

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


def encode_ply(vertices, faces, *, ascii=False, comment="mtiso") -> list:
    """A PLY file: float32 x, y, z per vertex and a uchar-counted int32 list per face.

    Written directly with numpy because the default output format should not pay
    for importing trimesh (and the scipy it pulls in); trimesh reads it back.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)
    ascii : bool, keyword-only
    comment : str, keyword-only
        One header comment line (e.g. ``SPACE=RAS``).

    Returns
    -------
    list of bytes-like
        The file's contents in order (header, vertices, faces), for
        :func:`write_atomic`: the binary parts are written without joining them.
    """
    header = ("ply\nformat {} 1.0\ncomment {}\nelement vertex {}\nproperty float x\n"
              "property float y\nproperty float z\nelement face {}\n"
              "property list uchar int vertex_indices\nend_header\n").format(
        "ascii" if ascii else "binary_little_endian", comment, len(vertices), len(faces))
    if ascii:
        vertex_lines = "\n".join(" ".join(f"{c:.8g}" for c in v)
                                 for v in np.asarray(vertices, np.float32))
        face_lines = "\n".join("3 %d %d %d" % tuple(f) for f in faces)
        return [(header + vertex_lines + "\n" + face_lines + "\n").encode()]
    face_records = np.empty((len(faces), 13), np.uint8)  # count, then 3 int32 (unaligned)
    face_records[:, 0] = 3
    face_records[:, 1:].view("<i4")[:] = faces
    return [header.encode(), np.ascontiguousarray(vertices, dtype="<f4"), face_records]


def _encode(surface, kind, ascii, space):
    header = f"SPACE={space}" if space in ("RAS", "LPS") else "mtiso"
    if kind == "ply":
        return encode_ply(surface.vertices, surface.faces, ascii=ascii, comment=header)
    import trimesh.exchange.obj
    import trimesh.exchange.off
    import trimesh.exchange.stl

    mesh = surface.to_trimesh()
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


def write_atomic(path, data, *, force=False):
    """Write ``data`` (bytes, or a list of bytes-like chunks written in turn) to ``path``
    through a temporary file in the same folder.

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
            for chunk in data if isinstance(data, list) else [data]:
                f.write(chunk)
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
