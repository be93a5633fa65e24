"""The one exception family for problems users can fix.

Every message names the file (or phantom spec) it is about; the CLI turns these
into ``Error: <file>: <problem>`` and the exit code that
:func:`mtiso.cli.exitcodes.code_for` maps each class to.
"""


class MtisoError(Exception):
    """Base class: a problem with the user's input, output or environment."""

    def __init__(self, source, problem):
        self.source = str(source)
        self.problem = str(problem)
        super().__init__(f"{_one_line(self.source) or repr(self.source)}: "
                         f"{_one_line(self.problem)}")


def _one_line(text):
    """``text`` with newlines and other control characters escaped, so that a file name
    cannot break the one-line error (or send escape codes to the terminal)."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in text)


class InputError(MtisoError, ValueError):
    """The input is missing, unreadable, corrupt or not a usable volume."""


class SeveralVolumesError(InputError):
    """A 4D input holds ``volumes`` volumes and none was chosen."""

    def __init__(self, source, volumes):
        self.volumes = int(volumes)
        super().__init__(source, f"4D image with {volumes} volumes: choose one with "
                                 f"--volume-index 0..{volumes - 1}")


class EmptySurfaceError(MtisoError):
    """The extraction produced no triangles (level outside the data, nothing inside)."""


class OutputError(MtisoError):
    """The output exists (and overwriting was not asked for) or cannot be written."""


class UnavailableError(MtisoError):
    """An optional package or system component (e.g. OpenGL) is missing."""


class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM or SIGHUP) stopped the work.

    A KeyboardInterrupt, so that code which cleans up on Ctrl-C does so on all three.
    """

    def __init__(self, signum=2):
        self.signum = int(signum)
        super().__init__(signum)
