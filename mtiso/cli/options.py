"""Options shared by the commands that extract a surface, progress lines, and the error
boundary.

Commands that turn an input into a surface (``extract``, ``compare``, ``render``)
declare the same options once with :func:`extraction_options` and run the library's
pipeline (:mod:`mtiso.pipeline`) with them::

    @click.command()
    @click.argument("input")
    @extraction_options
    @handle_errors
    def render(input, opts):
        result = pipeline.run(input, opts.pipeline(), on_stage=Progress(2).show)
        result.volume, result.surface, result.level, result.level_method

Library errors (:class:`mtiso.errors.MtisoError`) become ``Error: <file>: <problem>``
on stderr and the exit code of :func:`mtiso.cli.exitcodes.code_for` only in
:func:`handle_errors`.
"""

from __future__ import annotations

import functools
import math
import os
import signal
import string
import sys
import threading
from dataclasses import dataclass, field, fields

import click

from mtiso.cli import exitcodes
from mtiso.errors import Interrupted, MtisoError
from mtiso.stages import Stages
from mtiso.schemes import AUX, SCHEMES, canonical_scheme

SPACE_CHOICES = ("ras", "lps", "voxel")


class Command(click.Command):
    """A click command that refuses an option given twice (``-l 30 -l 80``) unless it
    collects values (``multiple``, ``count``) or is a plain flag, where a repeat means
    the same."""

    def parse_args(self, ctx, args):
        if ctx.resilient_parsing:  # shell completion: nothing to refuse
            return super().parse_args(ctx, args)
        _, _, order = self.make_parser(ctx).parse_args(args=list(args))
        seen = set()
        for param in order:
            repeatable = (param.multiple or getattr(param, "count", False)
                          or (getattr(param, "is_flag", False) and not param.secondary_opts))
            if param in seen and not repeatable:
                names = " / ".join(repr(name) for name in param.opts + param.secondary_opts)
                what = "a switch" if getattr(param, "is_flag", False) else "one value"
                raise click.UsageError(f"Option {names} is given more than once (it takes "
                                       f"{what}).", ctx)
            seen.add(param)
        return super().parse_args(ctx, args)


def _scheme_aliases() -> str:
    return ", ".join(f"{alias} = {s.name}" for s in SCHEMES.values() for alias in s.aliases)


class SchemeType(click.ParamType):
    """A scheme name of :data:`mtiso.SCHEMES`; an alias (``5``, ``24b``) gives its name."""

    name = "scheme"

    def get_metavar(self, param, ctx=None):
        return "[" + "|".join(SCHEMES) + "]"

    def convert(self, value, param, ctx):
        try:
            return canonical_scheme(value)
        except ValueError:
            self.fail(f"{value!r} is not a scheme: choose one of {', '.join(SCHEMES)} "
                      f"(aliases {_scheme_aliases()})", param, ctx)


def scheme_list_option(ctx, param, value):
    """click callback: comma-separated scheme names or aliases as a tuple of canonical
    names (None stays None); a usage error for an unknown one or an empty list."""
    if value is None:
        return None
    names = [part.strip() for part in str(value).split(",") if part.strip()]
    if not names:
        raise click.BadParameter(f"{value!r}: give a comma list of schemes")
    schemes = []
    for name in names:
        try:
            schemes.append(canonical_scheme(name))
        except ValueError:
            raise click.BadParameter(f"{name!r} is not a scheme: choose from "
                                     f"{', '.join(SCHEMES)} (aliases {_scheme_aliases()})"
                                     ) from None
    return tuple(schemes)


TEMPLATE_FIELDS = ("stem", "scheme", "level")


def check_template(template, param_hint):
    """Usage error unless every ``{...}`` in ``template`` is one of :data:`TEMPLATE_FIELDS`
    as it is (no attribute, index, conversion or format: ``str.format`` would run them)."""
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as err:
        raise click.BadParameter(f"{template!r}: {err} (write {{{{ and }}}} for braces)",
                                 param_hint=param_hint) from None
    for _, name, spec, conversion in parts:
        if name is not None and (name not in TEMPLATE_FIELDS or spec or conversion):
            shown = "{" + name + (f"!{conversion}" if conversion else "") + (
                f":{spec}" if spec else "") + "}"
            raise click.BadParameter(
                f"{template!r}: {shown} is not a field; use "
                f"{', '.join('{' + f + '}' for f in TEMPLATE_FIELDS)}", param_hint=param_hint)


def check_suffix(path, suffixes, param_hint, what):
    """Usage error when ``path`` does not end in one of ``suffixes`` (e.g. ``-o x.vtk``)."""
    suffix = os.path.splitext(str(path))[1].lower()
    if suffix not in suffixes:
        raise click.BadParameter(f"{str(path)!r}: unknown {what} format "
                                 f"{suffix or '(no suffix)'!r}; use {', '.join(suffixes)}",
                                 param_hint=param_hint)


def check_distinct(outputs, inputs=()):
    """Usage error when two outputs of one command, or an output and an input, are the
    same file (see :func:`mtiso.pipeline.check_distinct`)."""
    from mtiso import pipeline  # here: `mtiso --help` imports every command

    try:
        pipeline.check_distinct(outputs, inputs)
    except pipeline.OptionError as err:
        raise click.UsageError(str(err)) from None


class LevelType(click.ParamType):
    """An iso-level: a number, or ``otsu``."""

    name = "NUMBER|otsu"

    def convert(self, value, param, ctx):
        if isinstance(value, (int, float)):
            return float(value)
        text = str(value).strip().lower()
        if text == "otsu":
            return "otsu"
        try:
            number = float(text)
        except ValueError:
            self.fail(f"{value!r} is neither a number nor 'otsu'", param, ctx)
        if number != number or number in (float("inf"), float("-inf")):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


class TripleType(click.ParamType):
    """Three numbers written ``AxBxC`` or ``A,B,C``; one number means all three."""

    def __init__(self, kind=float, positive=False):
        self.kind = kind
        self.positive = positive
        self.name = "AxBxC"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        parts = str(value).replace(",", "x").split("x")
        try:
            numbers = tuple(self.kind(p) for p in parts)
        except ValueError:
            self.fail(f"{value!r} is not three numbers like 1x1x2 or 1,1,2", param, ctx)
        if len(numbers) == 1:
            numbers = numbers * 3
        if len(numbers) != 3:
            self.fail(f"{value!r} does not have 3 values", param, ctx)
        if not all(math.isfinite(n) for n in numbers):
            self.fail(f"{value!r} is not finite", param, ctx)
        if self.positive and min(numbers) <= 0:
            self.fail(f"{value!r} must be positive", param, ctx)
        return numbers


class FiniteFloatRange(click.FloatRange):
    """A :class:`click.FloatRange` that also refuses NaN (no bound compares with it) and inf."""

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


def _loader_option():
    """A field that is an option of :func:`mtiso.load`."""
    return field(default=None, metadata={"loader": True})


@dataclass
class ExtractionOptions:
    """The values of the shared options (see :func:`extraction_options`)."""

    level: object = None  # float, "otsu", or None (the input's default level, else otsu)
    scheme: str = "6"
    aux: str = "linear"
    space: str | None = None  # ras | lps | voxel; None = the input's own space
    close: bool = True
    inside: str = "above"
    volume_index: int | None = _loader_option()
    resolution: int | None = _loader_option()
    series: str | None = _loader_option()
    resample: bool | None = _loader_option()
    shape: tuple | None = _loader_option()
    dtype: str | None = _loader_option()
    spacing: tuple | None = _loader_option()
    origin: tuple | None = _loader_option()
    byte_order: str | None = _loader_option()
    header_bytes: int | None = _loader_option()
    order: str | None = _loader_option()
    quiet: bool = False
    verbose: bool = False

    def load_options(self) -> dict:
        """The loader keyword arguments that were given (for :func:`mtiso.io.load`)."""
        return {n: getattr(self, n) for n in LOADER_FIELDS if getattr(self, n) is not None}

    def pipeline(self, **options):
        """The :class:`mtiso.pipeline.Options` of these values and ``options``."""
        from mtiso import pipeline

        return pipeline.Options(level=self.level, scheme=self.scheme, aux=self.aux,
                                space=self.space, close=self.close, inside=self.inside,
                                load=self.load_options(),
                                **options)


OPTION_NAMES = tuple(f.name for f in fields(ExtractionOptions))
# the options of mtiso.load (mtiso.io.registry.LOAD_OPTIONS; tests/test_cli.py checks it)
LOADER_FIELDS = tuple(f.name for f in fields(ExtractionOptions) if f.metadata.get("loader"))

# the click option of each ExtractionOptions field, by name, in the order of the fields
_OPTIONS = {
    "level": click.option(
        "-l", "--level", type=LevelType(), default=None, metavar="NUMBER|otsu",
        help="Iso-level: a number or 'otsu' (default: the phantom's level, else Otsu's "
             "threshold)."),
    "scheme": click.option(
        "-s", "--scheme", type=SchemeType(), default="6", show_default=True,
        help=f"Tetrahedronization scheme (aliases {_scheme_aliases()}; see 'mtiso schemes')."),
    "aux": click.option(
        "--aux", type=click.Choice(AUX), default="linear", show_default=True,
        help="Values at auxiliary points."),
    "space": click.option(
        "--space", type=click.Choice(SPACE_CHOICES), default=None,
        help="World space of the vertices (mm): default ras for NIfTI, lps for DICOM, "
             "spacing*index+origin for raw/npy; voxel = index space."),
    "close": click.option(
        "--close/--no-close", default=True, show_default=True,
        help="Close the surface where it leaves the volume."),
    "inside": click.option(
        "--inside", type=click.Choice(["above", "below"]), default="above", show_default=True,
        help="Inside is value >= level (above) or <= level (below: negative maps, CT air)."),
    "volume_index": click.option(
        "--volume-index", type=click.IntRange(min=0), default=None, metavar="N",
        help="Which volume of a 4D input (0-based)."),
    "resolution": click.option(
        "--resolution", type=click.IntRange(min=0), default=None, metavar="N",
        help="OME-Zarr: which resolution level (0, the default, is the finest)."),
    "series": click.option(
        "--series", default=None, metavar="UID",
        help="Which DICOM series, when the folder holds several."),
    "resample": click.option(
        "--resample", is_flag=True, default=None,
        help="DICOM: read a gantry-tilted stack under its sheared affine and resample "
             "uneven slice steps (linear) instead of refusing them."),
    "shape": click.option(
        "--shape", type=TripleType(int, positive=True), default=None, metavar="AxBxC",
        help="Raw input: shape, e.g. 256x256x128."),
    "dtype": click.option(
        "--dtype", default=None, metavar="TYPE",
        help="Raw input: voxel type (uint8, int16, uint16, float32, ...)."),
    "spacing": click.option(
        "--spacing", type=TripleType(float, positive=True), default=None, metavar="AxBxC",
        help="Raw/npy input: voxel size in mm (e.g. 1x1x2)."),
    "origin": click.option(
        "--origin", type=TripleType(float), default=None, metavar="X,Y,Z",
        help="Raw/npy input: world position of voxel 0,0,0 in mm."),
    "byte_order": click.option(
        "--byte-order", type=click.Choice(("little", "big")), default=None,
        help="Raw input: byte order [default: little]."),
    "header_bytes": click.option(
        "--header-bytes", type=click.IntRange(min=0), default=None, metavar="N",
        help="Raw input: bytes to skip at the start [default: 0]."),
    "order": click.option(
        "--order", type=click.Choice(("C", "F")), default=None,
        help="Raw input: C (last axis fastest) or F (first axis fastest) [default: C]."),
    "quiet": click.option("-q", "--quiet", is_flag=True, help="No progress or summary on stderr."),
    "verbose": click.option("-v", "--verbose", is_flag=True, help="More detail on stderr."),
}
if tuple(_OPTIONS) != OPTION_NAMES:
    raise RuntimeError(f"the shared options {tuple(_OPTIONS)} are not the fields {OPTION_NAMES}")


# the subset that only says how to read the input (for commands like ``info``)
_LOADER_OPTION_NAMES = ("space", *LOADER_FIELDS)


def _collecting(command, options, names):
    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        values = {name: kwargs.pop(name) for name in names}
        return command(*args, opts=ExtractionOptions(**values), **kwargs)

    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def loader_options(command):
    """Decorator: add only the options that say how to read the input (and ``--space``).

    The command receives them as ``opts`` (an :class:`ExtractionOptions`, other
    fields at their defaults).
    """
    chosen = [_OPTIONS[name] for name in _LOADER_OPTION_NAMES]
    return _collecting(command, chosen, _LOADER_OPTION_NAMES)


def extraction_options(command):
    """Decorator: add the shared extraction options to a click command.

    The command receives them as one keyword argument ``opts``
    (an :class:`ExtractionOptions`) instead of one argument per option.
    """

    return _collecting(command, list(_OPTIONS.values()), OPTION_NAMES)


def describe_error(err, params=None) -> tuple:
    """(one-line message, exit code) of a library error or a MemoryError (what did not
    fit, and what helps, from the command's ``params``: by default the current ones)."""
    if isinstance(err, MemoryError):
        from mtiso.io.sizes import out_of_memory

        if params is None:
            params = click.get_current_context().params
        return out_of_memory(err, params), exitcodes.code_for(err)
    return str(err), exitcodes.code_for(err)


def handle_errors(command):
    """Decorator: turn library errors into ``Error: <file>: <problem>`` and an exit code,
    and SIGINT, SIGTERM and SIGHUP into ``Error: interrupted`` (exit 128 + signal
    number) with every output of the run removed (SIGKILL cannot be caught)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        previous = _catch_signals()
        try:
            return command(*args, **kwargs)
        except (MtisoError, MemoryError) as err:
            message, code = describe_error(err)
            click.echo(f"Error: {message}", err=True)
            sys.exit(code)
        except KeyboardInterrupt as err:
            _stop(err, previous)
        except SystemError as err:
            # a signal handled inside a numba dispatcher call can surface wrapped
            if isinstance(err.__cause__, KeyboardInterrupt):
                _stop(err.__cause__, previous)
            raise
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    return wrapper


_CAUGHT_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                        if hasattr(signal, name))


def _catch_signals() -> dict:
    """Raise :class:`Interrupted` on SIGINT, SIGTERM and SIGHUP, after stopping the
    writes in progress; signals that are ignored (``nohup``) stay ignored. Returns
    the handlers to restore."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    from mtiso.io.export import cancel_writes

    def on_signal(signum, frame):
        # the flag stays set even where numba swallows the exception raised here (a
        # signal handled inside its type dispatch): the next write or commit raises
        cancel_writes(signum=signum)
        raise Interrupted(signum)

    previous = {}
    for signum in _CAUGHT_SIGNALS:
        handler = signal.getsignal(signum)
        if handler in (signal.SIG_DFL, signal.default_int_handler):
            previous[signum] = signal.signal(signum, on_signal)
    return previous


def _stop(err, caught):
    """Remove this run's outputs in progress, say so in one line, exit 128 + signal.

    ``caught``: the signals whose handler :func:`_catch_signals` set (ignored now, so
    that a second Ctrl-C does not break the clean-up; the caller restores them)."""
    from mtiso.io.export import cancel_writes, resume_writes

    for signum in caught:
        signal.signal(signum, signal.SIG_IGN)
    signum = getattr(err, "signum", signal.SIGINT)
    if cancel_writes(wait=10.0, signum=signum):  # other threads stop at their next piece
        resume_writes()
    name = "interrupted" if signum == signal.SIGINT else \
        f"terminated by {signal.Signals(signum).name}"
    try:
        click.echo(f"Error: {name}", err=True)
    except OSError:  # SIGHUP: the terminal may be gone
        pass
    sys.exit(exitcodes.SIGNALLED + signum)


_COMPILED = {"kernels": "the marching kernels", "analysis": "the report's functions"}


class Progress(Stages):
    """Stage lines on stderr (``[1/3] load brain.nii``) and the time of each stage.

    Stage lines appear when stderr is a terminal or with ``verbose``, so that logs of
    batch runs hold only the summary and, on failure, the one ``Error:`` line;
    ``quiet`` silences everything but errors and warnings (a post-processing step that
    did not do what was asked). :meth:`show` is the ``on_stage`` of
    :func:`mtiso.pipeline.run`.
    """

    def __init__(self, stages: int, *, quiet=False, verbose=False, bar=None):
        super().__init__(self.show)
        self.stages = stages
        self.quiet = quiet
        self.verbose = verbose and not quiet
        # under a bar over several inputs (see mtiso.cli.extract) stage lines would only
        # scroll it away: the summary and warnings are written above it
        self.live = not quiet and bar is None and (verbose or sys.stderr.isatty())
        self.bar = bar
        self.done = 0
        if not quiet and sys.stderr.isatty():
            from mtiso.kernels import on_first_compile

            on_first_compile(self._compiling)

    def _echo(self, message):
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        else:
            click.echo(message, err=True)

    def _compiling(self, module):
        what = _COMPILED.get(module.split(".")[1], "mtiso's numba functions")
        self._echo(f"      compiling {what} (once: later runs load them from numba's cache)")

    def note(self, message: str):
        """A message shown unless quiet (the summary)."""
        if not self.quiet:
            self._echo(message)

    def show(self, event, key, value):
        if event == "begin":
            self.done += 1
            if self.live:
                self._echo(f"[{self.done}/{self.stages}] {value}")
        elif event == "end":
            self.detail(f"      {key}: {value:.3f} s")
        elif event == "warning":  # even when quiet: the output is not what was asked
            self._echo(f"Warning: {value}")
        elif self.verbose:
            self._echo(value() if callable(value) else value)


def refuse_options(ctx, names, mode):
    """A usage error for the first of the options ``names`` given on the command line
    (``Option '--smooth' does not apply with --block.``), for a mode (``--labels``,
    ``--block``) that has no use for them."""
    for name in names:
        if ctx.get_parameter_source(name) not in (None, click.core.ParameterSource.DEFAULT):
            option = next(p for p in ctx.command.params if p.name == name).opts[-1]
            raise click.UsageError(f"Option '{option}' does not apply with {mode}.")
