"""Exit codes of the mtiso command, documented here and only here.

README.md and ``mtiso --help`` list the same table; :func:`code_for` maps the library's
exceptions to them.
"""

from mtiso.errors import EmptySurfaceError, InputError, OutputError, UnavailableError

OK = 0
FAILURE = 1  # an unexpected internal error (a bug: please report it)
USAGE = 2  # bad command line or option value (click's own code)
INPUT = 3  # input missing, unreadable, corrupt or not a volume
EMPTY = 4  # the surface is empty (level outside the data range, nothing inside)
OUTPUT = 5  # output exists (without --force), or cannot be written
UNAVAILABLE = 6  # an optional component is missing (e.g. no OpenGL for render)
SIGNALLED = 128  # + the signal number: stopped by SIGINT (130), SIGTERM (143), SIGHUP (129)

TABLE = (
    (OK, "success"),
    (FAILURE, "internal error"),
    (USAGE, "usage error: bad command line or option value"),
    (INPUT, "input missing, unreadable, corrupt or not a volume"),
    (EMPTY, "empty surface: nothing at or above the level"),
    (OUTPUT, "output exists (use --force) or cannot be written"),
    (UNAVAILABLE, "optional component unavailable (missing package or OpenGL)"),
    (f"{SIGNALLED}+N", "stopped by signal N (130 Ctrl-C, 143 SIGTERM), outputs removed"),
)


def help_text() -> str:
    return "\b\nExit codes:\n" + "\n".join(f"  {code}  {text}" for code, text in TABLE)


# exception class -> exit code, the one place they are paired; running out of memory is
# an input too big for this machine
_BY_ERROR = ((InputError, INPUT), (EmptySurfaceError, EMPTY), (OutputError, OUTPUT),
             (UnavailableError, UNAVAILABLE), (MemoryError, INPUT))


def code_for(error: BaseException) -> int:
    """The exit code of a library error (:data:`FAILURE` for anything else)."""
    return next((code for kind, code in _BY_ERROR if isinstance(error, kind)), FAILURE)
