"""Hostile and mistaken inputs (issue 11, sections 3, 6 and 8): one line, the right exit
code, and no more memory than the file can hold."""

import gzip
import os
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from mtiso import pipeline
from mtiso.analysis.levels import otsu_threshold
from mtiso.cli import exitcodes
from mtiso.cli.main import cli
from mtiso.io import sizes

nib = pytest.importorskip("nibabel")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def assert_error(result, code, line):
    """Exit ``code`` and stderr exactly the one line ``line`` (after click's usage lines
    for a usage error)."""
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[-1:] == [line], result.stderr
    assert len(lines) == 1 or code == exitcodes.USAGE and lines[0].startswith("Usage:"), lines
    assert "Traceback" not in result.output


def nifti_bytes(data, **fields):
    """A single-file NIfTI-1 with ``data`` after the header and any header field set."""
    image = nib.Nifti1Image(data, np.eye(4))
    image.set_sform(np.eye(4), code=1)
    header = np.frombuffer(image.header.binaryblock, image.header.structarr.dtype).copy()
    header["vox_offset"] = 352
    for name, value in fields.items():
        header[name] = value
    return header.tobytes() + b"\0" * 4 + np.asarray(data).tobytes(order="F")


def write(path, data=None, gz=False, **fields):
    data = np.arange(5 * 5 * 5, dtype=np.float32).reshape(5, 5, 5) if data is None else data
    body = nifti_bytes(data, **fields)
    path.write_bytes(gzip.compress(body, mtime=0) if gz else body)
    return path


def test_format_bytes():
    assert [sizes.format_bytes(n) for n in (0, 999, 1000, 1105, 999_499, 999_500,
                                            5_488_000_000, 10 ** 12, 8 * 10 ** 21, 10 ** 30)] \
        == ["0 bytes", "999 bytes", "1 kB", "1.1 kB", "999 kB", "1 MB", "5.49 GB", "1 TB",
            "8 ZB", "1e+09 ZB"]
    assert sizes.format_bytes(10 ** 400) == "1e+379 ZB"  # beyond float64: no OverflowError


# --- section 3: claims bigger than the file, or than the memory ----------------------

def test_gzip_claim_beyond_what_deflate_can_hold_is_refused_at_once(tmp_path):
    path = tmp_path / "big.nii.gz"  # 9 kB claiming 1400^3 int16: the file
    body = nifti_bytes(np.zeros((2, 2, 2), np.int16), dim=[3, 1400, 1400, 1400, 1, 1, 1, 1])
    path.write_bytes(gzip.compress(body + bytes(9_000_000), mtime=0))
    size = path.stat().st_size
    assert_error(run("info", path), exitcodes.INPUT,
                 f"Error: {path}: the header claims 1400x1400x1400 int16 (5.49 GB) but "
                 f"{sizes.format_bytes(size)} of gzip data cannot hold more than "
                 f"{sizes.format_bytes(1032 * size)} (a corrupt header?)")


def test_short_gzip_data_stop_where_the_stream_ends(tmp_path):
    noise = np.random.default_rng(0).integers(0, 2 ** 15, (60, 50, 100), dtype=np.int16)
    body = nifti_bytes(noise, dim=[3, 400, 400, 400, 1, 1, 1, 1])
    path = tmp_path / "short.nii.gz"
    path.write_bytes(gzip.compress(body, compresslevel=1, mtime=0))
    assert_error(run("info", path), exitcodes.INPUT,
                 f"Error: {path}: the header claims 400x400x400 int16 (128 MB per volume) but "
                 f"the file decompresses to only 600 kB of voxel data (truncated, or a corrupt "
                 f"header)")


def test_uncompressed_claim_beyond_the_file_size(tmp_path):
    path = write(tmp_path / "big.nii", np.zeros((2, 2, 2), np.int16),
                 dim=[3, 1400, 1400, 1400, 1, 1, 1, 1])
    assert_error(run("info", path), exitcodes.INPUT,
                 f"Error: {path}: the header claims 1400x1400x1400 int16 (5.49 GB) but the "
                 f"file holds 16 bytes of data (truncated, or a corrupt header)")


def _lying_gzip(folder):
    """1.2 MB of noise in a gzip whose trailer claims the 1.02 GB the header claims."""
    path = folder / "claim.nii.gz"
    noise = os.urandom(1_200_000)
    body = nifti_bytes(np.zeros((2, 2, 2), np.int16), dim=[3, 800, 800, 800, 1, 1, 1, 1])
    data = bytearray(gzip.compress(body[:352] + noise, compresslevel=1, mtime=0))
    data[-4:] = ((352 + 2 * 800 ** 3) % 2 ** 32).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    return path


def _short_plain(folder):
    return write(folder / "claim.nii", np.zeros((2, 2, 2), np.int16),
                 dim=[3, 800, 800, 800, 1, 1, 1, 1])


PEAK_RSS = """
import resource, subprocess, sys
done = subprocess.run([sys.executable, "-m", "mtiso", "info", sys.argv[1]],
                      capture_output=True, text=True)
print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
print(done.stderr.strip())
"""


@pytest.mark.parametrize("make, problem", [
    (_lying_gzip, "cannot read the voxel data (truncated or corrupt?): Incorrect length of "
                  "data produced"),
    (_short_plain, "the header claims 800x800x800 int16 (1.02 GB) but the file holds 16 bytes "
                   "of data (truncated, or a corrupt header)"),
])
def test_memory_follows_the_data_not_the_claim(tmp_path, make, problem):
    path = make(tmp_path)
    done = subprocess.run([sys.executable, "-c", PEAK_RSS, str(path)], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": ROOT})
    status, rss = done.stdout.split("\n", 1)[0].split()
    assert int(status) == exitcodes.INPUT, done.stdout
    assert done.stdout.split("\n", 1)[1].strip() == f"Error: {path}: {problem}"
    assert int(rss) * 1024 < 300e6  # the claim is 1.02 GB; Python with numpy and nibabel ~70 MB


def test_sizes_beyond_the_memory_say_how_much(monkeypatch, tmp_path):
    monkeypatch.setattr(sizes, "available_memory", lambda: 8 * 10 ** 9)
    assert_error(run("info", "phantom:sphere:size=5000"), exitcodes.INPUT,
                 "Error: phantom:sphere:size=5000: a 5000x5000x5000 float64 phantom would take "
                 "1 TB of memory; 8 GB is available")
    assert_error(run("info", "phantom:sphere:offset=1e308"), exitcodes.INPUT,
                 "Error: phantom:sphere:offset=1e308: a 2e+308x2e+308x2e+308 float64 phantom "
                 "would take 6.4e+904 ZB of memory; 8 GB is available")
    assert_error(run("info", "phantom:sphere:radius=1000"), exitcodes.INPUT,
                 "Error: phantom:sphere:radius=1000: a 2007x2007x2007 float64 phantom would "
                 "take 64.8 GB of memory; 8 GB is available")
    raw = tmp_path / "v.raw"
    with open(raw, "wb") as f:  # sparse: the size matches, no disk is used
        f.truncate(3000 * 3000 * 1000 * 2)
    assert_error(run("info", raw, "--shape", "3000x3000x1000", "--dtype", "int16"),
                 exitcodes.INPUT, f"Error: {raw}: 3000x3000x1000 int16 voxels would take 18 GB "
                                  f"of memory; 8 GB is available")


def test_npy_and_nifti_beyond_the_memory_say_how_much(monkeypatch, tmp_path):
    monkeypatch.setattr(sizes, "available_memory", lambda: 1000)
    np.save(tmp_path / "v.npy", np.zeros((10, 10, 10)))
    assert_error(run("info", tmp_path / "v.npy"), exitcodes.INPUT,
                 f"Error: {tmp_path / 'v.npy'}: 10x10x10 float64 voxels would take 8 kB of "
                 f"memory; 1 kB is available")
    path = write(tmp_path / "v.nii.gz", np.zeros((10, 10, 10), np.int16), gz=True)
    assert_error(run("info", path), exitcodes.INPUT,
                 f"Error: {path}: 10x10x10 int16 voxels would take 2 kB of memory; 1 kB is "
                 f"available")


def test_raw_shape_whose_product_overflows_int64(tmp_path):
    raw = tmp_path / "empty.raw"
    raw.write_bytes(b"")  # 2**32 * 2**32 * 2 bytes wrapped to 0 bytes: it used to match
    assert_error(run("info", raw, "--shape", "4294967296x4294967296x1", "--dtype", "int16"),
                 exitcodes.INPUT, f"Error: {raw}: expected 36893488147419103232 bytes (0 header "
                                  f"+ 4294967296x4294967296x1 int16), got 0")


def test_memory_error_is_one_line_with_the_size_and_a_hint(monkeypatch, tmp_path):
    monkeypatch.setattr(sizes, "available_memory", lambda: None)  # unknown: numpy finds out
    assert_error(run("info", "phantom:sphere:size=60000"), exitcodes.INPUT,
                 "Error: phantom:sphere:size=60000: out of memory: 1.73 PB for "
                 "60000x60000x60000 float64 did not fit; try a coarser scheme (-s 6), a smaller "
                 "or downsampled volume, or --decimate")

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(pipeline, "extract", no_memory)  # the extraction the commands run
    assert_error(run("extract", "phantom:sphere:radius=4", "-o", tmp_path / "m.ply"),
                 exitcodes.INPUT, "Error: phantom:sphere:radius=4: out of memory: an allocation "
                                  "failed; try a coarser scheme (-s 6), a smaller or downsampled "
                                  "volume, or --decimate")
    assert os.listdir(tmp_path) == []


def test_npy_claims_are_checked_against_the_file(tmp_path):
    from numpy.lib import format as npy

    path = tmp_path / "claim.npy"
    with open(path, "wb") as f:
        npy.write_array_header_1_0(f, {"descr": "<i2", "fortran_order": False,
                                       "shape": (1400, 1400, 1400)})
        f.write(bytes(1000))
    assert_error(run("info", path), exitcodes.INPUT,
                 f"Error: {path}: the header claims 1400x1400x1400 int16 (5.49 GB) but the file "
                 f"holds 1 kB of data (truncated, or a corrupt header)")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3, 3)))
    assert_error(run("info", tmp_path / "empty.npy"), exitcodes.INPUT,
                 f"Error: {tmp_path / 'empty.npy'}: the header gives shape (0, 3, 3): sizes must "
                 f"be at least 1")


# --- sections 6 and 8: tracebacks and messages that do not say what is wrong --------

@pytest.mark.parametrize("fields, problem", [
    ({"srow_x": [np.nan, 0, 0, 0]}, "the sform holds NaN or infinite values"),
    ({"sform_code": 0, "qform_code": 1, "quatern_b": np.nan},
     "the qform holds NaN or infinite values"),
    ({"srow_x": [0, 0, 0, 0]}, "the sform is singular (its 3x3 part has determinant 0): no "
                               "world position for the voxels"),
    ({"dim": [3, -1, 5, 5, 1, 1, 1, 1]}, "the header gives dim[1] = -1: sizes must be at least 1 "
                                         "(a corrupt header?)"),
    ({"dim": [3, 5, -5, 5, 1, 1, 1, 1]}, "the header gives dim[2] = -5: sizes must be at least 1 "
                                         "(a corrupt header?)"),
    ({"dim": [3, 5, 5, 0, 1, 1, 1, 1]}, "the header gives dim[3] = 0: sizes must be at least 1 "
                                        "(a corrupt header?)"),
    ({"vox_offset": 0}, "vox_offset 0 lies inside the 352-byte header (a corrupt header?)"),
    ({"dim": [9, 5, 5, 5, 1, 1, 1, 1]}, "the header gives dim[0] = 9: the number of dimensions "
                                        "must be 1 to 7 (a corrupt header?)"),
    ({"sform_code": 0, "qform_code": 0, "pixdim": [1, np.nan, 1, 1, 1, 1, 1, 1]},
     "the pixdim holds NaN or infinite values"),
])
def test_corrupt_nifti_headers(tmp_path, fields, problem):
    path = write(tmp_path / "bad.nii", **fields)
    assert_error(run("info", path), exitcodes.INPUT, f"Error: {path}: {problem}")


@pytest.mark.parametrize("fields, problem", [
    ({"datatype": 1, "bitpix": 1}, "cannot read as NIfTI/MGH: data code 1 not supported"),
    ({"vox_offset": -100}, "cannot read as NIfTI/MGH: vox offset -100 too low for single file "
                           "nifti1"),
])
def test_nibabel_says_nothing_of_its_own_on_stderr(tmp_path, fields, problem):
    path = write(tmp_path / "bad.nii", **fields)  # nibabel logs to the stderr of the process
    done = subprocess.run([sys.executable, "-m", "mtiso", "info", str(path)], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONPATH": ROOT})
    assert done.returncode == exitcodes.INPUT
    assert done.stderr.strip() == f"Error: {path}: {problem}"


def test_singular_affine_in_voxel_space(tmp_path):
    path = write(tmp_path / "flat.nii", srow_z=[0, 0, 0, 0])
    assert_error(run("extract", path, "--space", "voxel", "-l", "50", "-o", tmp_path / "m.ply"),
                 exitcodes.INPUT, f"Error: {path}: the sform is singular (its 3x3 part has "
                                  f"determinant 0): no world position for the voxels")
    assert sorted(os.listdir(tmp_path)) == ["flat.nii"]
    volume = mtiso.Volume(np.zeros((2, 2, 2)), np.diag([1.0, 0.0, 1.0, 1.0]), space="RAS")
    with pytest.raises(ValueError, match="the affine is singular: there is no voxel space"):
        mtiso.volume.to_space(volume, "voxel")


def test_a_fifo_is_refused_before_it_is_opened(tmp_path):
    fifo = tmp_path / "scan.nii"
    os.mkfifo(fifo)
    done = subprocess.run([sys.executable, "-m", "mtiso", "info", str(fifo)], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONPATH": ROOT})
    assert done.returncode == exitcodes.INPUT
    assert done.stderr.strip() == f"Error: {fifo}: not a regular file (a FIFO)"
    assert_error(run("info", "/dev/null"), exitcodes.INPUT,
                 "Error: /dev/null: not a regular file (a character device)")


def test_types_no_kernel_takes_are_widened(tmp_path):
    np.save(tmp_path / "mask.npy", np.arange(64).reshape(4, 4, 4) % 3 == 0)
    result = run("info", tmp_path / "mask.npy", "--json")
    assert result.exit_code == 0, result.output
    assert '"dtype": "uint8"' in result.stdout
    big = np.random.default_rng(1).uniform(0, 60000, (6, 6, 6)).astype(np.float16)
    np.save(tmp_path / "half.npy", big)
    assert mtiso.load(str(tmp_path / "half.npy")).data.dtype == np.float32
    np.random.default_rng(2).random((6, 6, 6)).astype(np.longdouble).tofile(tmp_path / "q.raw")
    result = run("extract", tmp_path / "q.raw", "--shape", "6x6x6", "--dtype", "float128",
                 "-o", tmp_path / "q.ply", "--report", tmp_path / "q.json")
    assert result.exit_code == 0, result.output


def test_otsu_on_float16_and_near_the_float32_maximum():
    values = np.random.default_rng(1).uniform(0, 60000, 500)
    values[:250] /= 10  # two populations: below 6000 and above
    threshold = otsu_threshold(values.astype(np.float16))
    assert threshold == pytest.approx(otsu_threshold(values.astype(np.float32)), rel=1e-3)
    assert 6000 < threshold < 30000
    top = np.array([0, 1e37, 3e38, 3.4e38], np.float32)
    assert 1e37 < otsu_threshold(top) < 3e38


@pytest.mark.parametrize("args, line", [
    (["extract", "{npy}", "--decimate", "nan", "-o", "m.ply"],
     "Error: Invalid value for '--decimate': 'nan' is not a finite number"),
    (["render", "{npy}", "--focus", "nan,0,0", "-o", "m.png"],
     "Error: Invalid value for '--focus': 'nan,0,0' is not finite"),
    (["render", "{npy}", "--zoom", "inf", "-o", "m.png"],
     "Error: Invalid value for '--zoom': 'inf' is not a finite number"),
    (["extract", "{npy}", "--spacing", "1,inf,1", "-o", "m.ply"],
     "Error: Invalid value for '--spacing': '1,inf,1' is not finite"),
    (["theory", "--radius", "nan"], "Error: Invalid value for '--radius': 'nan' is not a finite number"),
    (["study", "sphere", "--int-scale", "inf", "--out-dir", "{npy}.study"],
     "Error: Invalid value for '--int-scale': 'inf' is not a finite number"),
])
def test_non_finite_option_values_are_usage_errors(tmp_path, args, line):
    np.save(tmp_path / "v.npy", np.zeros((3, 3, 3)))
    result = run(*[a.format(npy=tmp_path / "v.npy") for a in args])
    assert_error(result, exitcodes.USAGE, line)


@pytest.mark.parametrize("spec, problem", [
    ("phantom:sphere:radius=nan", "radius=nan is not a finite number"),
    ("phantom:sphere:radius=inf", "radius=inf is not a finite number"),
    ("phantom:sphere:radius=1x2x3", "radius takes one number, got 1x2x3"),
    ("phantom:torus:minor=1x2", "minor takes one number, got 1x2"),
    ("phantom:ellipsoid:radii=4x-inf", "radii=4x-inf is not a finite number"),
    ("phantom:sphere:radius=1e300", "the sphere is too large to measure in float64"),
    ("phantom:sphere:radius=10,radius=5", "radius is given twice"),
    ("phantom:sphere:center=1,offset=2", "offset is given twice"),
])
def test_phantom_values_say_what_is_wrong(spec, problem):
    assert_error(run("info", spec), exitcodes.INPUT, f"Error: {spec}: {problem}")


def test_a_level_at_the_maximum_with_nothing_above_is_an_empty_surface(tmp_path):
    np.save(tmp_path / "ramp.npy", np.arange(27, dtype=np.float32).reshape(3, 3, 3))
    out = tmp_path / "m.ply"
    assert_error(run("extract", tmp_path / "ramp.npy", "-l", "26", "-o", out), exitcodes.EMPTY,
                 f"Error: {tmp_path / 'ramp.npy'}: empty surface at level 26: the points at "
                 f"that level enclose no volume (a level below the maximum?)")
    assert not out.exists()
    sheet = np.zeros((8, 8, 8), np.float32)
    sheet[3, 3, 3] = sheet[3:5, 4, 4] = 5  # three points: a double-sided triangle, no volume
    np.save(tmp_path / "sheet.npy", sheet)
    assert_error(run("extract", tmp_path / "sheet.npy", "-l", "5", "-o", out), exitcodes.EMPTY,
                 f"Error: {tmp_path / 'sheet.npy'}: empty surface at level 5: the points at "
                 f"that level enclose no volume (a level below the maximum?)")
    cubic = run("extract", tmp_path / "sheet.npy", "-l", "5", "-s", "48", "--aux", "cubic",
                "-o", tmp_path / "c.ply")  # cubic midpoints rise above the maximum: a surface
    assert cubic.exit_code == 0, cubic.output
    plateau = np.zeros((8, 8, 8), np.int16)
    plateau[2:6, 2:6, 2:6] = 5  # at the maximum too, but a block: 3^3 between its points
    np.save(tmp_path / "plateau.npy", plateau)
    result = run("extract", tmp_path / "plateau.npy", "-l", "5", "-o", out)
    assert result.exit_code == 0, result.output
    assert "volume 27 mm^3" in result.stderr


def test_a_header_and_image_pair_names_its_data_file(tmp_path):
    data = np.arange(216, dtype=np.int16).reshape(6, 6, 6)
    for name in ("short", "absent", "fifo"):
        nib.save(nib.Nifti1Pair(data, np.eye(4)), tmp_path / f"{name}.hdr")
    with open(tmp_path / "short.img", "r+b") as f:
        f.truncate(100)
    os.remove(tmp_path / "absent.img")
    os.remove(tmp_path / "fifo.img")
    os.mkfifo(tmp_path / "fifo.img")
    short, absent, fifo = (tmp_path / f"{name}.hdr" for name in ("short", "absent", "fifo"))
    assert_error(run("info", short), exitcodes.INPUT,
                 f"Error: {short}: the header claims 6x6x6 int16 (432 bytes) but its data file "
                 f"{tmp_path / 'short.img'} holds 100 bytes of data (truncated, or a corrupt "
                 f"header)")
    assert_error(run("info", absent), exitcodes.INPUT,
                 f"Error: {absent}: cannot open its data file {tmp_path / 'absent.img'}: No such "
                 f"file or directory")
    done = subprocess.run([sys.executable, "-m", "mtiso", "info", str(fifo)], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONPATH": ROOT})
    assert done.returncode == exitcodes.INPUT
    assert done.stderr.strip() == (f"Error: {fifo}: its data file {tmp_path / 'fifo.img'} is "
                                   f"not a regular file")


def test_a_huge_scale_factor_keeps_float64_instead_of_inf(tmp_path):
    stored = np.arange(125, dtype=np.int16).reshape(5, 5, 5)
    path = write(tmp_path / "scaled.nii", stored, scl_slope=1e38, scl_inter=0)
    result = run("info", path, "--json")
    assert result.exit_code == 0 and result.stderr == "", result.output  # no overflow warning
    facts = __import__("json").loads(result.stdout)
    assert facts["dtype"] == "float64" and facts["nonfinite"] == 0
    assert facts["range"] == [0.0, pytest.approx(124e38)]
    usual = write(tmp_path / "ct.nii", stored, scl_slope=1, scl_inter=-1024)
    assert mtiso.load(str(usual)).data.dtype == np.float32


@pytest.mark.parametrize("name, shown", [
    ("", "''"),
    ("a\nb.nii", "a\\nb.nii"),
    ("red\x1b[31m.nii", "red\\x1b[31m.nii"),
])
def test_a_file_name_never_breaks_the_one_line_error(tmp_path, name, shown):
    """Empty names are quoted; newlines and escape codes in a name are shown escaped."""
    if name:
        (tmp_path / name).write_bytes(b"junk")
        path, shown = str(tmp_path / name), f"{tmp_path}/{shown}"
    else:
        path = name
    result = run("info", path)
    assert result.exit_code == exitcodes.INPUT, result.output
    assert result.stderr.count("\n") == 1 and "\x1b" not in result.stderr, result.stderr
    assert result.stderr.startswith(f"Error: {shown}: "), result.stderr
