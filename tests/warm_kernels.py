"""Compile the suite's numba kernels up front, in two processes at once.

From an empty cache, compiling is more than half of the suite's CPU time (on the 2-core
CI machine about 430 of 700 s, the bounds-checked build included). ``tests/conftest.py``
therefore compiles, before the first test, ``in_this_process()`` in one test process
while this file, run as ``python warm_kernels.py FOLDER beside``, compiles ``beside()``;
numba's on-disk cache hands every kernel to the tests (and to the ``mtiso`` processes
they start). The two halves take about the same time; with a warm cache both are loads
of a few seconds. ``python warm_kernels.py FOLDER bounds-checked`` runs the
bounds-checked property tests (a build of its own, compiled as well) at the same time.

FOLDER receives, each written whole: ``beside.done`` (empty, or why ``beside()``
failed: the test processes warn), ``bounds-checked.log``, and ``bounds-checked.rc``
(the run's exit code).
"""

import dataclasses
import os
import sys
import traceback
import warnings

import numpy as np

import mtiso

# the dtypes and orders the suite gives the report's kernels (nibabel's files are int16,
# Fortran order); the label kernels have one build for every dtype and order
REPORT_VOLUMES = [(np.float64, "C"), (np.float32, "C"), (np.int16, "C"), (np.int16, "F")]


def _field(shape=(6, 7, 8)):
    """A small smooth field with a closed level set at 0 (a sphere of radius 2)."""
    grid = np.indices(shape).astype(np.float64)
    centre = (np.array(shape) - 1) / 2
    return 2.0 - np.sqrt(((grid - centre[:, None, None, None]) ** 2).sum(axis=0))


def in_this_process():
    """The corner schemes' kernels (scheme 6, the quick start's), ``measure``'s, the
    report's with its big-mesh path (more than 20,000 faces) for every volume the suite
    gives it, and the a-posteriori estimate's for float64."""
    from mtiso.analysis.estimate import estimate_errors, reconstruction_normals
    from mtiso.analysis.report import build_report

    field = _field()
    mtiso.extract(field, 0.0, scheme="6")
    sphere = mtiso.load("phantom:sphere:radius=28")
    for dtype, order in REPORT_VOLUMES:
        scale = 1000 if np.dtype(dtype).kind == "i" else 1
        data = np.asarray(sphere.data * scale, dtype=dtype, order=order)
        volume = dataclasses.replace(sphere, data=data, truth=None)
        surface = mtiso.extract(volume, 0.0)
        build_report(volume, surface, level=0.0, level_method="given")
    # the a-posteriori estimate's kernels, for float64 in C order (the quick start's and
    # the suite's one build: reports of other volumes skip it while it is not compiled)
    closed = mtiso.extract(sphere, 0.0, close=True)
    estimate_errors(sphere.data, closed)
    reconstruction_normals(sphere.data, closed, closed.vertices[:1])
    mtiso.measure(field, 0.0, scheme="6")


def beside():
    """The label map's kernels, then those of the schemes with auxiliary points and their
    ``measure``. In this order because both halves compile some kernels (the readers of
    the volume, the per-cell walker): the first process to need one compiles it and the
    other loads it from the cache, if the first has finished it by then; the label
    kernels share nothing and give the other half that head start."""
    field = _field()
    labels = (field > 0).astype(np.uint8) + (field > 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mtiso.extract_labels(labels)
    mtiso.extract(field, 0.0, scheme="12")
    mtiso.measure(field, 0.0, scheme="12")


def write_whole(folder, name, text):
    """Write ``folder/name`` so that a reader sees it whole or not at all."""
    path = os.path.join(folder, name)
    with open(path + ".part", "w") as file:
        file.write(text)
    os.replace(path + ".part", path)


def failure_of(warm_up):
    """Run ``warm_up()``; "" or its traceback (the tests that need the kernels it did not
    compile compile them themselves, and show the error)."""
    try:
        warm_up()
    except Exception:
        return traceback.format_exc()
    return ""


def main(folder, job):
    if job == "beside":
        write_whole(folder, "beside.done", failure_of(beside))
        return
    from test_kernels_properties import run_bounds_checked

    with open(os.path.join(folder, "bounds-checked.log"), "w") as log:
        code = run_bounds_checked(log)
    write_whole(folder, "bounds-checked.rc", str(code))


if __name__ == "__main__":
    main(*sys.argv[1:])
