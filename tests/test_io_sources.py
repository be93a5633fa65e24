"""Volumes on storage read a slab at a time (mtiso.io.sources): zarr v2/v3, OME-Zarr,
HDF5, NIfTI through nibabel's proxy, array-likes; their loaders and ``mtiso info``."""

import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from mtiso.cli.main import cli
from mtiso.errors import InputError, SeveralVolumesError, UnavailableError
from mtiso.io import find_loader
from mtiso.io.sources import open_source

NOT_A_SOURCE = "not a zarr store, HDF5 file, NIfTI image or .npy file"

zarr = pytest.importorskip("zarr")
h5py = pytest.importorskip("h5py")
nib = pytest.importorskip("nibabel")


@pytest.fixture(scope="module")
def field():
    """A smooth int16 field whose level-0 surface is a closed blob inside the box."""
    i, j, k = np.meshgrid(*(np.linspace(-1, 1, n) for n in (9, 10, 11)), indexing="ij")
    return (100 * (0.6 - np.sqrt(i ** 2 + 1.3 * j ** 2 + 0.8 * k ** 2))).astype(np.int16)


def write_zarr(path, data, zarr_format, chunks=(4, 4, 4)):
    array = zarr.create_array(str(path), shape=data.shape, chunks=chunks, dtype=data.dtype,
                              zarr_format=zarr_format)
    array[:] = data
    return array


def assert_slabs(source, data):
    """Every slab split of axis 0 reads ``data``'s layers: new, C order, native."""
    n = data.shape[0]
    for first, stop in ((0, n), (0, 1), (n - 1, n), (2, 5)):
        slab = source.read(first, stop)
        assert slab.dtype == source.dtype and slab.dtype.isnative
        assert slab.flags.c_contiguous and slab.flags.owndata and slab.flags.writeable
        np.testing.assert_array_equal(slab, data[first:stop])


def message(err):
    return str(err.value)


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_zarr_round_trip_and_loader(tmp_path, field, zarr_format):
    path = tmp_path / "ct.zarr"
    write_zarr(path, field, zarr_format, chunks=(3, 4, 5))
    source = open_source(path)
    assert (source.format, source.shape, source.chunks) == ("zarr", field.shape, (3, 4, 5))
    assert source.meta["zarr_format"] == zarr_format and source.meta["compressor"] != "none"
    np.testing.assert_array_equal(source.affine, np.eye(4))
    assert_slabs(source, field)
    assert find_loader(path).name == "zarr"
    volume = mtiso.io.load(path)
    assert (volume.format, volume.space) == ("zarr", "physical")
    np.testing.assert_array_equal(volume.data, field)


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_zarr_group_with_one_volume(tmp_path, field, zarr_format):
    group = zarr.open_group(str(tmp_path / "g.zarr"), mode="w", zarr_format=zarr_format)
    group.create_array("labels", shape=(4,), dtype="int32")
    group.create_array("scan", shape=field.shape, dtype=field.dtype)[:] = field
    source = open_source(tmp_path / "g.zarr")
    assert source.meta["array"] == "scan"
    assert_slabs(source, field)
    group.create_array("other", shape=(3, 3, 3), dtype="uint8")
    with pytest.raises(InputError) as err:
        open_source(tmp_path / "g.zarr")
    assert message(err) == (f"{tmp_path / 'g.zarr'}: the zarr group holds 2 3D arrays: name "
                            f"one as {tmp_path / 'g.zarr'}/NAME (other, scan)")
    assert_slabs(open_source(tmp_path / "g.zarr" / "scan"), field)


def write_ome(path, version, levels, axes, global_scale=None):
    """An OME-Zarr image by hand: ``levels`` of (data, scale, translation)."""
    group = zarr.open_group(str(path), mode="w", zarr_format=2 if version == "0.4" else 3)
    datasets = []
    for index, (data, scale, shift) in enumerate(levels):
        group.create_array(str(index), shape=data.shape, dtype=data.dtype,
                           chunks=data.shape)[:] = data
        datasets.append({"path": str(index), "coordinateTransformations": [
            {"type": "scale", "scale": scale}, {"type": "translation", "translation": shift}]})
    multiscale = {"axes": axes, "datasets": datasets}
    if global_scale is not None:
        multiscale["coordinateTransformations"] = [{"type": "scale", "scale": global_scale}]
    if version == "0.4":
        group.attrs["multiscales"] = [{"version": "0.4", **multiscale}]
    else:
        group.attrs["ome"] = {"version": "0.5", "multiscales": [multiscale]}


SPACE_AXES = [{"name": name, "type": "space", "unit": "micrometer"} for name in "zyx"]


@pytest.mark.parametrize("version", ["0.4", "0.5"])
def test_ome_zarr_levels_and_their_affines(tmp_path, field, version):
    coarse = field[::2, ::2, ::2]
    path = tmp_path / "image.ome.zarr"
    write_ome(path, version, [(field[None], [1, 0.5, 0.6, 0.7], [0, 10, 20, 30]),
                              (coarse[None], [1, 1.0, 1.2, 1.4], [0, 10.25, 20.3, 30.35])],
              [{"name": "c", "type": "channel"}] + SPACE_AXES, global_scale=[1, 2, 2, 2])
    for level, data, scale, shift in ((0, field, [0.5, 0.6, 0.7], [10, 20, 30]),
                                      (1, coarse, [1.0, 1.2, 1.4], [10.25, 20.3, 30.35])):
        source = open_source(path, level=level)
        assert (source.format, source.shape, source.space) == ("ome-zarr", data.shape,
                                                               "physical")
        expected = np.diag([*(2 * np.array(scale)), 1.0])
        expected[:3, 3] = 2 * np.array(shift)  # the image's scale applies after the level's
        np.testing.assert_allclose(source.affine, expected)
        assert_slabs(source, data)
    ome = source.meta["ome"]
    assert (ome["version"], ome["level"], ome["axes"]) == (version, 1, "c,z,y,x")
    assert [entry["shape"] for entry in ome["levels"]] == [list(field.shape),
                                                           list(coarse.shape)]
    assert ome["levels"][1]["scale"] == [2.0, 2.4, 2.8] and ome["units"] == ["micrometer"] * 3
    assert mtiso.io.load(path).format == "ome-zarr"
    with pytest.raises(InputError) as err:
        open_source(path, level=2)
    assert message(err) == (f"{path}: resolution level 2 out of range: the image has 2 "
                            f"levels (0..1)")


def test_ome_zarr_time_is_chosen_and_channels_refused(tmp_path, field):
    frames = np.stack([field, field + 1, field + 2])
    path = tmp_path / "t.zarr"
    write_ome(path, "0.5", [(frames[:, None], [1, 1, 1, 1, 1], [0] * 5)],
              [{"name": "t", "type": "time"}, {"name": "c", "type": "channel"}] + SPACE_AXES)
    with pytest.raises(SeveralVolumesError) as err:
        open_source(path)
    assert err.value.volumes == 3
    source = open_source(path, volume_index=2)
    assert (source.meta["volume_index"], source.meta["volumes"]) == (2, 3)
    assert_slabs(source, frames[2])
    with pytest.raises(InputError) as err:
        open_source(path, volume_index=3)
    assert message(err) == f"{path}: volume index 3 out of range 0..2"
    write_ome(path, "0.5", [(frames[None], [1] * 5, [0] * 5)],
              [{"name": "t", "type": "time"}, {"name": "c", "type": "channel"}] + SPACE_AXES)
    with pytest.raises(InputError) as err:
        open_source(path)
    assert message(err) == (f"{path}: axis 'c' (channel) has 3 entries: mtiso reads one "
                            f"scalar volume (only a time axis is chosen, by --volume-index)")


def test_hdf5_with_and_without_dataset_path(tmp_path, field):
    path = tmp_path / "scan.h5"
    with h5py.File(path, "w") as file:
        file.create_dataset("data/volume", data=field, chunks=(3, 5, 5), compression="gzip")
        file.create_dataset("spacing", data=[1.0, 1.0, 2.0])
    for given in (str(path), f"{path}:/data/volume"):
        source = open_source(given)
        assert (source.path, source.format, source.chunks) == (f"{path}:/data/volume",
                                                               "hdf5", (3, 5, 5))
        assert source.meta["compressor"] == "gzip (4)"
        assert_slabs(source, field)
    assert find_loader(f"{path}:/data/volume").name == "hdf5"
    np.testing.assert_array_equal(mtiso.io.load(f"{path}:/data/volume").data, field)
    del source  # its open handle: HDF5 opens a file once per process, read-only here
    with h5py.File(path, "a") as file:
        file.create_dataset("copy", data=field)
    with pytest.raises(InputError) as err:
        open_source(path)
    assert message(err) == (f"{path}: 2 3D datasets: choose one as {path}:/NAME "
                            f"(/copy, /data/volume)")


def test_nifti_through_the_proxy(tmp_path, field):
    affine = np.array([[0, -2, 0, 10], [3, 0, 0, -5], [0, 0, 1.5, 7], [0, 0, 0, 1.0]])
    scaled = nib.Nifti1Image(field, affine)
    scaled.header.set_slope_inter(0.25, -3)
    frames = nib.Nifti1Image(np.stack([field, -field], axis=-1), affine)
    for name, image, index, dtype in (("plain.nii.gz", nib.Nifti1Image(field, affine), None,
                                       np.int16),
                                      ("scaled.nii.gz", scaled, None, np.float32),
                                      ("scaled.nii", scaled, None, np.float32),
                                      ("frames.nii.gz", frames, 1, np.int16)):
        path = tmp_path / name
        nib.save(image, path)
        source = open_source(path, volume_index=index)
        expected = nib.load(path).get_fdata()
        expected = expected if index is None else expected[..., index]
        assert (source.format, source.space, source.dtype) == ("nifti", "RAS", dtype)
        np.testing.assert_array_equal(source.affine, nib.load(path).affine)
        np.testing.assert_array_equal(source.read(3, 7), expected[3:7].astype(dtype))
        assert_slabs(source, mtiso.io.load(path, volume_index=index).data)


def test_array_likes_and_their_types(tmp_path, field):
    import dask.array as da

    with h5py.File(tmp_path / "a.h5", "w") as file:
        file.create_dataset("v", data=field)
    memmap = np.lib.format.open_memmap(tmp_path / "m.npy", mode="w+", dtype=field.dtype,
                                       shape=field.shape)
    memmap[:] = field
    affine = np.diag([2.0, 3.0, 4.0, 1.0])
    for array in (field, memmap, write_zarr(tmp_path / "z.zarr", field, 3),
                  da.from_array(field, chunks=(4, 5, 6))):
        source = open_source(array, affine=affine)
        assert source.format == "array" and source.path == "<array>"
        np.testing.assert_array_equal(source.affine, affine)
        assert_slabs(source, field)
        assert not np.shares_memory(source.read(0, 2), field)
    assert open_source(da.from_array(field, chunks=(4, 5, 6))).chunks == (4, 5, 6)
    with h5py.File(tmp_path / "a.h5") as file:
        source = open_source(file["v"])  # an h5py handle does not pickle: opened by name
    assert source.format == "hdf5" and source.path == f"{tmp_path / 'a.h5'}:/v"
    assert_slabs(pickle.loads(pickle.dumps(source)), field)
    for stored, kernel in ((bool, np.uint8), (np.int8, np.int16), (np.float16, np.float32),
                           (np.uint32, np.float64), (">i2", np.int16)):
        source = open_source(field.astype(stored))
        assert source.dtype == kernel
        np.testing.assert_array_equal(source.read(1, 3), field.astype(stored)[1:3])
    for text in (np.zeros((2, 2, 2), "U3"), np.zeros((2, 2, 2), [("a", "i2")])):
        with pytest.raises(InputError, match=r"^<array>: voxel type .+ is not a real number "
                                             r"type$"):
            open_source(text)
    four = np.stack([field, field + 5])
    assert_slabs(open_source(four, volume_index=1), four[1])
    assert_slabs(open_source(field[None, None]), field)


@pytest.mark.parametrize("kind", ["zarr", "hdf5", "nifti", "array"])
def test_a_source_pickles_without_its_open_file(tmp_path, field, kind):
    if kind == "zarr":
        path = tmp_path / "p.zarr"
        write_zarr(path, field, 3)
    elif kind == "hdf5":
        path = tmp_path / "p.h5"
        with h5py.File(path, "w") as file:
            file.create_dataset("v", data=field)
    elif kind == "nifti":
        path = tmp_path / "p.nii.gz"
        nib.save(nib.Nifti1Image(field, np.eye(4)), path)
    source = open_source(field if kind == "array" else path)
    source.read(0, 1)
    assert source._handle is not None
    copy = pickle.loads(pickle.dumps(source))
    assert copy._handle is None
    assert_slabs(copy, field)


def corrupt(tmp_path, field, case):
    """A bad input for ``case``: (path, open_source options, the problem)."""
    if case == "missing":
        return tmp_path / "none.zarr", {}, "no such file or directory"
    if case == "text":
        (tmp_path / "notes.txt").write_text("hello")
        return tmp_path / "notes.txt", {}, NOT_A_SOURCE
    if case == "folder":
        (tmp_path / "empty").mkdir()
        return (tmp_path / "empty", {}, f"{NOT_A_SOURCE} (a folder without .zarray, .zgroup or "
                                        f"zarr.json)")
    if case in ("dataset", "group", "no volume", "flat"):
        path = tmp_path / "s.h5"
        with h5py.File(path, "w") as file:
            file.create_dataset("grid/image", data=field[0])
            if case != "no volume":
                file.create_dataset("vol", data=field)
        if case == "no volume":
            return path, {}, "no 3D dataset in the file (datasets: /grid/image (10x11))"
        name = {"dataset": "/nope", "group": "/grid", "flat": "/grid/image"}[case]
        problem = {"dataset": "no dataset /nope in the file (3D datasets: /vol)",
                   "group": "/grid is a group, not a dataset (3D datasets: /vol)",
                   "flat": "not a 3D volume (shape 10x11)"}[case]
        return f"{path}:{name}", {}, problem
    if case == "not hdf5":
        (tmp_path / "x.txt").write_text("hello")
        return (f"{tmp_path / 'x.txt'}:/data", {}, f"not an HDF5 file: only HDF5 files take "
                                                   f"':/dataset' ({tmp_path / 'x.txt'})")
    if case in ("complex", "2D", "level", "index", "5D"):
        data = {"complex": field.astype(np.complex64), "2D": field[0],
                "5D": np.zeros((2, 2, 3, 3, 3), np.uint8)}.get(case, field)
        write_zarr(tmp_path / "c.zarr", data, 3, chunks=data.shape)
        problem = {"complex": "voxel type complex64 is not a real number type",
                   "2D": "not a 3D volume (shape 10x11)",
                   "5D": "not a 3D volume (shape 2x2x3x3x3)",
                   "level": "resolution level 1 applies only to OME-Zarr images",
                   "index": "3D image: --volume-index 0 applies only to 4D images"}[case]
        options = {"level": {"level": 1}, "index": {"volume_index": 0}}.get(case, {})
        return tmp_path / "c.zarr", options, problem
    scale = {"nan": float("nan"), "singular": 0.0}[case]
    write_ome(tmp_path / "o.zarr", "0.4", [(field, [1.0, scale, 1.0], [0, 0, 0])], SPACE_AXES)
    return tmp_path / "o.zarr", {}, {
        "nan": "the affine holds NaN or infinite values",
        "singular": "the affine is singular (its 3x3 part has determinant 0): no world "
                    "position for the voxels"}[case]


@pytest.mark.parametrize("case", ["missing", "text", "folder", "dataset", "group",
                                  "no volume", "flat", "not hdf5", "complex", "2D", "level",
                                  "index", "5D", "nan", "singular"])
def test_every_bad_input_is_one_line_naming_it(tmp_path, field, case):
    path, options, problem = corrupt(tmp_path, field, case)
    with pytest.raises(InputError) as err:
        open_source(path, **options)
    assert message(err) == f"{path}: {problem}"


def test_bad_arguments_are_value_errors(field):
    source = open_source(field)
    for first, stop, problem in ((-1, 2, "first must be in 0..8, got -1"),
                                 (9, 10, "first must be in 0..8, got 9"),
                                 (2, 2, "stop must be in 3..9, got 2"),
                                 (0, 10, "stop must be in 1..9, got 10")):
        with pytest.raises(ValueError, match=f"^{problem}$"):
            source.read(first, stop)
    with pytest.raises(ValueError, match="^level must be a non-negative integer, got -1$"):
        open_source(field, level=-1)
    with pytest.raises(ValueError, match="^affine applies only to array-likes"):
        open_source("x.zarr", affine=np.eye(4))
    with pytest.raises(ValueError, match="^path must be a path or an array-like"):
        open_source(3)


def test_missing_packages_name_the_extra(tmp_path, field, monkeypatch):
    write_zarr(tmp_path / "z.zarr", field, 2)
    monkeypatch.setitem(sys.modules, "zarr", None)  # import zarr raises ImportError
    with pytest.raises(UnavailableError) as err:
        open_source(tmp_path / "z.zarr")
    assert message(err) == (f"{tmp_path / 'z.zarr'}: reading this input needs the Python "
                            f"package zarr: pip install 'mtiso[scale]'")
    blocked = "import sys; sys.modules.update(zarr=None, h5py=None, dask=None); "
    subprocess.run([sys.executable, "-c", blocked + "import mtiso, mtiso.io.sources, "
                    "mtiso.cli.info"], check=True, timeout=120)


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_info_reads_metadata_only(tmp_path, field):
    path = tmp_path / "image.zarr"
    write_ome(path, "0.4", [(field, [0.5, 0.5, 1.0], [1, 2, 3]),
                            (field[::2, ::2, ::2], [1.0, 1.0, 2.0], [1, 2, 3])], SPACE_AXES)
    (path / "0" / "0.0.0").unlink()  # a missing chunk reads as zeros; info reads none
    result = run("info", path, "--json")
    assert result.exit_code == 0, result.output
    facts = json.loads(result.stdout)
    assert (facts["format"], facts["shape"], facts["chunks"]) == ("ome-zarr",
                                                                  list(field.shape),
                                                                  list(field.shape))
    assert facts["zarr_format"] == 2 and facts["spacing"] == [0.5, 0.5, 1.0]
    assert [level["scale"] for level in facts["ome"]["levels"]] == [[0.5, 0.5, 1.0],
                                                                    [1.0, 1.0, 2.0]]
    assert "range" not in facts
    text = run("info", path).stdout
    assert "  level 1:" in text and "5 x 5 x 6, scale 1 x 1 x 2" in text
    h5 = tmp_path / "scan.h5"
    with h5py.File(h5, "w") as file:
        file.create_dataset("v", data=np.stack([field, field]), chunks=(1, 3, 5, 5))
    facts = json.loads(run("info", f"{h5}:/v", "--json").stdout)  # every volume's alike
    assert (facts["dataset"], facts["volumes"], facts["chunks"]) == ("/v", 2, [3, 5, 5])
    assert "chunks:" in run("info", f"{h5}:/v", "--volume-index", "1").stdout


def test_extract_on_zarr_and_hdf5_matches_the_array(tmp_path, field):
    write_zarr(tmp_path / "ct.zarr", field, 3)
    with h5py.File(tmp_path / "ct.h5", "w") as file:
        file.create_dataset("scan/ct", data=field)
    np.save(tmp_path / "ct.npy", field)
    outputs = []
    for index, given in enumerate(("ct.npy", "ct.zarr", "ct.h5:/scan/ct")):
        out = tmp_path / f"{index}.ply"
        result = run("extract", tmp_path / given, "-l", "0", "-o", out, "-q")
        assert result.exit_code == 0, result.output
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]
    result = run("extract", tmp_path / "ct.zarr", "-l", "0", "--out-dir", tmp_path / "out", "-q")
    assert result.exit_code == 0 and os.listdir(tmp_path / "out") == ["ct.ply"]  # {stem}
    result = run("extract", f"{tmp_path / 'ct.h5'}:/nope", "-o", tmp_path / "x.ply")
    assert result.exit_code == 3 and "no dataset /nope in the file" in result.stderr
    assert not os.path.exists(tmp_path / "x.ply")


def test_the_commands_take_the_resolution_level(tmp_path, field):
    """``--resolution N`` picks the OME-Zarr level for extract (in memory and by slabs,
    the same file) and info; other inputs refuse it."""
    coarse = field[::2, ::2, ::2]
    path = tmp_path / "image.ome.zarr"
    write_ome(path, "0.4", [(field, [0.5, 0.6, 0.7], [10, 20, 30]),
                            (coarse, [1.0, 1.2, 1.4], [10.25, 20.3, 30.35])], SPACE_AXES)
    level = float(np.median(coarse))
    for name, extra in (("whole.ply", []), ("slabs.ply", ["--block", "2"])):
        done = run("extract", path, "--resolution", "1", "-l", level, "-o", tmp_path / name,
                   "-q", *extra)
        assert done.exit_code == 0, done.output
    assert (tmp_path / "whole.ply").read_bytes() == (tmp_path / "slabs.ply").read_bytes()
    source = open_source(path, level=1)
    expected = mtiso.extract(source.read(0, coarse.shape[0]), level, affine=source.affine,
                             close=True)
    header = (tmp_path / "whole.ply").read_bytes()[:300].decode(errors="replace")
    assert f"element face {len(expected.faces)}\n" in header
    done = run("info", path, "--resolution", "1", "--json")
    assert json.loads(done.output)["shape"] == list(coarse.shape)
    np.save(tmp_path / "v.npy", field)
    done = run("extract", tmp_path / "v.npy", "--resolution", "1", "-l", level, "-o",
               tmp_path / "n.ply")
    assert done.exit_code == 3 and "option 'resolution' does not apply to npy input" in \
        done.output, done.output
