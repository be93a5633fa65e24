"""Shared fixtures: the bounds-checked property run, started at collection."""

import os
import tempfile

import pytest

_RUNS = {}


def pytest_collection_modifyitems(session, config, items):
    """Start the bounds-checked run (``test_kernels_under_bounds_checks``) now if it is
    to run, so that its compilation overlaps the other tests."""
    if os.environ.get("MTISO_BOUNDSCHECK") == "1":  # that run itself
        return
    if any(item.name == "test_kernels_under_bounds_checks" for item in items):
        from test_kernels_properties import start_bounds_checked_run

        output = tempfile.TemporaryFile(mode="w+")
        _RUNS["bounds_checked"] = (start_bounds_checked_run(output), output)


@pytest.fixture
def bounds_checked_run():
    """(the running subprocess, its output file)."""
    if "bounds_checked" not in _RUNS:
        pytest.skip("the bounds-checked run was not started")
    return _RUNS["bounds_checked"]


def pytest_unconfigure(config):
    for process, output in _RUNS.values():
        if process.poll() is None:  # the session ended before the test waited for it
            process.kill()
            process.wait()
        output.close()
