"""The kernels' plain-Python form (``mtiso.kernels.interpreted``), which a first run uses
for small volumes instead of compiling them: the same bytes as the compiled kernels, on
the property tests' random volumes (and masks); and when it is chosen."""

import contextlib
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings

import mtiso
from mtiso.analysis.estimate import estimate_errors
from mtiso.analysis.mesh import count_at_least
from mtiso.kernels import NotCompiled, cached_only, on_first_compile
from test_kernels_properties import ISSUE_11, OVERFLOW, cases


# a float32 value just below a float64 level: a tie if numpy compared them in float32
FLOAT32_TIE = (np.pad(np.float32([[[1.0, 0.43861568]]]), ((1, 0), (2, 0), (2, 0))),
               0.4386156913185726, "5e", "linear", False)


@contextlib.contextmanager
def kernels(choice):
    """``MTISO_INTERPRET=choice`` within the block (the suite runs with ``0``)."""
    saved = os.environ.get("MTISO_INTERPRET")
    os.environ["MTISO_INTERPRET"] = choice
    try:
        yield
    finally:
        if saved is None:
            del os.environ["MTISO_INTERPRET"]
        else:
            os.environ["MTISO_INTERPRET"] = saved


def extracted(choice, volume, level, scheme, aux, close, mask=None):
    with kernels(choice), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # empty surfaces
        surface = mtiso.extract(volume, level, scheme=scheme, aux=aux, close=close, mask=mask)
    return surface.vertices.tobytes(), surface.faces.tobytes(), surface.inside_points


@settings(max_examples=30, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(cases())
@example(ISSUE_11)
@example(OVERFLOW)
@example(FLOAT32_TIE)
def test_interpreted_kernels_give_the_compiled_bytes(case):
    assert extracted("1", *case) == extracted("0", *case)


@pytest.mark.parametrize("order", ["C", "F"])  # the readers of each order count apart
def test_interpreted_kernels_count_past_a_byte(order):
    """More than 255 inside points in one layer of a uint8 volume (numpy sums uint8 in uint8)."""
    volume = np.zeros((3, 20, 20), np.uint8, order=order)
    volume[1] = 9
    case = (volume, 5.0, "6", "linear", True)
    assert extracted("1", *case)[2] == 400
    assert extracted("1", *case) == extracted("0", *case)


def test_cached_only_refuses_a_compile_before_the_compile_notice():
    told = []
    on_first_compile(told.append)
    with cached_only(), pytest.raises(NotCompiled, match="mtiso.analysis.mesh"):
        count_at_least(np.zeros(3, np.complex64), 0.0)  # a signature nothing compiled
    assert told == []


def test_a_cold_quick_start_interprets_and_compiles_nothing(tmp_path):
    """README's quick start in an empty numba cache: no kernel compiled (nothing saved to
    the cache), the very bytes of the compiled kernels' mesh, and a report that skips the
    a-posteriori estimate (its kernels would take longer to compile than all the rest)."""
    command = [sys.executable, "-m", "mtiso", "extract", "phantom:sphere:radius=10", "-q"]
    cache = tmp_path / "numba"
    cold = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    del cold["MTISO_INTERPRET"]
    subprocess.run(command + ["-o", "cold.ply", "--report", "cold.json"], cwd=tmp_path,
                   env=cold, check=True)
    phantom = mtiso.load("phantom:sphere:radius=10")
    estimate_errors(phantom.data, mtiso.extract(phantom, 0.0, close=True))  # in the cache
    subprocess.run(command + ["-o", "compiled.ply", "--report", "compiled.json"],
                   cwd=tmp_path, check=True)
    assert not list(cache.rglob("*.nbi")), "a kernel was compiled"
    assert (tmp_path / "cold.ply").read_bytes() == (tmp_path / "compiled.ply").read_bytes()
    cold_estimate = json.loads((tmp_path / "cold.json").read_text())["estimate"]
    assert not cold_estimate["computed"] and "a first run" in cold_estimate["reason"]
    assert json.loads((tmp_path / "compiled.json").read_text())["estimate"]["computed"]
