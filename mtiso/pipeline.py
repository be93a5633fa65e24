"""The product's work from an input to its written outputs: load, world space, level,
extract, post-process, write and report, in the library so that every command, the
tests and batch scripts run the same steps.

    from mtiso import pipeline

    result = pipeline.run("brain.nii.gz", pipeline.Options(level=300, output="brain.ply",
                                                           report="brain.json"))
    result.surface, result.level, result.report

:func:`run` writes the mesh on a worker thread while the report (or the summary's volume
and area) is computed, stages every output in a temporary file and puts them all in
place only at the end, so a failure leaves nothing.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
import warnings
from concurrent import futures
from dataclasses import dataclass, field, replace

import numpy as np

from mtiso.errors import EmptySurfaceError, InputError, UnavailableError
from mtiso.extract import extract
from mtiso.io import export, load
from mtiso.stages import Stages
from mtiso.volume import to_space

# largest world coordinate (mm) whose cube, a volume, is still a float64
MEASURABLE = 1e100


class OptionError(ValueError):
    """An option value that cannot work with this input (e.g. smoothing that diverges),
    or two outputs that are one file: a usage error. ``option`` names the option
    (``"smooth"``), or is None when the combination of options is at fault."""

    def __init__(self, message, option=None):
        super().__init__(message)
        self.option = option


@dataclass
class Options:
    """What :func:`run` does.

    Attributes
    ----------
    level : float, "otsu" or None
        None: the volume's true level (phantoms), else Otsu's threshold.
    scheme, aux, close, inside
        As :func:`mtiso.extract`.
    space : {"ras", "lps", "voxel", None}
        World space of the vertices (None: the input's own; RAS for a GIfTI output,
        the space its readers take, see :func:`mtiso.io.export.encode_gifti`).
    load : dict
        Options of :func:`mtiso.load` (``volume_index``, ``shape``, ...).
    largest, smooth, decimate
        Post-processing: keep the largest component, Taubin passes, fraction removed.
    refine : bool
        Vertices at the tricubic reconstruction's crossings (:func:`mtiso.extract`).
    normals : bool
        Vertex normals from the data gradient (:func:`mtiso.extract`), written to PLY,
        OBJ and GLB; not with post-processing (it moves or drops the vertices).
    mask : str, optional
        A volume on the input's grid (loaded with ``load``): only the cells whose
        corners are all nonzero in it are meshed (:func:`mtiso.extract`).
    step_size : int
        Every ``step_size``-th voxel along each axis (:func:`mtiso.extract`).
    output, report : str, optional
        Mesh and report (JSON) paths; ``{level}`` is filled in once the level is known.
    build_report : bool
        Build the report even without a report file (``--json``).
    summary : bool
        Measure the volume and area for a summary line (``Result.measures``).
    ascii, force
        Text PLY/STL; replace existing files.
    argv : list of str, optional
        The command line recorded in the report.
    """

    level: object = None
    scheme: str = "6"
    aux: str = "linear"
    space: str | None = None
    close: bool = True
    inside: str = "above"
    load: dict = field(default_factory=dict)
    largest: bool = False
    smooth: int | None = None
    decimate: float | None = None
    normals: bool = False
    refine: bool = False
    mask: str | None = None
    step_size: int = 1
    output: str | None = None
    report: str | None = None
    build_report: bool = False
    summary: bool = False
    ascii: bool = False
    force: bool = False
    argv: list | None = None

    @property
    def postprocess(self) -> bool:
        return bool(self.largest or self.smooth or self.decimate)

    @property
    def with_report(self) -> bool:
        return self.report is not None or self.build_report

    def stage_count(self) -> int:
        """How many stages :func:`run` goes through (for ``[n/N]`` progress lines)."""
        return (2 + self.postprocess + (self.output is not None) + self.with_report)


@dataclass
class Result:
    """What :func:`run` produced."""

    volume: object  # mtiso.Volume, with its affine in the chosen space
    surface: object  # mtiso.Surface, post-processed
    level: float
    level_method: str  # "given", "otsu" or "phantom"
    timing: dict = field(default_factory=dict)  # seconds per stage
    output: str | None = None  # the paths written, {level} filled in
    report_path: str | None = None
    report: dict | None = None
    measures: tuple | None = None  # (volume, area) for the summary
    mask: dict | None = None  # the mask's file and how many cells it holds, for the report
    step_size: int = 1
    postprocess_steps: list = field(default_factory=list)  # as postprocess() records them


def load_volume(input, options: Options, stages: Stages | None = None):
    """Load ``input`` with ``options.load`` and map it to ``options.space``.

    Returns
    -------
    Volume
        With ``affine`` and ``space`` of the chosen world space.
    """
    stages = stages or Stages()
    with stages.stage("load", f"load {input}"):
        volume = to_space(load(input, **options.load), options.space)
    stages.detail(lambda: f"      shape {volume.shape}, dtype {volume.data.dtype}, spacing "
                          f"{tuple(round(s, 6) for s in volume.spacing)}, space {volume.space}")
    return volume


def load_mask(path, volume, options: Options):
    """The mask volume at ``path`` as a boolean array on ``volume``'s grid (nonzero: in).

    Raises
    ------
    InputError
        The file is not a volume mtiso reads, or not on the volume's grid (another
        shape, or an affine that differs by more than 1e-4 mm).
    """
    mask = to_space(load(path, **options.load), options.space)
    if mask.shape != volume.shape:
        raise InputError(path, f"mask has shape {mask.shape}, the volume {volume.shape}")
    if not np.allclose(mask.affine, volume.affine, rtol=0.0, atol=1e-4):
        raise InputError(path, "mask is not on the volume's grid: its affine differs "
                               "from the volume's")
    return mask.data != 0


def choose_level(volume, level) -> tuple[float, str]:
    """The iso-level to use and how it was chosen.

    ``level`` is a number, ``"otsu"``, or None: the volume's own default
    (``truth.level``, e.g. 0 for a phantom) if it has one, else Otsu's threshold.

    Returns
    -------
    level : float
    method : str
        ``"given"``, ``"otsu"`` or ``"phantom"``.

    Raises
    ------
    EmptySurfaceError
        The level is outside the data range.
    """
    from mtiso.analysis.levels import data_range, otsu_threshold

    low, high = data_range(volume.data, source=volume.source)
    if level is None and volume.truth is not None:
        value, method = float(volume.truth.level), "phantom"
    elif level is None or level == "otsu":
        value, method = otsu_threshold(volume.data, source=volume.source), "otsu"
    else:
        value, method = float(level), "given"
    if not low <= value <= high:
        raise EmptySurfaceError(volume.source, f"level {value:g} is outside the data range "
                                               f"[{low:g}, {high:g}]: empty surface")
    return value, method


def _check_normals(options):
    from mtiso.io.export import NORMAL_FORMATS, mesh_format

    if not options.normals:
        return
    if options.postprocess:
        raise OptionError("--normals does not apply with --largest, --smooth or --decimate "
                          "(they move or drop the vertices)")
    if options.output is not None and mesh_format(options.output) not in NORMAL_FORMATS:
        raise OptionError(f"--normals: {options.output!r} is a format without vertex normals; "
                          f"they are written to {', '.join(NORMAL_FORMATS)}")


def _gifti_space(options):
    """``options`` with the space of a GIfTI output: RAS when none is given (an LPS
    input's report and summary then say the space the file is in); a usage error for
    voxel, which GIfTI's millimetres cannot hold (LPS is turned into RAS on writing, as
    GLB is turned into glTF's frame)."""
    from mtiso.io.export import mesh_format

    if options.output is None or mesh_format(options.output) != "gii":
        return options
    if options.space is None:
        return replace(options, space="ras")
    if str(options.space).lower() == "voxel":
        raise OptionError(f"voxel: {options.output!r} is a GIfTI surface, in RAS "
                          f"millimetres; use ras or lps", "space")
    return options


def _warn_of_a_label_map(volume, level, inside, stages):
    from mtiso.analysis.levels import label_map_values

    count = label_map_values(volume.data, level)
    if count is not None:
        stages.warn(f"{volume.source}: level {level:g} is one of the {count} values of this "
                    f"integer volume: if it is a label map, this meshes label {level:g} together "
                    f"with every label {inside} it; --labels {level:g} meshes that label alone")


def extract_surface(volume, level: float, *, scheme="6", aux="linear", close=True,
                    inside="above", mask=None, step_size=1, normals=False, refine=False):
    """:func:`mtiso.extract` of ``volume``, refusing an empty surface.

    Raises
    ------
    EmptySurfaceError
        When no triangle results, or the triangles enclose nothing (level = maximum).
    InputError
        The volume is not one :func:`mtiso.extract` takes.
    """
    from mtiso.analysis.levels import encloses_nothing

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*empty surface.*", category=UserWarning)
        try:
            surface = extract(volume, level, scheme=scheme, aux=aux, close=close, inside=inside,
                              mask=mask, step_size=step_size, normals=normals,
                              refine=refine)
        except ValueError as err:
            raise InputError(volume.source, str(err)) from None
    if surface.is_empty and not surface.inside_points:
        raise EmptySurfaceError(volume.source, f"empty surface at level {level:g} "
                                               f"(nothing inside the volume at that level)")
    if surface.is_empty or encloses_nothing(surface):  # level = the data's maximum
        raise EmptySurfaceError(volume.source, f"empty surface at level {level:g}: the "
                                               f"points at that level enclose no volume (a "
                                               f"level below the maximum?)")
    return surface


def check_measurable(volume):
    """Refuse a volume whose world coordinates (padding for ``close`` included) reach
    :data:`MEASURABLE`, before the work: its mesh's volume and area would overflow.

    Raises
    ------
    InputError
    """
    corners = np.array(np.meshgrid(*[[-1, n] for n in volume.shape], indexing="ij"))
    with np.errstate(over="ignore", invalid="ignore"):
        world = volume.affine[:3, :3] @ corners.reshape(3, -1) + volume.affine[:3, 3:4]
        largest = float(np.abs(world).max())  # NaN when any is NaN
    if not largest < MEASURABLE:
        raise InputError(volume.source, f"world coordinates up to {largest:.3g} mm: too large "
                                        f"to measure (volume and area overflow); check the "
                                        f"affine or --spacing")


def check_distinct(outputs, inputs=()):
    """Refuse two outputs of one run, or an output and an input, that are the same file
    (also through symbolic links, hard links and relative paths).

    Parameters
    ----------
    outputs : list of (option, path)
        Paths not given are None.
    inputs : list of str
        Input paths (phantom specs are skipped).

    Raises
    ------
    OptionError
    """
    named = ([("the input", p) for p in inputs if not str(p).startswith("phantom:")]
             + [(name, path) for name, path in outputs if path is not None])
    for i, (name, path) in enumerate(named):
        for other_name, other in named[:i]:
            if name != "the input" and _same_file(path, other):
                raise OptionError(f"{name} {str(path)!r} is the same file as "
                                  f"{other_name} {str(other)!r}: give different paths")


def _same_file(a, b) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist yet
        return False


def postprocess(surface, options: Options, stages: Stages | None = None):
    """The largest component, smoothing and decimation that ``options`` asks for, each
    keeping the mesh as closed and manifold as it was.

    After each step the mesh is checked as a reader that merges vertices at equal
    positions sees it (:func:`mtiso.analysis.meshops.damage`); decimation keeps the
    faces near what it would break as they are
    (:func:`mtiso.analysis.meshops.decimate_keeping_topology`). A step that still breaks
    it is not applied, and told to ``stages`` as a warning (as is a decimation that
    falls short of its target by more than 5 %).

    Returns
    -------
    surface : Surface
    steps : list of dict
        One per step asked for, in order: ``step``, its parameters, ``faces_before``,
        ``faces_after``, ``applied`` (False: it would have broken the mesh), and
        ``warning`` when there is one.

    Raises
    ------
    OptionError
        Smoothing diverges (``option="smooth"``).
    """
    from mtiso.analysis import meshops

    stages = stages or Stages()
    steps = []
    names = [name for name, on in (("largest", options.largest), ("smooth", options.smooth),
                                   ("decimate", options.decimate)) if on]
    with stages.stage("postprocess", f"{', '.join(names)}"):
        topology = meshops.topology(surface)
        for name in names:
            record = _parameters(name, options, topology, meshops)
            for candidate, extra in _candidates(name, surface, options, meshops):
                after = meshops.topology(candidate)
                problems = meshops.damage(topology, after, same_shape=name != "largest")
                if not problems:
                    break
            record.update(faces_before=len(surface.faces), applied=not problems)
            if problems:
                record["warning"] = (f"--{name} not applied: it would leave "
                                     f"{', '.join(problems)}")
            else:
                record.update(extra)
                surface, topology = candidate, after
            record["faces_after"] = len(surface.faces)
            if name == "largest":
                record["components_after"] = topology["components"]
            if name == "decimate" and not problems:
                achieved = 1.0 - record["faces_after"] / record["faces_before"]
                record["achieved_reduction"] = achieved
                if achieved < options.decimate - 0.05:
                    record["warning"] = (
                        f"--decimate removed {achieved:.0%} of the triangles, not "
                        f"{options.decimate:.0%}: it keeps {record['kept_faces']} faces as "
                        f"they were, where decimating broke the mesh (closed, manifold)")
            if "warning" in record:
                stages.warn(record["warning"])
            steps.append(record)
    stages.detail(f"      now {len(surface.vertices)} vertices, {len(surface.faces)} triangles")
    return surface, steps


def _parameters(name, options, topology, meshops) -> dict:
    """What the report records of one step before it runs."""
    if name == "largest":
        return {"step": "largest", "components_before": topology["components"]}
    if name == "smooth":
        return {"step": "smooth", "method": "taubin", "iterations": options.smooth,
                "lambda": meshops.TAUBIN_LAMBDA, "mu": -meshops.TAUBIN_NU}
    return {"step": "decimate", "method": "quadric (fast-simplification)",
            "reduction": options.decimate}


def _candidates(name, surface, options, meshops):
    """The meshes one step may give, best first, each with what to record if taken."""
    if name == "largest":
        yield meshops.largest_component(surface), {}
    elif name == "smooth":
        try:
            smoothed = meshops.smooth_taubin(surface, iterations=options.smooth)
        except ValueError as err:
            raise OptionError(str(err), "smooth") from None
        yield smoothed, {}
    else:
        decimated, details = meshops.decimate_keeping_topology(surface,
                                                               reduction=options.decimate)
        yield decimated, {"aggressiveness": meshops.DECIMATE_AGGRESSIVENESS,
                          "rounds": details["rounds"], "kept_faces": details["kept_faces"]}


def run(input, options: Options, on_stage=None) -> Result:
    """Load ``input``, choose the level, extract, post-process, write and report.

    Parameters
    ----------
    input : str or list of str
        A path, DICOM folder (or list of DICOM files) or ``phantom:`` spec.
    options : Options
    on_stage : callable, optional
        Told of each stage (see :class:`Stages`), for progress display.

    Returns
    -------
    Result
        ``timing`` has seconds per stage (``load``, ``level``, ``extract``, ...); the
        report's ``timing`` also has ``write`` and ``total``.

    Raises
    ------
    MtisoError
        Input, empty surface, output or missing component problems; nothing is written.
    OptionError
        See :func:`postprocess` and :func:`check_distinct` (a ``{level}`` template that
        makes the mesh and the report one file); normals for a format without them, or
        voxel space for a GIfTI output.
    """
    started = time.perf_counter()
    stages = Stages(on_stage)
    output, report_path, force = options.output, options.report, options.force
    _check_normals(options)
    options = _gifti_space(options)
    for path in (output, report_path):
        if path is not None and "{level}" not in path:
            export.check_output(path, force=force)
    volume = load_volume(input, options, stages)
    check_measurable(volume)
    mask = None if options.mask is None else load_mask(options.mask, volume, options)
    start = time.perf_counter()
    level, method = choose_level(volume, options.level)
    if method == "given":
        _warn_of_a_label_map(volume, level, options.inside, stages)
    stages.timing["level"] = time.perf_counter() - start
    with stages.stage("extract", f"extract level {level:g} ({method}), scheme {options.scheme}, "
                                 f"aux {options.aux}, space {volume.space}"
                                 + (", refined" if options.refine else "")
                                 + (f", step size {options.step_size}"
                                    if options.step_size > 1 else "")):
        surface = extract_surface(volume, level, scheme=options.scheme, aux=options.aux,
                                  close=options.close, inside=options.inside, mask=mask,
                                  step_size=options.step_size, normals=options.normals,
                                  refine=options.refine)
    stages.detail(f"      {len(surface.vertices)} vertices, {len(surface.faces)} triangles")
    result = Result(volume, surface, level, method, dict(stages.timing),
                    step_size=options.step_size)
    if mask is not None:
        result.mask = {"file": options.mask, "points": int(mask.size),
                       "points_in_mask": int(np.count_nonzero(mask))}
    if options.postprocess:
        surface, result.postprocess_steps = postprocess(surface, options, stages)
        result.surface = surface
    if "{level}" in (output or "") + (report_path or ""):
        output, report_path = (path and path.replace("{level}", f"{level:g}")
                               for path in (output, report_path))
        check_distinct([("-o", output), ("--report", report_path)], [input])
        for path in (output, report_path):
            if path is not None:
                export.check_output(path, force=force)
    result.output, result.report_path = output, report_path
    for path in (output, report_path):
        if path is not None:
            export.make_folder(path)  # missing folders are made once the surface exists
    _write(result, options, stages, started)
    result.timing = dict(stages.timing)
    return result


def _write(result, options, stages, started):
    """The mesh (on a worker thread while the report or summary is measured) and the
    report, staged, then all put in place."""
    output, report_path, surface = result.output, result.report_path, result.surface
    writing = None
    staged = []  # outputs in temporary files, put in place only once all are written
    try:
        if output is not None:
            mesh_options = dict(ascii=options.ascii, force=options.force,
                                space=result.volume.space)
            if options.with_report or options.summary:  # measured during the write
                writing = stages.background("write", f"write {output}", export.stage_mesh,
                                            surface, output, **mesh_options)
            else:
                with stages.stage("write", f"write {output}"):
                    staged.append(export.stage_mesh(surface, output, **mesh_options))
        try:
            if options.with_report:
                with stages.stage("report", "report"):
                    result.report = _report(result, dict(stages.timing), options.argv)
            elif options.summary:
                result.measures = surface.measures()
        finally:
            if writing is not None:  # an error in the report must not leave it half written
                futures.wait([writing])
                if writing.exception() is None:
                    staged.append(writing.result())
        if writing is not None:
            writing.result()  # raises the write's error
        report = result.report
        if report is not None:
            if "write" in stages.timing:
                report["timing"]["write"] = stages.timing["write"]
            report["timing"]["total"] = time.perf_counter() - started
            if output is not None:
                report.setdefault("output", output)
            if report_path is not None:
                text = json.dumps(report, indent=2, default=json_default) + "\n"
                staged.append(export.stage(report_path, text.encode(), force=options.force))
        for pending in sorted(staged, key=lambda s: s.how != "stream"):
            pending.commit()  # streams first: a FIFO without a reader fails before any file
    finally:
        for pending in staged:  # a step failed: no temporary file of this input is left
            pending.discard()


def _report(result, timing, argv):
    try:
        from mtiso.analysis.report import build_report
    except ImportError as err:
        raise UnavailableError("--report",
                               f"the report builder is not available ({err})") from None
    report = build_report(result.volume, result.surface, level=result.level,
                          level_method=result.level_method, timing=timing, argv=argv,
                          postprocess=result.postprocess_steps)
    report.setdefault("space", result.volume.space)
    if result.mask is not None:
        report["mask"] = result.mask
    report["step_size"] = result.step_size
    return report


def json_default(value):
    """``json.dumps`` ``default`` for numpy scalars and arrays in a report."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


# what a report of a chunked extraction leaves out, and why (mtiso.chunked counts the
# topology slab by slab; these need the whole mesh or the whole volume at once)
CHUNKED_NOT_COMPUTED = {
    "components": "needs the whole mesh", "euler_characteristic": "needs the components",
    "nonmanifold_vertices": "needs each vertex's whole fan of faces",
    "duplicate_vertices": "0 by construction: coinciding crossings are one vertex",
    "estimate": "needs the whole mesh and the volume's reconstruction",
    "normals": "needs the whole mesh", "quality": "needs the whole mesh",
}


def run_chunked(input, options: Options, *, block=None, scheduler=None, on_stage=None,
                on_block=None) -> dict:
    """:func:`run` for a volume bigger than memory: :func:`mtiso.chunked.extract_chunked`
    a slab of ``block`` cell layers at a time, the mesh written by the slabs in place,
    then the report (:data:`CHUNKED_NOT_COMPUTED` says what it leaves out).

    ``options``: level (a number), scheme, aux, close, inside, space, ``load``'s
    ``volume_index``, output (binary .ply or .stl), report, force, argv; ``scheduler``:
    the address of a dask.distributed scheduler (default: dask's threaded scheduler);
    ``on_block(done, total)`` after each task of the two passes.

    Returns the report (a dict), also written to ``options.report`` if given.

    Raises
    ------
    OptionError
        Options that do not apply to a chunked extraction.
    MtisoError
        As :func:`run`; nothing is written.
    """
    from mtiso.chunked import DEFAULT_BLOCK, _extract_chunked
    from mtiso.io.sources import open_source
    from mtiso.volume import space_change

    started = time.perf_counter()
    stages = Stages(on_stage)
    if not isinstance(options.level, (int, float)):
        raise OptionError("a chunked extraction (--block) needs a numeric --level: Otsu's "
                          "threshold would read the whole volume first", "level")
    output, report_path, force = options.output, options.report, options.force
    if output is not None and os.path.splitext(output)[1].lower() not in (".ply", ".stl"):
        raise OptionError(f"a chunked extraction (--block) writes binary .ply or .stl, not "
                          f"{output!r}", "output")
    for path in (output, report_path):
        if path is not None:
            export.check_output(path, force=force)
    with stages.stage("load", f"open {input}"):
        source = open_source(input, level=options.load.get("resolution"),
                             volume_index=options.load.get("volume_index"))
    affine, space = source.affine, source.space
    if options.space is not None:
        change, space = space_change(affine, source.space, options.space)
        affine = affine if change is None else change @ affine
    client = None
    if scheduler is not None:
        client = _client(scheduler)
    level = float(options.level)
    for path in (output, report_path):
        if path is not None:
            export.make_folder(path)
    sink = None
    staged = []
    try:
        with stages.stage("extract", f"extract level {level:g} (given), scheme "
                                     f"{options.scheme}, aux {options.aux}, space {space}, "
                                     f"blocks of {block or DEFAULT_BLOCK} layers"):
            result, sink = _extract_chunked(
                source, level, scheme=options.scheme, aux=options.aux, affine=affine,
                close=options.close, inside=options.inside, block=block, output=output,
                force=force, space=space, client=client, workers=None, threads_per_task=None,
                progress=on_block, topology=report_path is not None or options.build_report,
                gather=False)
        report = _chunked_report(source, result, level, options, space, affine, block,
                                 scheduler, dict(stages.timing), started)
        if report_path is not None:
            text = json.dumps(report, indent=2, default=json_default) + "\n"
            staged.append(export.stage(report_path, text.encode(), force=force))
        if sink is not None:
            sink.commit()
            sink = None
        for pending in staged:
            pending.commit()
    finally:
        if sink is not None:
            sink.discard()
        for pending in staged:
            pending.discard()
        if client is not None:
            client.close()
    return report


def _client(address):
    """A dask.distributed Client of the scheduler at ``address``."""
    try:
        from distributed import Client
    except ImportError:
        raise UnavailableError("--scheduler", "dask.distributed is not installed: "
                                              "pip install 'mtiso[scale]'") from None
    try:
        return Client(address, timeout=30)
    except (OSError, TimeoutError) as err:
        raise InputError(address, f"no dask scheduler answers there ({err})") from None


def _chunked_report(source, result, level, options, space, affine, block, scheduler, timing,
                    started):
    """The report of a chunked extraction: what :func:`run`'s has that can be computed
    slab by slab."""
    from mtiso import __version__
    from mtiso.chunked import DEFAULT_BLOCK
    from mtiso.schemes import canonical_scheme

    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    voxel = abs(float(np.linalg.det(affine[:3, :3])))
    low, high = result.bounds
    return {
        "input": {"source": source.path, "format": source.format,
                  "shape": list(source.shape), "dtype": str(np.dtype(source.dtype)),
                  "spacing": [float(s) for s in spacing], "space": space,
                  "chunks": None if source.chunks is None else list(source.chunks)},
        "level": level, "level_method": "given", "scheme": canonical_scheme(options.scheme),
        "aux": options.aux, "closed": bool(options.close), "refined": False,
        "inside": options.inside, "postprocess": [],
        "mesh": {"vertices": result.vertices, "faces": result.faces, **(result.mesh or {})},
        "volume": result.volume, "area": result.area,
        "voxel_volume": result.inside_points * voxel,
        "bounds": {"min": list(low), "max": list(high)},
        "chunked": {"block": block or DEFAULT_BLOCK, "slabs": result.slabs,
                    "scheduler": scheduler or "threads"},
        "not_computed": CHUNKED_NOT_COMPUTED,
        "timing": {**timing, **result.timing, "total": time.perf_counter() - started},
        "mtiso_version": __version__,
        "command_line": shlex.join(sys.argv if options.argv is None else options.argv),
        "space": space,
        "output": options.output,
    }

