"""Offscreen renders of meshes side by side, for comparing schemes by eye.

Needs the optional extra ``mtiso[render]`` (VTK and Pillow). Rendering is headless:
VTK draws into an offscreen OpenGL context (EGL, or OSMesa when EGL is missing), so no
display is needed. When neither works, :class:`~mtiso.errors.UnavailableError` says so
instead of letting the OpenGL driver crash the process.

All panels share one camera (same view, scale and centre), so a difference between two
panels is a difference between the meshes.
"""

from __future__ import annotations

import contextlib
import io
import math
import numbers
import os

import numpy as np

from mtiso.errors import OutputError, UnavailableError
from mtiso.io.export import check_target, write_atomic

# view -> (direction from the focus towards the camera, view-up), in anatomical axes
# (R, A, S): +x towards the patient's right, +y anterior, +z superior.
VIEWS = {
    "front": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "back": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    "left": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "right": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "top": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "bottom": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "iso": ((1.0, 1.0, 1.0), (0.0, 0.0, 1.0)),
}

# world axes of a space -> anatomical (R, A, S) signs. LPS flips x and y; spaces without
# an anatomical meaning (voxel, physical, unknown) are read as if they were RAS.
_SPACE_SIGNS = {"RAS": (1.0, 1.0, 1.0), "LPS": (-1.0, -1.0, 1.0),
                "voxel": (1.0, 1.0, 1.0), "physical": (1.0, 1.0, 1.0), None: (1.0, 1.0, 1.0)}

MESH_COLOR = (0.92, 0.83, 0.72)  # a pale bone/skin tone: facets read well under flat light
EDGE_COLOR = (0.25, 0.25, 0.25)
CAPTION_COLOR_ON_LIGHT = (0.1, 0.1, 0.1)
CAPTION_COLOR_ON_DARK = (0.95, 0.95, 0.95)
MARGIN = 1.05  # the framed object fills ~95 % of the panel at zoom 1

_NAMED_COLORS = {
    "white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0), "gray": (0.5, 0.5, 0.5),
    "grey": (0.5, 0.5, 0.5), "lightgray": (0.83, 0.83, 0.83), "lightgrey": (0.83, 0.83, 0.83),
    "darkgray": (0.25, 0.25, 0.25), "darkgrey": (0.25, 0.25, 0.25),
    "navy": (0.0, 0.0, 0.5), "midnightblue": (0.1, 0.1, 0.44),
}


def parse_color(color) -> tuple:
    """An RGB triple in [0, 1] from a name, ``#rrggbb`` or a triple of floats.

    Parameters
    ----------
    color : str or sequence of 3 floats
        ``"white"``, ``"black"``, ``"gray"``, ... , ``"#1e1e28"`` or ``(r, g, b)`` in [0, 1].

    Returns
    -------
    tuple of 3 floats
    """
    if isinstance(color, str):
        name = color.strip().lower()
        if name in _NAMED_COLORS:
            return _NAMED_COLORS[name]
        if name.startswith("#") and len(name) == 7:
            try:
                return tuple(int(name[i:i + 2], 16) / 255.0 for i in (1, 3, 5))
            except ValueError:
                pass
        raise ValueError(f"background must be one of {sorted(_NAMED_COLORS)} or #rrggbb, "
                         f"got {color!r}")
    rgb = tuple(float(c) for c in color)
    if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
        raise ValueError(f"background must be 3 values in [0, 1], got {color!r}")
    return rgb


def _as_arrays(mesh) -> tuple:
    """(vertices (n, 3) float64, faces (m, 3) int64) of a Surface, trimesh or pair."""
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        vertices, faces = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        vertices, faces = mesh.vertices, mesh.faces
    else:
        raise ValueError("each mesh must be a Surface, a trimesh.Trimesh or a "
                         f"(vertices, faces) pair, got {type(mesh).__name__}")
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError("faces refer to vertices that do not exist")
    return vertices, faces


def default_caption(mesh, index: int) -> str:
    """``"6/linear  12,345 faces"`` for a Surface, ``"mesh 2  12,345 faces"`` otherwise."""
    faces = len(_as_arrays(mesh)[1])
    scheme, aux = getattr(mesh, "scheme", None), getattr(mesh, "aux", None)
    name = f"{scheme}/{aux}" if scheme and aux else f"mesh {index + 1}"
    return f"{name}  {faces:,} faces"


def grid_shape(count: int, size: tuple, caption_height: int) -> tuple:
    """(rows, cols) whose panels are closest to square for ``count`` panels in ``size``."""
    width, height = size
    best = None
    for rows in range(1, count + 1):
        cols = math.ceil(count / rows)
        panel_height = height // rows - caption_height
        if panel_height < 1:
            break
        badness = abs(math.log((width // cols) / panel_height))
        if best is None or badness < best[0] - 1e-12:
            best = (badness, rows, cols)
    if best is None:
        raise ValueError(f"size {width}x{height} is too small for {count} panels")
    return best[1], best[2]


def panel_layout(count: int, size: tuple) -> tuple:
    """Where the panels go: (rows, cols, panel_width, cell_height, caption_height).

    Panel ``i`` occupies rows ``[r * cell_height, (r + 1) * cell_height)`` and columns
    ``[c * panel_width, (c + 1) * panel_width)`` of the image, ``(r, c) = divmod(i, cols)``;
    its bottom ``caption_height`` rows are the caption strip.
    """
    width, height = size
    caption_height = max(14, round(0.045 * height))
    rows, cols = grid_shape(count, size, caption_height)
    return rows, cols, width // cols, height // rows, caption_height


def caption_font_size(captions, panel_width: int, caption_height: int) -> int:
    """One font size for all captions: 60 % of the strip, smaller if the longest
    caption would not fit the panel width (a sans-serif glyph is ~0.6 em wide)."""
    longest = max(len(c) for c in captions) or 1
    return max(8, min(round(caption_height * 0.6), int(0.95 * panel_width / (0.6 * longest))))


def camera_frame(points, *, view, space, zoom, focus, aspect) -> dict:
    """The shared camera: focal point, position, view-up, parallel scale, clipping range.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        World positions of everything drawn (the vertices of all meshes).
    view : str
        A key of :data:`VIEWS`.
    space : str or None
        World space of the points (``"RAS"``, ``"LPS"``, ...), for anatomical views.
    zoom : float
        Magnification; 1 frames all the points.
    focus : array_like, shape (3,), or None
        World point to centre; the scale stays that of the whole view (times ``zoom``).
    aspect : float
        Panel width / height.

    Returns
    -------
    dict
        ``focal_point``, ``position``, ``view_up`` (each shape (3,)), ``parallel_scale``
        (half the panel height in world units) and ``clipping_range`` (near, far).
    """
    signs = np.asarray(_SPACE_SIGNS[space])
    direction, up = (np.asarray(v) * signs for v in VIEWS[view])
    direction = direction / np.linalg.norm(direction)
    up = up - direction * (up @ direction)  # exact orthogonality for the projection below
    up = up / np.linalg.norm(up)
    right = np.cross(up, direction)  # screen-right for a camera looking along -direction
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    across, upward = (points - centre) @ right, (points - centre) @ up
    # centre what the camera sees, not the bounding box (they differ in oblique views)
    centre = centre + right * (across.max() + across.min()) / 2 \
        + up * (upward.max() + upward.min()) / 2
    half_width = (across.max() - across.min()) / 2
    half_height = (upward.max() - upward.min()) / 2
    scale = max(half_height, half_width / aspect, 1e-9) * MARGIN / zoom
    focal = centre if focus is None else np.asarray(focus, float)
    reach = np.linalg.norm(hi - lo) + np.linalg.norm(focal - centre) + 1e-9
    distance = 2 * reach
    return {"focal_point": focal, "position": focal + direction * distance, "view_up": up,
            "parallel_scale": scale, "clipping_range": (distance - 1.1 * reach,
                                                         distance + 1.1 * reach)}


def _import_vtk():
    """The VTK modules used here, or UnavailableError naming the extra."""
    try:
        import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL backend)
        import vtkmodules.vtkRenderingFreeType  # noqa: F401  (caption text)
        from vtkmodules import vtkCommonCore, vtkCommonDataModel, vtkFiltersCore
        from vtkmodules import vtkRenderingCore
        from vtkmodules.util import numpy_support
    except ImportError as exc:
        raise UnavailableError("render", "rendering needs VTK: pip install 'mtiso[render]' "
                               f"({exc})") from None
    return vtkCommonCore, vtkCommonDataModel, vtkFiltersCore, vtkRenderingCore, numpy_support


@contextlib.contextmanager
def _vtk_silenced(vtkCommonCore):
    """Keep VTK's own warnings (X server, EGL device probing) off the user's stderr:
    a failure reaches the user as one UnavailableError line instead."""
    logger, objects = vtkCommonCore.vtkLogger, vtkCommonCore.vtkObject
    verbosity, warnings = logger.GetCurrentVerbosityCutoff(), objects.GetGlobalWarningDisplay()
    logger.SetStderrVerbosity(logger.VERBOSITY_OFF)
    objects.GlobalWarningDisplayOff()
    try:
        yield
    finally:
        logger.SetStderrVerbosity(verbosity)
        objects.SetGlobalWarningDisplay(warnings)


def _prefer_headless_window() -> None:
    """Without a display, ask VTK for EGL first (it would try X, warn and fall back)."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def opengl_problem(window) -> str | None:
    """Why ``window`` cannot render, or None. Checked before the first Render().

    VTK falls back to OSMesa when EGL fails, and that fallback reports OpenGL support
    even when libOSMesa is absent, then crashes the process on Render(): check the
    library ourselves.
    """
    if window.GetClassName() == "vtkOSOpenGLRenderWindow":
        import ctypes.util

        if ctypes.util.find_library("OSMesa") is None:
            return ("no OpenGL available for offscreen rendering (EGL failed and libOSMesa "
                    "is not installed; install Mesa's EGL or OSMesa, e.g. libegl1 or "
                    "libosmesa6)")
    if not window.SupportsOpenGL():
        return "no OpenGL available for offscreen rendering (VTK found no usable context)"
    return None


def _polydata(vertices, faces, vtk):
    vtkCommonCore, vtkCommonDataModel, _, _, numpy_support = vtk
    points = vtkCommonCore.vtkPoints()
    points.SetData(numpy_support.numpy_to_vtk(np.ascontiguousarray(vertices, np.float32),
                                              deep=True))
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells = vtkCommonDataModel.vtkCellArray()
    cells.SetData(numpy_support.numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_support.numpy_to_vtkIdTypeArray(faces.ravel(), deep=True))
    polydata = vtkCommonDataModel.vtkPolyData()
    polydata.SetPoints(points)
    polydata.SetPolys(cells)
    return polydata


def render_image(meshes, *, captions=None, view="iso", zoom=1.0, focus=None,
                 size=(1600, 800), flat=True, edges=False, background="white", space=None,
                 source="render"):
    """Render meshes side by side in a grid, each with a caption under it.

    Parameters
    ----------
    meshes : sequence
        Each a :class:`~mtiso.Surface`, a :class:`trimesh.Trimesh` or a
        ``(vertices (n, 3), faces (m, 3))`` pair, in world coordinates.
    captions : sequence of str, optional
        One per mesh; default: scheme/aux (or ``mesh i``) and the faces count.
    view : {"front", "back", "left", "right", "top", "bottom", "iso"}
        Camera direction; anatomical when ``space`` is ``"RAS"`` or ``"LPS"``
        ("front" looks at the face), otherwise the axes are read as RAS.
    zoom : float
        Magnification (> 0); 1 frames the union of all meshes.
    focus : sequence of 3 floats, optional
        World point at the centre of every panel (e.g. an ear); default: the centre
        of everything drawn, as seen from the view.
    size : (int, int)
        Image width and height in pixels.
    flat : bool
        Flat shading (each triangle one tone: shows the tessellation) or smooth.
    edges : bool
        Draw triangle edges.
    background : str or sequence of 3 floats
        A colour name, ``#rrggbb`` or RGB in [0, 1].
    space : {"RAS", "LPS", "voxel", "physical"}, optional
        World space of the vertices.
    source : str
        What to name in error messages (the output path).

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
        The image, top row first.

    Raises
    ------
    ValueError
        For a bad argument (one message each).
    mtiso.errors.UnavailableError
        When VTK or an offscreen OpenGL context is unavailable.
    """
    meshes = list(meshes)
    if not meshes:
        raise ValueError("meshes must hold at least one mesh")
    arrays = [_as_arrays(m) for m in meshes]
    if captions is None:
        captions = [default_caption(m, i) for i, m in enumerate(meshes)]
    captions = [str(c) for c in captions]
    if len(captions) != len(meshes):
        raise ValueError(f"captions must have one entry per mesh ({len(meshes)}), "
                         f"got {len(captions)}")
    if view not in VIEWS:
        raise ValueError(f"view must be one of {list(VIEWS)}, got {view!r}")
    if not (isinstance(zoom, numbers.Real) and math.isfinite(zoom) and zoom > 0):
        raise ValueError(f"zoom must be a finite number > 0, got {zoom!r}")
    if focus is not None:
        focus = np.asarray(focus, dtype=np.float64)
        if focus.shape != (3,) or not np.isfinite(focus).all():
            raise ValueError(f"focus must be 3 finite numbers, got {focus!r}")
    try:
        width, height = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ValueError(f"size must be (width, height), got {size!r}") from None
    if width < 16 or height < 16 or width > 16384 or height > 16384:
        raise ValueError(f"size must be between 16 and 16384 pixels each, got {size!r}")
    if space not in _SPACE_SIGNS:
        raise ValueError(f"space must be one of RAS, LPS, voxel, physical or None, "
                         f"got {space!r}")
    background = parse_color(background)
    drawn = [v for v, f in arrays if len(f)]
    if not drawn:
        raise ValueError("nothing to render: every mesh is empty")

    _, cols, panel_width, cell_height, caption_height = panel_layout(len(meshes),
                                                                     (width, height))
    frame = camera_frame(np.concatenate(drawn), view=view, space=space, zoom=float(zoom),
                         focus=focus, aspect=panel_width / (cell_height - caption_height))

    vtk = _import_vtk()
    vtkCommonCore, vtkRenderingCore = vtk[0], vtk[3]
    _prefer_headless_window()
    background_u8 = np.round(np.asarray(background) * 255).astype(np.uint8)
    pixels = np.empty((height, width, 3), np.uint8)
    pixels[:] = background_u8  # leftover pixels when the size does not divide evenly
    with _vtk_silenced(vtkCommonCore):
        # One window the size of a panel, rendered once per panel: every panel is drawn
        # at the same window position, so identical meshes give bit-identical pixels
        # (shaders round differently at different screen positions).
        window = vtkRenderingCore.vtkRenderWindow()
        window.SetOffScreenRendering(1)
        window.SetSize(panel_width, cell_height)
        window.SetMultiSamples(0)  # deterministic pixels
        try:
            _render_grid(window, arrays, captions, frame, pixels, cols, flat=flat,
                         edges=edges, background=background, caption_height=caption_height,
                         source=source, vtk=vtk)
        finally:
            window.Finalize()
    return pixels


def _render_grid(window, arrays, captions, frame, pixels, cols, *, flat, edges, background,
                 caption_height, source, vtk):
    """Render every panel into its cell of ``pixels`` (height, width, 3)."""
    vtkRenderingCore = vtk[3]
    cell_height, panel_width = window.GetSize()[1], window.GetSize()[0]
    problem = opengl_problem(window)
    if problem:
        raise UnavailableError(source, problem)
    camera = vtkRenderingCore.vtkCamera()
    camera.ParallelProjectionOn()  # scale independent of depth: panels compare 1:1
    camera.SetFocalPoint(*frame["focal_point"])
    camera.SetPosition(*frame["position"])
    camera.SetViewUp(*frame["view_up"])
    camera.SetParallelScale(frame["parallel_scale"])
    camera.SetClippingRange(*frame["clipping_range"])
    light_kit = vtkRenderingCore.vtkLightKit()
    style = {"background": background, "flat": flat, "edges": edges,
             "caption_fraction": caption_height / cell_height,
             "font_size": caption_font_size(captions, panel_width, caption_height),
             "text_color": (CAPTION_COLOR_ON_LIGHT if sum(background) > 1.5
                            else CAPTION_COLOR_ON_DARK)}
    for index, ((vertices, faces), caption) in enumerate(zip(arrays, captions)):
        panel = _render_panel(window, camera, light_kit, vertices, faces, caption,
                              style, vtk)
        if panel.shape != (cell_height, panel_width, 3):
            raise UnavailableError(source, f"OpenGL rendered {panel.shape[1]}x"
                                           f"{panel.shape[0]} instead of {panel_width}x"
                                           f"{cell_height} pixels")
        row, col = divmod(index, cols)
        pixels[row * cell_height:(row + 1) * cell_height,
               col * panel_width:(col + 1) * panel_width] = panel


def _render_panel(window, camera, light_kit, vertices, faces, caption, style, vtk):
    """One panel (mesh above, caption strip below) as an (h, w, 3) uint8 array."""
    _, _, vtkFiltersCore, vtkRenderingCore, numpy_support = vtk
    scene = vtkRenderingCore.vtkRenderer()
    scene.SetViewport(0.0, style["caption_fraction"], 1.0, 1.0)
    scene.SetBackground(*style["background"])
    scene.SetActiveCamera(camera)
    scene.AutomaticLightCreationOff()
    light_kit.AddLightsToRenderer(scene)
    if len(faces):
        mapper = vtkRenderingCore.vtkPolyDataMapper()
        polydata = _polydata(vertices, faces, vtk)
        if style["flat"]:
            # no normals: the OpenGL mapper shades each triangle with its own plane
            mapper.SetInputData(polydata)
        else:
            normals = vtkFiltersCore.vtkPolyDataNormals()
            normals.SetInputData(polydata)
            normals.SplittingOff()
            normals.ConsistencyOff()  # extracted meshes are consistently wound
            normals.ComputeCellNormalsOff()
            mapper.SetInputConnection(normals.GetOutputPort())
        mapper.ScalarVisibilityOff()
        actor = vtkRenderingCore.vtkActor()
        actor.SetMapper(mapper)
        prop = actor.GetProperty()
        prop.SetColor(*MESH_COLOR)
        if style["flat"]:
            prop.SetInterpolationToFlat()
        else:
            prop.SetInterpolationToGouraud()
        if style["edges"]:
            prop.EdgeVisibilityOn()
            prop.SetEdgeColor(*EDGE_COLOR)
        scene.AddActor(actor)

    label = vtkRenderingCore.vtkRenderer()
    label.SetViewport(0.0, 0.0, 1.0, style["caption_fraction"])
    label.SetBackground(*style["background"])
    text = vtkRenderingCore.vtkTextActor()
    text.SetInput(caption)
    text_props = text.GetTextProperty()
    text_props.SetFontSize(style["font_size"])
    text_props.SetColor(*style["text_color"])
    text_props.SetJustificationToCentered()
    text_props.SetVerticalJustificationToCentered()
    text.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
    text.SetPosition(0.5, 0.5)
    label.AddViewProp(text)

    window.AddRenderer(scene)
    window.AddRenderer(label)
    try:
        window.Render()
        grab = vtkRenderingCore.vtkWindowToImageFilter()
        grab.SetInput(window)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOff()
        grab.ShouldRerenderOff()  # just rendered: drawing a million triangles twice costs
        grab.Update()
        image = grab.GetOutput()
        columns, lines, _ = image.GetDimensions()
        pixels = numpy_support.vtk_to_numpy(image.GetPointData().GetScalars())
        return pixels.reshape(lines, columns, 3)[::-1].copy()  # VTK's first row is the bottom
    finally:
        window.RemoveRenderer(scene)
        window.RemoveRenderer(label)


def write_png(pixels, path, *, force=False, colors=None) -> None:
    """Write an (h, w, 3) uint8 image to ``path`` atomically (temp file, then rename).

    ``colors`` (2 to 256) stores a palette PNG of that many colours instead of RGB: a
    single-coloured shaded mesh loses almost nothing and the file shrinks ~2x.

    Raises :class:`~mtiso.errors.OutputError` when ``path`` exists and not ``force``, or
    when it cannot be written; no partial file is ever left at ``path``.
    """
    if colors is not None and not 2 <= int(colors) <= 256:
        raise ValueError(f"colors must be 2 to 256, got {colors!r}")
    try:
        from PIL import Image
    except ImportError:
        raise UnavailableError(path, "writing PNG needs Pillow: pip install "
                                     "'mtiso[render]'") from None

    check_target(path, force=force)
    picture = Image.fromarray(pixels, "RGB")
    if colors is not None:
        picture = picture.quantize(int(colors))
    stream = io.BytesIO()
    picture.save(stream, format="PNG", optimize=colors is not None)
    write_atomic(path, stream.getvalue(), force=force)  # never replaces a non-regular file


def render_meshes(meshes, path, *, captions=None, view="iso", zoom=1.0, focus=None,
                  size=(1600, 800), flat=True, edges=False, background="white",
                  space=None, force=False):
    """Render meshes side by side with a shared camera into one PNG grid.

    Parameters are those of :func:`render_image`, plus:

    path : str or os.PathLike
        The PNG to write (atomically).
    force : bool
        Overwrite ``path`` if it exists (otherwise :class:`~mtiso.errors.OutputError`).

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)
        The image written.
    """
    path = os.fspath(path)
    if os.path.exists(path) and not force:
        raise OutputError(path, "exists (use --force to overwrite)")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):  # fail before the render, not after it
        raise OutputError(path, f"directory {directory} does not exist")
    pixels = render_image(meshes, captions=captions, view=view, zoom=zoom, focus=focus,
                          size=size, flat=flat, edges=edges, background=background,
                          space=space, source=path)
    write_png(pixels, path, force=force)
    return pixels
