"""Writing surfaces: PLY (binary by default; numpy), OBJ, STL, OFF and GLB (trimesh),
GIfTI (nibabel).

Writes are atomic: a temporary file in the target folder, synced, then linked to
a new name (which fails if another process made it meanwhile) or, with ``force``,
renamed over an existing regular file. A failure or a signal leaves no partial
file. Targets that are not regular files are never replaced: character devices
(``/dev/null``), FIFOs and the file behind stdout/stderr (``/dev/stdout``) are
written in place; folders, block devices, sockets and dangling symbolic links are
refused. PLY, OBJ, STL and OFF files state the world space in their header
(``SPACE=RAS`` or ``SPACE=LPS``) as 3D Slicer writes and reads it; GLB is in glTF's
metres with +Y up, the source space and transform in ``asset.extras.mtiso``.

GIfTI (``.gii``, conventionally ``NAME.surf.gii``) is in RAS millimetres, as FreeSurfer,
Connectome Workbench and nilearn read it: LPS vertices are turned into RAS, physical
ones (raw/npy) are taken as RAS (as ``--space ras`` takes them), voxel indices are
refused; its metadata names mtiso, ``SPACE=RAS`` and the source space. It holds no
vertex normals (no common reader takes any), like STL and OFF.
"""

from __future__ import annotations

import atexit
import errno
import os
import secrets
import shutil
import stat
import tempfile
import threading

import numpy as np

from mtiso.errors import EmptySurfaceError, Interrupted, OutputError

FORMATS = (".ply", ".obj", ".stl", ".off", ".glb", ".gii")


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


def check_target(path, *, force=False) -> str:
    """Check before any work that ``path`` can be written, and say how it will be.

    Returns
    -------
    str
        ``"new"`` (nothing there: created, never over a file made meanwhile),
        ``"replace"`` (a regular file, or a symbolic link to one, with ``force``: the
        file is replaced atomically, a link keeps pointing to it), or ``"stream"`` (a
        character device such as ``/dev/null``, a FIFO, or the file this process's
        stdout or stderr goes to, as ``/dev/stdout`` is: written in place, no
        ``force`` needed, never replaced).

    Raises
    ------
    OutputError
        ``path`` exists and ``force`` is false; is a folder, a dangling symbolic link,
        a block device or a socket; or its folder is missing or not writable. (A FIFO
        without a reader is refused when written.)
    """
    path = os.fspath(path)
    try:
        entry = os.lstat(path)
    except FileNotFoundError:
        _check_folder(path)
        return "new"
    except OSError as err:
        raise OutputError(path, f"cannot write: {err.strerror or err}") from None
    try:
        target = os.stat(path) if stat.S_ISLNK(entry.st_mode) else entry
    except FileNotFoundError:
        raise OutputError(path, f"is a dangling symbolic link (to {os.readlink(path)!r}): "
                                f"not replaced, remove it or write elsewhere") from None
    except OSError as err:
        raise OutputError(path, f"cannot write: {err.strerror or err}") from None
    mode = target.st_mode
    if stat.S_ISDIR(mode):
        raise OutputError(path, "is a folder")
    if stat.S_ISCHR(mode) or stat.S_ISFIFO(mode) or _is_own_output(target):
        return "stream"
    if not stat.S_ISREG(mode):
        kind = "a block device" if stat.S_ISBLK(mode) else (
            "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise OutputError(path, f"is {kind}: not written")
    if not force:
        raise OutputError(path, "exists (use --force to overwrite)")
    _check_folder(os.path.realpath(path))
    return "replace"


def check_output(path, *, force=False):
    """The pre-flight check of every output, before any work: :func:`check_target`,
    except that the folder may be missing (:func:`make_folder` creates it once there is
    something to write).

    Raises
    ------
    OutputError
        As :func:`check_target`; or the nearest existing parent of a missing folder is
        not a writable folder.
    """
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(folder):
        return check_target(path, force=force)
    parent = folder
    while not os.path.lexists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(path, f"cannot create folder {folder}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise OutputError(path, f"cannot create folder {folder}: {parent} is not writable")
    return "new"


def make_folder(path):
    """Create the folder of the file ``path`` if it is missing.

    Raises
    ------
    OutputError
        The folder cannot be created.
    """
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as err:
        raise OutputError(path, f"cannot create folder {folder}: {err.strerror}") from None


def _check_folder(path):
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OutputError(path, f"folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise OutputError(path, f"folder {folder} is not writable")


def _is_own_output(status):
    """True when ``status`` is the file behind this process's stdout or stderr."""
    for fd in (1, 2):
        try:
            own = os.fstat(fd)
        except OSError:
            continue
        if (own.st_dev, own.st_ino) == (status.st_dev, status.st_ino):
            return True
    return False


def encode_ply(vertices, faces, *, ascii=False, comment="mtiso", normals=None) -> list:
    """A PLY file: float32 x, y, z (and nx, ny, nz) per vertex and a uchar-counted int32
    list per face.

    Written directly with numpy because the default output format should not pay
    for importing trimesh (and the scipy it pulls in); trimesh reads it back.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)
    ascii : bool, keyword-only
    comment : str, keyword-only
        One header comment line (e.g. ``SPACE=RAS``).
    normals : ndarray, shape (n, 3), optional, keyword-only
        Vertex normals, written as ``nx``, ``ny``, ``nz`` (the names VTK, MeshLab,
        Blender and trimesh read).

    Returns
    -------
    iterable of bytes-like
        The file's contents in order (header, vertices, faces), for
        :func:`write_atomic`; binary ones made as they are written, ``_CHUNK`` rows at a
        time, so that temporaries stay small beside the mesh.
    """
    header = ply_header(len(vertices), len(faces), ascii=ascii, comment=comment,
                        normals=normals is not None)
    if ascii:
        if normals is not None:
            vertices = np.hstack([vertices, normals])
        vertex_lines = "\n".join(" ".join(f"{c:.8g}" for c in v)
                                 for v in np.asarray(vertices, np.float32))
        face_lines = "\n".join("3 %d %d %d" % tuple(f) for f in faces)
        return [(header + vertex_lines + "\n" + face_lines + "\n").encode()]
    return _binary_ply(header, vertices, normals, faces)


# PLY's vertex index types by the largest count each holds: int, as every reader takes;
# uint beyond (trimesh, VTK and MeshLab read it)
_PLY_INDEX = (("int", "<i4", 2**31 - 1), ("uint", "<u4", 2**32 - 1))


def _ply_index(n_vertices):
    """(PLY type, numpy dtype) of the vertex indices of a mesh of ``n_vertices``."""
    for name, dtype, largest in _PLY_INDEX:
        if n_vertices <= largest + 1:
            return name, dtype
    raise ValueError(f"{n_vertices} vertices: PLY's widest vertex index (uint) numbers at most "
                     f"{_PLY_INDEX[-1][2] + 1}")


def ply_header(n_vertices, n_faces, *, ascii=False, comment="mtiso", normals=False) -> str:
    """The header of :func:`encode_ply`'s file for a mesh of these counts.

    Raises
    ------
    ValueError
        More vertices than 32-bit unsigned indices number.
    """
    names = ("x", "y", "z") + (("nx", "ny", "nz") if normals else ())
    return ("ply\nformat {} 1.0\ncomment {}\nelement vertex {}\n{}element face {}\n"
            "property list uchar {} vertex_indices\nend_header\n").format(
        "ascii" if ascii else "binary_little_endian", comment, n_vertices,
        "".join(f"property float {name}\n" for name in names), n_faces,
        _ply_index(n_vertices)[0])


def ply_face_records(faces, n_vertices) -> np.ndarray:
    """Binary PLY's 13-byte records of ``faces`` (a count, then 3 indices) in a file of
    ``n_vertices`` vertices."""
    records = np.empty((len(faces), 13), np.uint8)  # count, then 3 indices (unaligned)
    records[:, 0] = 3
    records[:, 1:].view(_ply_index(n_vertices)[1])[:] = faces
    return records


def _binary_ply(header, vertices, normals, faces):
    yield header.encode()
    for start in range(0, len(vertices), _CHUNK):
        rows = vertices[start:start + _CHUNK]
        if normals is not None:
            rows = np.hstack([rows, normals[start:start + _CHUNK]])
        yield np.ascontiguousarray(rows, dtype="<f4")
    for start in range(0, len(faces), _CHUNK):
        yield ply_face_records(faces[start:start + _CHUNK], len(vertices))


_CHUNK = 1 << 20  # rows of a binary mesh file encoded at a time


# the formats that hold vertex normals (Surface.normals), for the writers' callers
NORMAL_FORMATS = ("ply", "obj", "glb")


def _encode(surface, kind, ascii, space):
    marker = space_marker(space)
    if kind == "ply":
        return encode_ply(surface.vertices, surface.faces, ascii=ascii, comment=marker,
                          normals=surface.normals)
    if kind == "stl":
        return encode_stl(surface.vertices, surface.faces, ascii=ascii, header=marker)
    if kind == "glb":
        return encode_glb(surface.vertices, surface.faces, space=space, normals=surface.normals)
    if kind == "gii":
        return encode_gifti(surface.vertices, surface.faces, space=space)
    import trimesh.exchange.obj
    import trimesh.exchange.off

    mesh = surface.to_trimesh()
    if kind == "obj":
        if surface.normals is not None:
            mesh.vertex_normals = surface.normals
        return trimesh.exchange.obj.export_obj(mesh, include_normals=surface.normals is not None,
                                               include_color=False, include_texture=False,
                                               header=marker).encode()
    # OFF has comment lines after its first line; trimesh, MeshLab and VTK skip them
    return trimesh.exchange.off.export_off(mesh).replace("OFF\n", f"OFF\n# {marker}\n",
                                                          1).encode()


def space_marker(space) -> str:
    """The header text naming the world space, as 3D Slicer writes and reads it: it
    looks for ``SPACE=RAS`` or ``SPACE=LPS`` anywhere in a file's header (PLY and OBJ
    comments, STL's header) and takes a file without one as LPS."""
    return f"SPACE={space}" if space in ("RAS", "LPS") else "mtiso"


def encode_stl(vertices, faces, *, ascii=False, header="mtiso") -> list:
    """An STL file, with ``header`` in binary STL's 80-byte header or after ASCII STL's
    ``solid`` (where 3D Slicer reads a ``SPACE=`` marker). Facet normals are the unit
    normals of the triangles (zero for a degenerate one); vertices float32.

    Returns
    -------
    iterable of bytes-like
        The file's contents in order, for :func:`write_atomic`, made as they are
        written, ``_CHUNK`` facets at a time, so that temporaries stay small beside
        the file's 50 bytes a face.
    """
    if not ascii and header.startswith("solid"):  # readers would take the file for ASCII
        raise ValueError("a binary STL header must not start with 'solid'")
    return _stl_parts(np.asarray(vertices, dtype=np.float64), faces, ascii, header)


def _stl_parts(vertices, faces, ascii, header):
    name = header.replace("\n", " ")
    facet = ("facet normal %.8g %.8g %.8g\nouter loop\n" + "vertex %.8g %.8g %.8g\n" * 3
             + "endloop\nendfacet\n")
    if ascii:
        yield f"solid {name}\n".encode()
    else:
        yield stl_header(len(faces), header)
    for start in range(0, len(faces), _CHUNK):
        corners = vertices[np.asarray(faces[start:start + _CHUNK])]
        if ascii:
            rows = np.hstack([_unit_normals(corners), corners.reshape(-1, 9)])
            yield "".join(facet % tuple(row) for row in rows.astype(np.float32).tolist()).encode()
            continue
        yield stl_records(corners)
    if ascii:
        yield f"endsolid {name}\n".encode()


def _unit_normals(corners):
    """The unit normals of triangles ``corners`` (m, 3, 3); zero for a degenerate one."""
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)


def stl_header(n_faces, header="mtiso") -> bytes:
    """Binary STL's first 84 bytes: ``header`` padded to 80 bytes, then the count.

    Raises
    ------
    ValueError
        More faces than STL's 32-bit count holds.
    """
    if n_faces >= 2**32:
        raise ValueError(f"{n_faces} triangles: binary STL counts at most {2**32 - 1}")
    return header.encode("ascii")[:80].ljust(80, b" ") + np.uint32(n_faces).tobytes()


def stl_records(corners) -> np.ndarray:
    """Binary STL's 50-byte records of the triangles ``corners`` (m, 3, 3), float64."""
    records = np.zeros(len(corners), dtype=[("normal", "<f4", 3), ("corners", "<f4", (3, 3)),
                                            ("attributes", "<u2")])
    records["normal"] = _unit_normals(corners)
    records["corners"] = corners
    return records


def _gltf_matrix(space) -> np.ndarray:
    """The 4x4 matrix from the surface's world coordinates (mm) to glTF's (metres, +Y
    up): RAS and LPS map superior to +Y and anterior to -Z, the rotation Blender's glTF
    importer undoes (so the mesh arrives in Blender as RAS, Z up); other spaces are
    only scaled to metres (voxel indices are not scaled)."""
    matrix = np.eye(4)
    if space in ("RAS", "LPS"):
        to_ras = np.diag([-1.0, -1.0, 1.0]) if space == "LPS" else np.eye(3)
        ras_to_gltf = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # (R, S, -A)
        matrix[:3, :3] = ras_to_gltf @ to_ras
    if space != "voxel":
        matrix[:3, :3] *= 0.001
    return matrix


def encode_glb(vertices, faces, *, space=None, normals=None) -> bytes:
    """A binary glTF file in glTF's frame (metres, +Y up: see ``_gltf_matrix``), with
    ``asset.extras.mtiso`` recording the source space and the matrix (row-major) back
    to the surface's coordinates; ``normals`` (vertex normals) turned into that frame."""
    import trimesh
    import trimesh.exchange.gltf

    matrix = _gltf_matrix(space)
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64) @ matrix[:3, :3].T, faces,
                           process=False)
    if normals is not None:  # a rotation and a uniform scale: normals turn with the points
        turned = np.asarray(normals, dtype=np.float64) @ matrix[:3, :3].T
        lengths = np.linalg.norm(turned, axis=1, keepdims=True)
        mesh.vertex_normals = np.divide(turned, lengths, out=np.zeros_like(turned),
                                        where=lengths > 0)
    return trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh),
                                            tree_postprocessor=_recorder(space, matrix),
                                            include_normals=normals is not None)


def _recorder(space, matrix):
    """A glTF tree post-processor that records the source space and the matrix back to
    it in ``asset.extras.mtiso`` (``mtiso render`` reads them)."""
    extras = {"space": space, "units": "voxel" if space == "voxel" else "mm",
              "to_source": np.linalg.inv(matrix).tolist()}

    def record(tree):
        tree["asset"].setdefault("extras", {})["mtiso"] = extras

    return record


SCENE_FORMATS = (".glb", ".obj")


def encode_scene(parts, path, *, space=None) -> bytes:
    """One file holding several named surfaces (the labels of a label map): GLB, a node
    and mesh per part named after it, with its colour as the material's base colour (in
    glTF's frame, as :func:`encode_glb`); or OBJ, an object and group per part (``o`` and
    ``g`` lines, names only: OBJ keeps colours in a separate material file).

    Parameters
    ----------
    parts : list of (str, Surface, tuple or None)
        Name, surface and colour (r, g, b in 0..255) of each part; names are unique.
    path : str
        The scene file; its suffix (``.glb`` or ``.obj``) picks the format.
    space : {"RAS", "LPS", "physical", "voxel", None}, keyword-only
        The surfaces' world space, stated as for single surfaces.

    Raises
    ------
    OutputError
        A suffix that is not a scene format.
    """
    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix not in SCENE_FORMATS:
        raise OutputError(path, f"unknown scene format {suffix or '(no suffix)'!r} "
                                f"(use {', '.join(SCENE_FORMATS)})")
    if suffix == ".obj":
        lines = [f"# {space_marker(space)}"]
        first = 1
        for name, surface, _ in parts:
            lines += [f"o {name}", f"g {name}"]
            lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in surface.vertices]
            lines += [f"f {a} {b} {c}" for a, b, c in surface.faces + first]
            first += len(surface.vertices)
        return ("\n".join(lines) + "\n").encode()
    import trimesh
    import trimesh.exchange.gltf
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    matrix = _gltf_matrix(space)
    scene = trimesh.Scene()
    for name, surface, color in parts:
        mesh = trimesh.Trimesh(surface.vertices @ matrix[:3, :3].T, surface.faces, process=False)
        if color is not None:
            mesh.visual = TextureVisuals(material=PBRMaterial(
                name=name, baseColorFactor=[*color, 255]))
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    return trimesh.exchange.gltf.export_glb(scene, tree_postprocessor=_recorder(space, matrix))


# the spaces whose millimetres a GIfTI surface can hold (after turning LPS into RAS):
# physical coordinates and those of no known space are taken as RAS, as to_space does
GIFTI_SPACES = ("RAS", "LPS", "physical", None)


def encode_gifti(vertices, faces, *, space="RAS") -> bytes:
    """A GIfTI surface file: a ``NIFTI_INTENT_POINTSET`` array of float32 vertices in RAS
    millimetres (data and transformed space ``NIFTI_XFORM_SCANNER_ANAT``, identity
    transform) and a ``NIFTI_INTENT_TRIANGLE`` array of int32 faces, both base64 gzip
    (``GIFTI_ENCODING_B64GZ``).

    GIfTI readers (FreeSurfer, Connectome Workbench, nilearn) take the points as RAS mm,
    so LPS vertices are turned into RAS: x and y negated, a half turn about z that
    keeps the faces wound outward.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)
    space : {"RAS", "LPS", "physical", None}, keyword-only
        The vertices' world space (see :data:`GIFTI_SPACES`).

    Returns
    -------
    bytes
        The file (XML), with metadata ``Description`` (mtiso and its version),
        ``mtiso.space`` (``SPACE=RAS``) and ``mtiso.source_space`` (``space``, or
        ``unknown``).

    Raises
    ------
    ValueError
        ``space`` is not one of :data:`GIFTI_SPACES` (voxel indices are not millimetres).
    """
    from nibabel import gifti
    from nibabel.nifti1 import xform_codes

    from mtiso import __version__

    if space not in GIFTI_SPACES:
        raise ValueError(f"a GIfTI surface is in RAS millimetres, not {space!r} coordinates")
    points = np.asarray(vertices, dtype=np.float64)
    if space == "LPS":
        points = points * np.array([-1.0, -1.0, 1.0])
    scanner = xform_codes.code["scanner"]  # NIFTI_XFORM_SCANNER_ANAT
    pointset = gifti.GiftiDataArray(
        points.astype(np.float32), intent="NIFTI_INTENT_POINTSET",
        coordsys=gifti.GiftiCoordSystem(scanner, scanner, np.eye(4)))
    triangles = gifti.GiftiDataArray(np.asarray(faces, dtype=np.int32),
                                     intent="NIFTI_INTENT_TRIANGLE")
    meta = gifti.GiftiMetaData({"Description": f"isosurface written by mtiso {__version__}",
                                "mtiso.space": space_marker("RAS"),
                                "mtiso.source_space": space or "unknown"})
    return gifti.GiftiImage(meta=meta, darrays=[pointset, triangles]).to_bytes()


class StagedWrite:
    """An output written to a temporary file (or held, for a stream) but not yet in place.

    :meth:`commit` puts it in place; :meth:`discard` drops it. Made by :func:`stage`.
    """

    def __init__(self, path, how, data=None, temp=None):
        self.path, self.how, self.data, self.temp = path, how, data, temp

    def commit(self):
        """Put the output in place: link a new file (fails if one appeared meanwhile),
        replace a regular file (through a symbolic link: the link stays), or write a
        stream in place.

        Raises
        ------
        OutputError
            The target appeared meanwhile (without ``force``) or cannot be written;
            nothing is left behind.
        """
        try:
            _check_cancelled()
            if self.how == "stream":
                _write_stream(self.path, self.data)
            elif self.how == "new":
                _link_new(self.temp, self.path)
            else:
                real = os.path.realpath(self.path)
                if os.path.lexists(real) and not stat.S_ISREG(os.lstat(real).st_mode):
                    raise OutputError(self.path, "is no longer a regular file: not replaced")
                os.replace(self.temp, real)
        except OSError as err:
            raise OutputError(self.path, f"cannot write: {err.strerror or err}") from None
        finally:
            self.discard()

    def discard(self):
        """Remove the temporary file, if any (nothing was put in place)."""
        self.data = None
        if self.temp is not None:
            _remove(self.temp)
            self.temp = None


def stage(path, data, *, force=False) -> StagedWrite:
    """Write ``data`` (bytes, or an iterable of bytes-like chunks written in turn) to a
    temporary file beside ``path`` (synced to disk), to be put in place by
    :meth:`StagedWrite.commit`.

    Targets that are not regular files (``/dev/null``, ``/dev/stdout``, a FIFO) are
    written in place at commit and never replaced; see :func:`check_target`.

    Raises
    ------
    OutputError
        The target exists (without ``force``), is not writable, or the write failed;
        nothing is left behind.
    Interrupted
        :func:`cancel_writes` was called while writing (the temporary file is removed).
    """
    how = check_target(path, force=force)
    path = os.fspath(path)
    chunks = [data] if isinstance(data, (bytes, bytearray)) else data
    if how == "stream":
        return StagedWrite(path, how, data=chunks)
    real = os.path.realpath(path) if how == "replace" else os.path.abspath(path)
    temp = None
    with _LOCK:
        _ACTIVE[0] += 1
    try:
        _check_cancelled()
        handle, temp = _create_temporary(real)
        with os.fdopen(handle, "wb") as f:
            _write_chunks(f, chunks)
            f.flush()
            _check_cancelled()
            os.fsync(f.fileno())
        _check_cancelled()
    except OSError as err:
        if temp is not None:
            _remove(temp)
        raise OutputError(path, f"cannot write: {err.strerror or err}") from None
    except BaseException:
        if temp is not None:
            _remove(temp)
        raise
    finally:
        with _LOCK:
            _ACTIVE[0] -= 1
            _LOCK.notify_all()
    return StagedWrite(path, how, temp=temp)


def write_atomic(path, data, *, force=False):
    """Write ``data`` (bytes, or an iterable of bytes-like chunks written in turn) to ``path``
    through a temporary file in the same folder: :func:`stage`, then commit.

    An existing regular file is only replaced with ``force``; a new file is linked in
    place, which fails if another process created it meanwhile (no-clobber holds for
    concurrent runs). Device files, FIFOs and this process's own stdout/stderr are
    written in place, never replaced; block devices, sockets, folders and dangling
    symbolic links are refused.

    Raises
    ------
    OutputError
        The target exists (without ``force``) or cannot be written; nothing is left
        behind.
    """
    staged = stage(path, data, force=force)
    staged.commit()


# Temporary files of this process not yet committed or removed, the number of
# writes in progress, and the flag that stops them (see cancel_writes).
_LOCK = threading.Condition()
_TEMPORARY: set = set()
_ACTIVE = [0]
_CANCELLED = threading.Event()
_CANCEL_SIGNAL = [2]  # SIGINT
_PIECE = 1 << 23  # bytes written between two looks at the cancel flag


def cancel_writes(*, wait=0.0, signum=2) -> bool:
    """Stop writes in progress (in any thread) and remove every temporary file of
    this process that is not yet committed.

    The command line calls it on SIGINT, SIGTERM and SIGHUP (SIGKILL cannot be caught:
    its temporary ``.NAME.XXXXXXXX.part`` file stays). Writes fail with
    :class:`~mtiso.errors.Interrupted` until :func:`resume_writes`.

    Parameters
    ----------
    wait : float, keyword-only
        Seconds to wait for the writes in progress to stop (0: do not wait, as in a
        signal handler that may have interrupted a write of its own thread).
    signum : int, keyword-only
        The signal that the stopped writes report (:class:`~mtiso.errors.Interrupted`).

    Returns
    -------
    bool
        True when no write is in progress any more.
    """
    _CANCEL_SIGNAL[0] = int(signum)
    _CANCELLED.set()
    with _LOCK:
        stopped = _LOCK.wait_for(lambda: _ACTIVE[0] == 0, timeout=wait)
        leftovers = list(_TEMPORARY)
    for temp in leftovers:
        _remove(temp)
    return stopped


def resume_writes():
    """Let writes run again after :func:`cancel_writes` (the next command run in the
    same process)."""
    _CANCELLED.clear()


def _remove_leftovers():
    with _LOCK:
        leftovers = list(_TEMPORARY)
    for temp in leftovers:
        _remove(temp)


atexit.register(_remove_leftovers)  # staged outputs never committed


def _check_cancelled():
    if _CANCELLED.is_set():
        raise Interrupted(_CANCEL_SIGNAL[0])


def _write_chunks(f, chunks):
    for chunk in chunks:
        view = memoryview(chunk).cast("B")
        for start in range(0, len(view), _PIECE):
            _check_cancelled()
            f.write(view[start:start + _PIECE])


def _link_new(temp, path):
    """Put ``temp`` at ``path`` only if nothing is there (atomic no-clobber)."""
    try:
        os.link(temp, path)
    except FileExistsError:
        raise OutputError(path, "exists (use --force to overwrite)") from None
    except OSError as err:
        if err.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK,
                             errno.ENOSYS, errno.EXDEV):
            raise
        # no hard links here (FAT, some network file systems): claim the name
        # exclusively, then rename the finished file over that empty claim
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except FileExistsError:
            raise OutputError(path, "exists (use --force to overwrite)") from None
        try:
            os.replace(temp, path)
        except BaseException:
            os.unlink(path)  # our empty claim
            raise


def _write_stream(path, chunks):
    """Write in place to a character device, a FIFO (which must have a reader: never
    wait for one) or the file behind stdout/stderr (appended, as the shell would)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_NONBLOCK)
    except OSError as err:
        if err.errno == errno.ENXIO:
            raise OutputError(path, "is a FIFO without a reader: not written") from None
        raise
    try:
        os.set_blocking(fd, True)
        with os.fdopen(fd, "wb", closefd=True) as f:
            fd = None
            _write_chunks(f, chunks)
    finally:
        if fd is not None:
            os.close(fd)


def _remove(temp):
    with _LOCK:
        _TEMPORARY.discard(temp)
    try:
        os.unlink(temp)
    except FileNotFoundError:
        pass


def _create_temporary(real):
    """A new, empty ``.NAME.XXXXXXXX.part`` beside ``real``, registered for removal.

    Made with mode 0o666 for the kernel to apply the umask, as for any new file, so the
    output gets the mode a plain ``open`` would give it. (tempfile makes 0o600 files;
    reading the umask to widen that means setting it, for the whole process, while
    other threads may create files.)"""
    folder, name = os.path.split(real)
    for _ in range(100):
        temp = os.path.join(folder, f".{name}.{secrets.token_hex(4)}.part")
        try:
            handle = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        with _LOCK:
            _TEMPORARY.add(temp)
        return handle, temp
    raise FileExistsError(errno.EEXIST, "no free temporary name", folder)



def save(surface, path, *, ascii=False, force=False, space=None):
    """Write ``surface`` to ``path`` in the format of its suffix.

    Parameters
    ----------
    surface : Surface
        Vertices (n, 3) in world mm, faces (m, 3) wound outward; written as they are.
    path : str or path-like
        ``.ply`` (binary, or text with ``ascii``), ``.obj``, ``.stl`` (binary, or text
        with ``ascii``), ``.off``, ``.glb`` or ``.gii`` (GIfTI, e.g. ``brain.surf.gii``).
        A device or FIFO is written in place.
    ascii : bool, keyword-only
        Text PLY/STL instead of binary (OBJ and OFF are always text, GLB binary, GIfTI
        XML with base64 gzip arrays).
    force : bool, keyword-only
        Replace an existing regular file.
    space : {"RAS", "LPS", "physical", "voxel", None}, keyword-only
        The surface's world space: stated as ``SPACE=...`` in the PLY, OBJ, STL and OFF
        header; GLB is converted to glTF's frame from it (see ``encode_glb``), GIfTI to
        RAS (see ``encode_gifti``; None there takes ``surface.space``, so that an LPS
        surface is not written mirrored).

    Raises
    ------
    OutputError
        Unknown suffix, existing file without ``force``, a target that must not be
        replaced (see :func:`check_target`), coordinates that are not finite or do not
        fit the format's 32-bit floats, voxel coordinates for GIfTI, or a write failure
        (nothing is left behind).
    EmptySurfaceError
        The surface has no triangles.
    """
    stage_mesh(surface, path, ascii=ascii, force=force, space=space).commit()


def stage_mesh(surface, path, *, ascii=False, force=False, space=None) -> StagedWrite:
    """:func:`save` up to the last step: the encoded mesh in a temporary file (see
    :func:`stage`), put in place by ``commit()`` of the result, so that a command
    can write it while it computes something else and commit all its outputs at the
    end. Parameters and errors are those of :func:`save`."""
    kind = mesh_format(path)
    check_target(path, force=force)
    if surface.is_empty:
        raise EmptySurfaceError(path, "the surface is empty: nothing written")
    _check_coordinates(surface.vertices, kind, path)
    if kind == "gii":
        space = surface.space if space is None else space
        if space not in GIFTI_SPACES:
            raise OutputError(path, f"a GIfTI surface is in RAS millimetres: {space} "
                                    f"coordinates are not written to .gii (use space RAS or "
                                    f"LPS, --space ras|lps): nothing written")
    return stage(path, _encode(surface, kind, ascii, space), force=force)


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _check_coordinates(vertices, kind, path):
    """Refuse coordinates that would be written as inf or NaN (PLY, STL, GLB and GIfTI
    store 32-bit floats; OBJ and OFF text holds any float64)."""
    low, high = (float(vertices.min(initial=0.0)), float(vertices.max(initial=0.0)))
    if not (np.isfinite(low) and np.isfinite(high)):  # min and max carry NaN and inf along
        bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
        raise OutputError(path, f"{bad} of {len(vertices)} vertices have coordinates that "
                                f"are not finite (an affine or spacing too large?): "
                                f"nothing written")
    largest = max(-low, high)  # no temporaries of the mesh's size on the way
    if kind in ("ply", "stl", "glb", "gii") and largest > _FLOAT32_MAX:
        raise OutputError(path, f"coordinates up to {largest:.3g} mm do not fit the 32-bit "
                                f"floats of .{kind} (at most {_FLOAT32_MAX:.3g}): "
                                f"nothing written")


BLOCK_FORMATS = ("ply", "stl")  # the formats a mesh can be written in by blocks


class BlockFile:
    """A binary PLY or STL file written by blocks (``mtiso.chunked``), in any order and
    by several tasks at once (threads, processes, or machines that share the folder),
    so that the mesh is never whole in memory.

    Each block's part is first *spilled* (:meth:`spill`: its vertices, or for STL its
    face records, and its faces numbered within the block) to a folder beside ``path``;
    once every block's counts are known, :meth:`allocate` makes the file of its final
    size and :meth:`write_block` puts each block's part at its place, renumbered. The
    file is made beside ``path`` and put in place by :meth:`commit` (as :func:`stage`'s
    files: never over a file made meanwhile, a regular file replaced only with
    ``force``); :meth:`discard` removes it and the spills. Pickled, it is names and
    numbers: a task anywhere opens the files itself.

    Raises
    ------
    OutputError
        Not a .ply or .stl path, the checks of :func:`check_target`, a target that is
        not a regular file (the file is written at offsets), or the files cannot be made.
    """

    def __init__(self, path, *, force=False, space=None):
        path = os.fspath(path)
        self.kind = mesh_format(path)
        if self.kind not in BLOCK_FORMATS:
            raise OutputError(path, f"a mesh written by blocks is binary .ply or .stl, "
                                    f"not .{self.kind}")
        self.path, self.how = path, check_target(path, force=force)
        if self.how == "stream":
            raise OutputError(path, "is not a regular file: a mesh written by blocks needs "
                                    "one (it is written at offsets)")
        self.marker = space_marker(space)
        real = os.path.realpath(path) if self.how == "replace" else os.path.abspath(path)
        self.temp = self.spills = None
        try:
            handle, self.temp = _create_temporary(real)
            os.close(handle)
            self.spills = tempfile.mkdtemp(prefix=f".{os.path.basename(real)}.",
                                           suffix=".spill", dir=os.path.dirname(real))
            with _LOCK:
                _SPILLS.add(self.spills)
        except OSError as err:
            self.discard()
            raise OutputError(path, f"cannot write: {err.strerror or err}") from None

    def _spilled(self, block):
        return os.path.join(self.spills, f"{block}.records.npy"), \
            os.path.join(self.spills, f"{block}.faces.npy")

    def spill(self, block, vertices, faces):
        """Keep block number ``block``'s part until :meth:`write_block`: its vertices
        (float64, world; for STL the corners of its faces, (m, 3, 3)) and its faces,
        numbered within the block (``n >= 0``: its own vertex n; ``-1 - n``: the next
        block's vertex n)."""
        records = np.ascontiguousarray(vertices, dtype="<f4") if self.kind == "ply" else \
            stl_records(vertices)
        try:
            for name, data in zip(self._spilled(block), (records, faces)):
                np.save(name, data, allow_pickle=False)
        except OSError as err:
            raise OutputError(self.path, f"cannot write: {err.strerror or err}") from None

    def allocate(self, n_vertices, n_faces):
        """Make the file of a mesh of these counts (its header, and its size).

        Raises
        ------
        OutputError
            Counts the format cannot hold, or the file cannot be written.
        """
        self.n_vertices, self.n_faces = int(n_vertices), int(n_faces)
        try:
            if self.kind == "ply":
                header = ply_header(self.n_vertices, self.n_faces, comment=self.marker).encode()
                self.face_start = len(header) + 12 * self.n_vertices
                size = self.face_start + 13 * self.n_faces
            else:
                header = stl_header(self.n_faces, self.marker)
                self.face_start, size = len(header), len(header) + 50 * self.n_faces
        except ValueError as err:
            raise OutputError(self.path, f"{err}: nothing written") from None
        self.vertex_start = len(header)
        try:
            with open(self.temp, "r+b") as f:
                f.write(header)
                f.truncate(size)
        except OSError as err:
            raise OutputError(self.path, f"cannot write: {err.strerror or err}") from None

    def write_block(self, block, first_vertex, next_first_vertex, first_face):
        """Write block ``block``'s spilled part: its vertices from number ``first_vertex``
        on (the next block's vertices are numbered from ``next_first_vertex``) and its
        faces from ``first_face`` on; then drop the spill."""
        names = self._spilled(block)
        try:
            records, faces = (np.load(name) for name in names)
            if self.kind == "ply":
                faces = renumbered(faces, first_vertex, next_first_vertex)
                parts = [(self.vertex_start + 12 * first_vertex, records),
                         (self.face_start + 13 * first_face,
                          ply_face_records(faces, self.n_vertices))]
            else:
                parts = [(self.face_start + 50 * first_face, records)]
            handle = os.open(self.temp, os.O_WRONLY)
            try:
                for offset, data in parts:
                    if data.size == 0:  # a slab without triangles
                        continue
                    view = memoryview(data).cast("B")
                    while view:
                        written = os.pwrite(handle, view, offset)
                        view, offset = view[written:], offset + written
            finally:
                os.close(handle)
            for name in names:
                os.unlink(name)
        except OSError as err:
            raise OutputError(self.path, f"cannot write: {err.strerror or err}") from None

    def commit(self):
        """Sync the file and put it in place (see :meth:`StagedWrite.commit`)."""
        try:
            handle = os.open(self.temp, os.O_WRONLY)
            try:
                os.fsync(handle)
            finally:
                os.close(handle)
        except OSError as err:
            self.discard()
            raise OutputError(self.path, f"cannot write: {err.strerror or err}") from None
        self._remove_spills()
        staged, self.temp = StagedWrite(self.path, self.how, temp=self.temp), None
        staged.commit()

    def discard(self):
        """Remove the file and the spills, if any (nothing was put in place)."""
        if self.temp is not None:
            _remove(self.temp)
            self.temp = None
        self._remove_spills()

    def _remove_spills(self):
        if self.spills is not None:
            _remove_folder(self.spills)
            self.spills = None


def renumbered(faces, first_vertex, next_first_vertex):
    """A block's ``faces``, numbered within it (see :meth:`BlockFile.spill`), in the whole
    mesh: its vertices from ``first_vertex`` on, the next block's from
    ``next_first_vertex``."""
    faces = faces.astype(np.int64)  # int32 in a spill: the whole mesh's numbers may not be
    return np.where(faces >= 0, faces + first_vertex, next_first_vertex - 1 - faces)


_SPILLS = set()  # folders of BlockFile spills, removed at exit if still there


def _remove_folder(folder):
    with _LOCK:
        _SPILLS.discard(folder)
    shutil.rmtree(folder, ignore_errors=True)


@atexit.register
def _remove_spill_leftovers():
    with _LOCK:
        leftovers = list(_SPILLS)
    for folder in leftovers:
        _remove_folder(folder)
