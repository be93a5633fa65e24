"""The one "compiling ..." line: the library tells of a compile, never of a cache load."""

import os
import subprocess
import sys
import tempfile

import pytest

from mtiso.cli import options

FIRST_COMPILE = """
import numpy as np
from mtiso.analysis.mesh import count_at_least
from mtiso.kernels import on_first_compile
on_first_compile(lambda module: print("compiling", module))
count_at_least(np.zeros(3), 0.0)  # a small cached kernel
count_at_least(np.zeros(3, np.float32), 0.0)  # a second compile: no second call
print("done")
"""


def test_on_first_compile_calls_back_once_and_not_for_a_cache_load():
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        runs = [subprocess.run([sys.executable, "-c", FIRST_COMPILE], env=env, text=True,
                               capture_output=True, check=True).stdout for _ in range(2)]
    assert runs == ["compiling mtiso.analysis.mesh\ndone\n", "done\n"]


class _Terminal:
    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, text):
        self.text += text

    def flush(self):
        pass


@pytest.mark.parametrize("module,line", [
    ("mtiso.kernels.march", "compiling the marching kernels (once: later runs load them "
                            "from numba's cache)\n"),
    ("mtiso.analysis.mesh", "compiling the report's functions (once: later runs load them "
                            "from numba's cache)\n")])
def test_progress_says_what_compiles_on_a_terminal(monkeypatch, module, line):
    registered = []
    monkeypatch.setattr("mtiso.kernels.on_first_compile", registered.append)
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    options.Progress(2)
    assert len(registered) == 1
    registered[0](module)
    assert terminal.text == "      " + line


@pytest.mark.parametrize("quiet,tty", [(True, True), (False, False)])
def test_no_compile_line_when_quiet_or_not_a_terminal(monkeypatch, quiet, tty):
    registered = []
    monkeypatch.setattr("mtiso.kernels.on_first_compile", registered.append)
    terminal = _Terminal()
    terminal.isatty = lambda: tty
    monkeypatch.setattr(sys, "stderr", terminal)
    options.Progress(2, quiet=quiet)
    assert registered == []
