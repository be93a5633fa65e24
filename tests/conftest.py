"""The kernels compiled up front on two cores, and the bounds-checked property run beside
the suite; with or without pytest-xdist (``-n``).

On a run of the whole suite (``test_kernels_under_bounds_checks`` is collected), the
first test process (xdist's ``gw0``, or the only one) starts two helpers,
``tests/warm_kernels.py`` with ``beside`` (half the kernels) and with
``bounds-checked`` (that build's property run: the longest job, so it starts first), and
compiles the other half itself; every test process waits for both halves before its
first test. They meet through files in a folder named after the run.
"""

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings

import pytest

import warm_kernels
from mtiso.kernels import BOUNDSCHECK, on_first_compile

# the suite tests the compiled kernels, so it compiles them even for the small volumes that
# a cold first run would interpret (tests/test_interpreted.py tests that choice); its
# helpers and the mtiso processes it starts inherit this
os.environ["MTISO_INTERPRET"] = "0"
TESTS = os.path.dirname(__file__)
WAIT_LIMIT = 1800  # seconds: past that, tests go on and compile what they need
if os.environ.get("MTISO_LOG_COMPILES"):  # tests/compile_log: here and in every child process
    _LOG_SITE = os.path.join(TESTS, "compile_log")
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [_LOG_SITE] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    _spec = importlib.util.spec_from_file_location(
        "mtiso_compile_log", os.path.join(_LOG_SITE, "sitecustomize.py"))
    _spec.loader.exec_module(importlib.util.module_from_spec(_spec))
_RUN = {"helpers": {}}  # helpers: the file each writes last -> its process


def _starts_the_helpers():
    return os.environ.get("PYTEST_XDIST_WORKER", "gw0") == "gw0"


def _wait_for(name):
    """Wait until ``name`` is in the run's folder; its text, or None if WAIT_LIMIT passed
    or the helper that writes it died without."""
    path = os.path.join(_RUN["folder"], name)
    helper = _RUN["helpers"].get(name)
    deadline = time.monotonic() + WAIT_LIMIT
    while not os.path.exists(path):
        if time.monotonic() > deadline or (helper is not None and helper.poll() is not None
                                           and not os.path.exists(path)):
            return None
        time.sleep(0.5)
    with open(path) as file:
        return file.read()


def pytest_configure(config):
    """Note a kernel compiled before the tests are collected (a cold cache only)."""
    def compiled(module):
        if "collected" not in _RUN:
            _RUN["compiled while collecting"] = module

    on_first_compile(compiled)


def pytest_collection_modifyitems(session, config, items):
    """On a run of the whole suite, wait for the bounds-checked run last, and start the
    helpers from the first test process."""
    _RUN["collected"] = True
    if "compiled while collecting" in _RUN:  # in every test process, before the warm-up
        raise pytest.UsageError(
            f"numba compiled {_RUN['compiled while collecting']} while pytest collected the "
            "tests: a test module computes with the kernels when imported; do it in the test")
    if BOUNDSCHECK:  # that run itself
        return
    waits = [item for item in items if item.name == "test_kernels_under_bounds_checks"]
    if not waits:
        return
    items[:] = [item for item in items if item not in waits] + waits
    run_id = getattr(config, "workerinput", {}).get("testrunuid", str(os.getpid()))
    _RUN["folder"] = folder = os.path.join(tempfile.gettempdir(), f"mtiso-tests-{run_id}")
    if _starts_the_helpers():
        os.makedirs(folder, exist_ok=True)
        for job, name in (("bounds-checked", "bounds-checked.rc"), ("beside", "beside.done")):
            _RUN["helpers"][name] = subprocess.Popen(  # a session: stopped with its children
                [sys.executable, warm_kernels.__file__, folder, job], cwd=TESTS,
                start_new_session=True)


@pytest.fixture(scope="session", autouse=True)
def _kernels_compiled():
    """This process's half of the kernels (the first test process), then both halves."""
    if "folder" not in _RUN:
        return
    folder = _RUN["folder"]
    if _starts_the_helpers():
        warm_kernels.write_whole(folder, "in_this_process.done",
                                 warm_kernels.failure_of(warm_kernels.in_this_process))
    for part in ("in_this_process.done", "beside.done"):
        failure = _wait_for(part)
        if failure is None:
            failure = "it did not finish"
            if part in _RUN["helpers"]:  # the helper died: the other test processes go on
                failure = f"the helper exited with code {_RUN['helpers'][part].returncode}"
                warm_kernels.write_whole(folder, part, failure)
        if failure:  # the tests still pass, compiling what they need: slower, not wrong
            warnings.warn(f"the kernels' warm-up failed ({part}): {failure}")


@pytest.fixture
def bounds_checked_run():
    """(exit code, output) of the bounds-checked run."""
    if "folder" not in _RUN:
        pytest.skip("the bounds-checked run was not started")
    code = _wait_for("bounds-checked.rc")
    try:
        with open(os.path.join(_RUN["folder"], "bounds-checked.log")) as log:
            output = log.read()
    except FileNotFoundError:
        output = ""
    shutil.rmtree(_RUN["folder"], ignore_errors=True)  # the last reader of the folder
    if code is None:
        pytest.fail("the bounds-checked run did not finish:\n" + output[-6000:])
    return int(code), output


def pytest_sessionfinish(session, exitstatus):
    """The first test process waits for its helpers (another test process may still wait
    for the bounds-checked run), unless the run stops early: then it stops them."""
    helpers = _RUN["helpers"]
    if session.shouldstop or session.shouldfail or exitstatus == pytest.ExitCode.INTERRUPTED:
        for helper in helpers.values():
            if helper.poll() is None:
                os.killpg(helper.pid, signal.SIGKILL)
            helper.wait()
        if helpers:
            shutil.rmtree(_RUN["folder"], ignore_errors=True)
        return
    for name, helper in helpers.items():
        if helper.wait() and not os.path.exists(os.path.join(_RUN["folder"], name)):
            # it died before it wrote its file: the process waiting for it goes on
            warm_kernels.write_whole(_RUN["folder"], name, str(helper.returncode))
