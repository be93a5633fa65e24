"""The sphere calibration: shipped with the package, recomputable, and a cache that heals."""

import json
import math
import os
import socket
import stat
import warnings
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from mtiso.analysis import calibration
from mtiso.analysis.spheres import sphere_volume
from mtiso.cli.main import cli
from mtiso.schemes import AUX, SCHEMES

ROOT = Path(__file__).resolve().parents[1]
# Recomputing on this machine gives the shipped numbers bit for bit; the tolerance (on
# relative errors, which are ~1e-3 of volumes ~1e3 voxels) allows another CPU's rounding.
TOLERANCE = 1e-12


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty private cache folder and an empty memory cache."""
    monkeypatch.setenv("MTISO_CACHE_DIR", str(tmp_path / "cache"))
    calibration.forget_tables()
    yield tmp_path / "cache"
    calibration.forget_tables()  # tables of this private folder stay out of the other tests


@pytest.fixture
def unshipped(cache, monkeypatch):
    """As if the package shipped no tables (what happens to a scheme it does not ship)."""
    monkeypatch.setattr(calibration, "shipped_tables", lambda: {})
    return cache


def test_every_scheme_and_aux_is_shipped():
    assert set(calibration.shipped_tables()) == {(s, a) for s in SCHEMES for a in AUX}


@pytest.mark.parametrize("scheme, aux, index", [
    ("5o", "linear", 0), ("6", "linear", 5), ("12", "cubic", 3), ("24a", "cubic", 7),
    ("48", "cubic", 9),
])
def test_shipped_entries_are_what_the_kernels_measure(scheme, aux, index):
    shipped = calibration.shipped_tables()[(scheme, aux)]
    radius = calibration.RADII[index]
    again = calibration.compute_table(scheme, aux, radii=(radius,))
    for name in calibration.MEASURES:
        assert again[name][0] == pytest.approx(shipped[name][index], abs=TOLERANCE), name


def test_every_data_file_of_the_package_is_declared_package_data():
    """A plain ``pip install .`` installs only the data files pyproject.toml declares."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]
    package = ROOT / "mtiso"
    data_files = [p for p in package.rglob("*") if p.is_file() and p.suffix != ".py"
                  and "__pycache__" not in p.parts]
    assert calibration.SHIPPED in data_files
    for path in data_files:
        owner = ".".join(path.parent.relative_to(ROOT).parts)
        assert any(fnmatch(path.name, pattern) for pattern in declared.get(owner, ())), path


def test_the_first_report_computes_and_caches_nothing(cache, tmp_path):
    result = CliRunner().invoke(cli, ["extract", "phantom:sphere:radius=4", "-s", "48",
                                      "--aux", "cubic", "-o", str(tmp_path / "s.ply"),
                                      "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["components"]["calibration"] == "shipped"
    assert "calibration" not in report["timing"]
    assert not cache.exists()


def test_unshipped_tables_are_cached_in_memory_and_on_disk(unshipped):
    first = calibration.calibration_table("5o", "linear")
    assert first["cached"] == "computed"
    assert calibration.calibration_table("5o", "linear")["cached"] == "memory"
    calibration.forget_tables()
    from_disk = calibration.calibration_table("5o", "linear")
    assert from_disk["cached"] == "disk"
    assert from_disk["volume_rms"] == first["volume_rms"]
    assert len(list(unshipped.glob("calibration-*-5o-linear.json"))) == 1
    # the table is the measured error of the spheres it claims to describe
    radius = first["radius"][4]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        errors = [mtiso.extract(sphere_volume(radius, offset=o)[0], 0.0, scheme="5o").volume
                  / (4 / 3 * math.pi * radius ** 3) - 1 for o in calibration.OFFSETS]
    assert first["volume_bias"][4] == pytest.approx(np.mean(errors), rel=1e-9)
    # beyond the table the error falls as 1 / r^2
    last = first["radius"][-1]
    far = calibration.estimate(first, 2 * last)
    assert far["volume_rms"] == pytest.approx(first["volume_rms"][-1] / 4)


GOOD = json.loads(calibration.SHIPPED.read_text())["tables"]["6/linear"]
WRONG_CACHE_FILES = {
    "empty object": "{}", "list": "[]", "null": "null", "string": '"table"',
    "a key missing": json.dumps({k: v for k, v in GOOD.items() if k != "area_rms"}),
    "a short list": json.dumps(dict(GOOD, volume_bias=GOOD["volume_bias"][:-1])),
    "other radii": json.dumps(dict(GOOD, radius=[1.0] * len(calibration.RADII))),
    "not numbers": json.dumps(dict(GOOD, area_rms=["x"] * len(calibration.RADII))),
    "NaN": json.dumps(dict(GOOD, area_bias=[float("nan")] * len(calibration.RADII))),
}


@pytest.mark.parametrize("content", WRONG_CACHE_FILES.values(), ids=WRONG_CACHE_FILES.keys())
def test_a_wrong_cache_file_is_rebuilt(unshipped, content):
    path = calibration.cache_path("6", "linear")
    path.parent.mkdir(parents=True)
    path.write_text(content)
    table = calibration.calibration_table("6", "linear")
    assert table["cached"] == "computed"
    assert calibration.is_valid_table(json.loads(path.read_text()))  # healed on disk
    for name in ("radius",) + calibration.MEASURES:
        assert table[name] == pytest.approx(GOOD[name], abs=TOLERANCE)


def test_a_report_with_a_wrong_cache_file_succeeds(unshipped, tmp_path):
    path = calibration.cache_path("6", "linear")
    path.parent.mkdir(parents=True)
    path.write_text("{}")
    result = CliRunner().invoke(cli, ["extract", "phantom:sphere:radius=4", "--json", "-q"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["components"]["calibration"] == "computed"
    assert calibration.is_valid_table(json.loads(path.read_text()))


def test_a_shipped_file_of_other_radii_is_ignored(tmp_path, monkeypatch):
    document = json.loads(calibration.SHIPPED.read_text())
    document["radii"] = document["radii"][:-1]
    fake = tmp_path / "calibration.json"
    fake.write_text(json.dumps(document))
    monkeypatch.setattr(calibration, "SHIPPED", fake)
    calibration.shipped_tables.cache_clear()
    try:
        assert calibration.shipped_tables() == {}
    finally:
        calibration.shipped_tables.cache_clear()


def test_the_shipped_file_is_what_write_shipped_writes(tmp_path, monkeypatch):
    """scripts/make_calibration.py calls write_shipped: given the shipped tables it writes
    the shipped file byte for byte, and that file reads back (the measurement itself is
    checked on samples above; regenerating all 14 tables takes about 20 s)."""
    shipped = calibration.shipped_tables()
    monkeypatch.setattr(calibration, "compute_table", lambda s, a: shipped[(s, a)])
    out = tmp_path / "calibration.json"
    calibration.write_shipped(out)
    assert out.read_bytes() == calibration.SHIPPED.read_bytes()
    script = (ROOT / "scripts" / "make_calibration.py").read_text()
    assert "write_shipped(" in script


def test_a_cache_path_that_is_not_a_regular_file_is_left_alone(unshipped, monkeypatch):
    # the cache is written by the one atomic writer, which never replaces a socket
    path = calibration.cache_path("5o", "linear")
    path.parent.mkdir(parents=True)
    monkeypatch.chdir(path.parent)  # a socket's path has at most 107 bytes: bind a short one
    with socket.socket(socket.AF_UNIX) as server:
        server.bind(path.name)
        assert calibration.calibration_table("5o", "linear")["cached"] == "computed"
    assert stat.S_ISSOCK(os.lstat(path).st_mode)
    assert os.listdir(path.parent) == [path.name]
