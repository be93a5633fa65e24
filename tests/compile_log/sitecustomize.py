"""With ``MTISO_LOG_COMPILES=FILE``, every numba compile of every process of a test run
appends a JSON line to FILE: process, test (``PYTEST_CURRENT_TEST``, inherited by the
processes a test starts), the bounds-checked build or not, function, signature, and
seconds of wall and CPU time (those of functions it compiles within it included).
tests/conftest.py installs it in the test processes and, through PYTHONPATH, in the
processes they start (the warm-up helpers, ``mtiso`` and ``python -c`` runs); nothing
imports numba for it: the listener registers when numba itself is imported. A
measurement tool, for finding the compiles that cost CI time; off without the variable.
"""

import importlib.abc
import importlib.util
import json
import os
import sys
import time

LOG = os.environ.get("MTISO_LOG_COMPILES")


def install():
    """Log numba's compiles from now on in this process (once)."""
    from numba.core import event

    if getattr(event, "_mtiso_compile_log", False):
        return
    event._mtiso_compile_log = True
    starts = {}

    class Logger(event.Listener):
        def on_start(self, ev):  # the start and end events share their data
            starts[id(ev.data)] = (time.perf_counter(), time.thread_time())

        def on_end(self, ev):
            wall, cpu = starts.pop(id(ev.data), (time.perf_counter(), time.thread_time()))
            func = ev.data["dispatcher"].py_func
            line = json.dumps(dict(
                pid=os.getpid(), test=os.environ.get("PYTEST_CURRENT_TEST", ""),
                worker=os.environ.get("PYTEST_XDIST_WORKER", ""),
                argv=" ".join(sys.argv)[:200],
                boundscheck=os.environ.get("MTISO_BOUNDSCHECK") == "1",
                function=f"{func.__module__}.{func.__qualname__}", signature=str(ev.data["args"]),
                wall=round(time.perf_counter() - wall, 3), cpu=round(time.thread_time() - cpu, 3)))
            with open(LOG, "a") as log:  # one short write per line: whole lines from each process
                log.write(line + "\n")

    event.register("numba:compile", Logger())


class _WhenNumbaIsImported(importlib.abc.MetaPathFinder):
    """Installs the listener right after ``numba.core.event`` is imported."""

    def find_spec(self, name, path, target=None):
        if name != "numba.core.event":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        load = spec.loader.exec_module

        def exec_module(module):
            load(module)
            sys.modules[name] = module
            install()

        spec.loader.exec_module = exec_module
        return spec


def start():
    if "numba.core.event" in sys.modules:
        install()
    elif not any(isinstance(finder, _WhenNumbaIsImported) for finder in sys.meta_path):
        sys.meta_path.insert(0, _WhenNumbaIsImported())


if LOG:
    start()
