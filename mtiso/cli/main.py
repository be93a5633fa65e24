"""The ``mtiso`` command group.

Commands live one per module and are imported only when invoked, so that
``mtiso --help`` and start-up stay fast.
"""

from __future__ import annotations

import importlib
import importlib.util

import click

from mtiso import __version__
from mtiso.cli import exitcodes

# command name -> "module:attribute" (imported lazily)
COMMANDS = {
    "extract": "mtiso.cli.extract:extract",
    "info": "mtiso.cli.info:info",
    "schemes": "mtiso.cli.schemes:schemes",
    "study": "mtiso.cli.study:study",
    "theory": "mtiso.cli.theory:theory",
    "compare": "mtiso.cli.compare:compare",
    "render": "mtiso.cli.render:render",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(self._available())

    def _available(self):
        return [name for name, target in COMMANDS.items()
                if importlib.util.find_spec(target.split(":")[0]) is not None]

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None or name not in self._available():
            return None
        module, attr = target.split(":")
        return getattr(importlib.import_module(module), attr)


@click.group(cls=LazyGroup, epilog=exitcodes.help_text(),
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mtiso")
def cli():
    """Isosurfaces by marching tetrahedra, with error estimates.

    \b
    Example:
      mtiso extract phantom:sphere:radius=10 -o sphere.ply --report report.json
    """


def main(argv=None):
    cli.main(args=argv, prog_name="mtiso")


if __name__ == "__main__":
    main()
