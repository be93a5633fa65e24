"""Shared fixtures: the kernels compiled up front on both cores, and the bounds-checked
property run beside the suite."""

import os
import subprocess
import sys
import tempfile
import threading

import pytest

import warm_kernels

TESTS = os.path.dirname(__file__)
_HELPER = {}


class _Beside:
    """The second core's work, started at collection: ``warm_kernels.beside()``, then the
    bounds-checked property run (``test_kernels_under_bounds_checks`` waits for it)."""

    def __init__(self):
        self.output = tempfile.TemporaryFile(mode="w+")
        self.warm = subprocess.Popen([sys.executable, warm_kernels.__file__], cwd=TESTS,
                                     stdout=self.output, stderr=subprocess.STDOUT)
        self.bounds_checked = None
        self._chain = threading.Thread(target=self._start_bounds_checked, daemon=True)
        self._chain.start()

    def _start_bounds_checked(self):
        from test_kernels_properties import start_bounds_checked_run

        self.warm.wait()
        self.bounds_checked = start_bounds_checked_run(self.output)

    def bounds_checked_run(self):
        self._chain.join()
        return self.bounds_checked, self.output

    def stop(self):
        self._chain.join()
        for process in (self.warm, self.bounds_checked):
            if process.poll() is None:  # the session ended before a test waited for it
                process.kill()
                process.wait()
        self.output.close()


def pytest_collection_modifyitems(session, config, items):
    """On a run of the whole suite (the bounds-checked test is collected), start the
    second core's work now and wait for the bounds-checked run last."""
    if os.environ.get("MTISO_BOUNDSCHECK") == "1":  # that run itself
        return
    waits = [item for item in items if item.name == "test_kernels_under_bounds_checks"]
    if waits:
        items[:] = [item for item in items if item not in waits] + waits
        _HELPER["beside"] = _Beside()


@pytest.fixture(scope="session", autouse=True)
def _kernels_compiled():
    """Compile this process's half of the kernels while the other half compiles beside."""
    if "beside" in _HELPER:
        warm_kernels.in_this_process()
        _HELPER["beside"].warm.wait()


@pytest.fixture
def bounds_checked_run():
    """(the running subprocess, its output file)."""
    if "beside" not in _HELPER:
        pytest.skip("the bounds-checked run was not started")
    return _HELPER["beside"].bounds_checked_run()


def pytest_unconfigure(config):
    if "beside" in _HELPER:
        _HELPER["beside"].stop()
