"""extract_chunked and measure_chunked (issue 17): extract's mesh byte for byte from slabs
read one at a time, on dask's threads, without dask, and on a dask.distributed cluster;
the mesh file written in place by the slabs; the topology counted slab by slab."""

import json
import os
import re
import sys
from collections import Counter

import numpy as np
import pytest
from click.testing import CliRunner

import mtiso
from array_source import ArraySource
from mtiso.analysis.mesh import mesh_topology
from mtiso.analysis.report import degenerate_area
from mtiso.chunked import extract_chunked, measure_chunked
from mtiso.cli.main import cli
from mtiso.errors import EmptySurfaceError, OutputError
from mtiso.io.export import BlockFile, ply_face_records, ply_header, save

SCHEMES = list(mtiso.SCHEMES)
TOPOLOGY = ("boundary_edges", "nonmanifold_edges", "misoriented_edges", "degenerate_faces")


def smooth_field(shape, seed):
    """A smooth random field with folds (a few random plane waves) and noise."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij"), -1)
    waves = sum(np.sin(grid @ rng.normal(0, 3, 3) + rng.uniform(0, 6)) for _ in range(3))
    return waves + 0.05 * rng.standard_normal(shape)


def same_mesh(a, b):
    return a.vertices.tobytes() == b.vertices.tobytes() and a.faces.tobytes() == b.faces.tobytes()


@pytest.mark.parametrize("aux", ["linear", "cubic"])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_slabs_give_extract_byte_for_byte(scheme, aux):
    """Random fields (float32, and int16 with many ties) in random slabs, 1-layer slabs
    and one slab for all among them, open and closed: the same bytes as extract, the same
    measures, and the topology of the whole mesh (merged by position) counted by slabs."""
    rng = np.random.default_rng(SCHEMES.index(scheme) * 2 + (aux == "cubic"))
    for case, block in enumerate([1, int(rng.integers(2, 5)), 100]):
        shape = tuple(int(n) for n in rng.integers(4, 11, 3))
        field = smooth_field(shape, case)
        volume = field.astype(np.float32) if case % 2 == 0 else np.round(3 * field).astype(
            np.int16)
        level = 0.25 if case % 2 == 0 else 1.0  # a tie with the int16 values
        for close in (False, True):
            options = dict(scheme=scheme, aux=aux, close=close)
            whole = mtiso.extract(volume, level, **options)
            source = ArraySource(volume)
            result = extract_chunked(source, level, block=block, topology=True, **options)
            assert same_mesh(result.surface, whole), (block, close)
            assert (result.vertices, result.faces) == (len(whole.vertices), len(whole.faces))
            topology = mesh_topology(whole.vertices, whole.faces,  # the report's threshold
                                     degenerate_area=degenerate_area((1.0, 1.0, 1.0)))
            assert {k: result.mesh[k] for k in TOPOLOGY} == {k: topology[k] for k in TOPOLOGY}
            assert result.area == pytest.approx(whole.area, rel=1e-9)
            if close:
                assert result.volume == pytest.approx(whole.volume, rel=1e-9, abs=1e-9)
            assert result.bounds == (tuple(whole.vertices.min(axis=0)),
                                     tuple(whole.vertices.max(axis=0)))
            # a task reads its slab, one cell layer more each side and the kernels' halo
            cubic = aux == "cubic" and scheme not in ("5e", "5o", "6")
            assert max(b - a for a, b in source.reads) <= block + (8 if cubic else 6)
            measured = measure_chunked(ArraySource(volume), level, block=block, **options)
            expected = mtiso.measure(volume, level, **options)
            assert measured.faces == expected.faces
            assert measured.area == pytest.approx(expected.area, rel=1e-9)
            assert measured.volume == pytest.approx(expected.volume, rel=1e-9, abs=1e-9)


def test_closed_surfaces_are_watertight_and_wound_out():
    volume = smooth_field((14, 12, 13), 7).astype(np.float32)
    result = extract_chunked(ArraySource(volume), 0.5, close=True, block=3, topology=True)
    assert result.mesh == {"boundary_edges": 0, "nonmanifold_edges": 0, "misoriented_edges": 0,
                           "degenerate_faces": 0, "watertight": True}
    assert result.volume > 0
    opened = extract_chunked(ArraySource(volume), 0.5, block=3, topology=True)
    assert opened.mesh["boundary_edges"] > 0 and not opened.mesh["watertight"]


def test_inside_below_and_world_affines():
    """inside "below" (negated slabs), and an affine with a negative determinant
    (winding flipped): extract's bytes."""
    volume = np.round(3 * smooth_field((9, 10, 8), 3)).astype(np.int16)
    affine = np.array([[-0.5, 0, 0, 10], [0, 0.7, 0.1, -3], [0, 0, 1.2, 4], [0, 0, 0, 1]])
    for options in (dict(inside="below"), dict(affine=affine), dict(affine=affine, close=True,
                                                                     inside="below")):
        whole = mtiso.extract(volume, 1.0, **options)
        source = ArraySource(volume, affine=options.get("affine"))
        result = extract_chunked(source, 1.0, block=2, topology=True,
                                 **{k: v for k, v in options.items() if k != "affine"})
        assert same_mesh(result.surface, whole)
        if options.get("close"):
            assert result.volume == pytest.approx(whole.volume, rel=1e-9)
            assert result.mesh["boundary_edges"] == 0 and result.mesh["misoriented_edges"] == 0


def test_uint8_closed_below_widens_the_background():
    """uint8 at level 0 inside "below": the padding must be below -0 after negation, in a
    wider type (extract's rule), found from the slabs' extremes."""
    volume = np.zeros((6, 5, 7), np.uint8)
    volume[2:4, 1:3, 2:5] = 9
    whole = mtiso.extract(volume, 3, close=True, inside="below")
    assert same_mesh(extract_chunked(ArraySource(volume), 3, close=True, inside="below",
                                     block=1).surface, whole)


@pytest.mark.parametrize("suffix", [".ply", ".stl"])
def test_written_in_place_equals_save(tmp_path, suffix):
    volume = smooth_field((16, 11, 12), 5).astype(np.float32)
    whole = mtiso.extract(volume, 0.2, close=True)
    save(whole, tmp_path / f"whole{suffix}", space="RAS")
    target = tmp_path / f"blocks{suffix}"
    result = extract_chunked(ArraySource(volume), 0.2, close=True, block=4, output=target,
                             space="RAS")
    assert result.surface is None and result.output == str(target)
    assert target.read_bytes() == (tmp_path / f"whole{suffix}").read_bytes()
    assert sorted(os.listdir(tmp_path)) == [f"blocks{suffix}", f"whole{suffix}"]


def test_an_existing_file_is_kept_and_nothing_is_left(tmp_path):
    volume = smooth_field((8, 8, 8), 1)
    target = tmp_path / "mesh.ply"
    target.write_bytes(b"mine")
    with pytest.raises(OutputError, match="exists"):
        extract_chunked(ArraySource(volume), 0.0, output=target)
    assert target.read_bytes() == b"mine" and os.listdir(tmp_path) == ["mesh.ply"]
    extract_chunked(ArraySource(volume), 0.0, output=target, force=True)
    assert target.read_bytes().startswith(b"ply\n")
    with pytest.raises(OutputError, match=r"a mesh written by blocks is binary \.ply or \.stl"):
        extract_chunked(ArraySource(volume), 0.0, output=tmp_path / "mesh.obj")
    os.mkfifo(tmp_path / "fifo.ply")
    with pytest.raises(OutputError, match="is not a regular file: a mesh written by blocks"):
        extract_chunked(ArraySource(volume), 0.0, output=tmp_path / "fifo.ply")
    assert sorted(os.listdir(tmp_path)) == ["fifo.ply", "mesh.ply"]


def test_a_failing_slab_leaves_no_file(tmp_path):
    """A read that fails after other slabs were spilled: the error reaches the caller
    and the spills are removed."""
    class Failing(ArraySource):
        def read(self, first, stop):
            if len(self.reads) > 3:
                raise OSError("the disk went away")
            return super().read(first, stop)

    with pytest.raises(OSError, match="the disk went away"):
        extract_chunked(Failing(smooth_field((12, 8, 8), 2)), 0.0, block=2,
                        output=tmp_path / "m.ply", workers=1)
    assert os.listdir(tmp_path) == []


def test_empty_surface_writes_nothing(tmp_path):
    with pytest.raises(EmptySurfaceError, match="nothing crosses level 5"):
        extract_chunked(ArraySource(np.zeros((5, 5, 5))), 5.0, output=tmp_path / "m.ply")
    assert os.listdir(tmp_path) == []


def test_arguments_are_checked():
    source = ArraySource(np.zeros((4, 4, 4)))
    for options, message in ((dict(block=0), "block must be a positive integer, got 0"),
                             (dict(block=2.5), "block must be a positive integer, got 2.5"),
                             (dict(workers=0), "workers must be a positive integer, got 0"),
                             (dict(threads_per_task=True),
                              "threads_per_task must be a positive integer, got True"),
                             (dict(scheme="7"), "unknown scheme"),
                             (dict(aux="quintic"), "unknown aux 'quintic'"),
                             (dict(inside="left"), "inside must be 'above' or 'below'")):
        with pytest.raises(ValueError, match=message):
            extract_chunked(source, 0.5, **options)
    with pytest.raises(ValueError, match="at least 2 points per axis"):
        extract_chunked(ArraySource(np.zeros((1, 4, 4))), 0.5)


def test_progress_threads_and_no_dask(monkeypatch, tmp_path):
    """Progress counts every task (one per slab, one more per slab to write a file); the
    bytes are the same with 1 or 2 numba threads per task, and one task after another
    when dask is not installed."""
    volume = smooth_field((13, 9, 10), 4)
    whole = mtiso.extract(volume, 0.1)
    seen = []
    result = extract_chunked(ArraySource(volume), 0.1, block=3, threads_per_task=2,
                             progress=lambda done, total: seen.append((done, total)))
    assert seen == [(n, 4) for n in range(1, 5)]  # 4 slabs
    assert same_mesh(result.surface, whole)
    seen.clear()
    extract_chunked(ArraySource(volume), 0.1, block=3, output=tmp_path / "m.ply",
                    progress=lambda done, total: seen.append((done, total)))
    assert seen == [(n, 8) for n in range(1, 9)]
    monkeypatch.setitem(sys.modules, "dask", None)  # import dask fails
    result = extract_chunked(ArraySource(volume), 0.1, block=3, threads_per_task=1)
    assert same_mesh(result.surface, whole)


def test_on_a_distributed_cluster(tmp_path):
    """Two worker processes (the plan and the source pickled to them): the same mesh,
    gathered and written in place."""
    distributed = pytest.importorskip("distributed")
    volume = smooth_field((15, 10, 9), 6).astype(np.float32)
    whole = mtiso.extract(volume, 0.3, close=True)
    save(whole, tmp_path / "whole.ply")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        result = extract_chunked(ArraySource(volume), 0.3, close=True, block=3, client=client)
        assert same_mesh(result.surface, whole)
        extract_chunked(ArraySource(volume), 0.3, close=True, block=4, client=client,
                        output=tmp_path / "blocks.ply")
    assert (tmp_path / "blocks.ply").read_bytes() == (tmp_path / "whole.ply").read_bytes()


def test_ply_indices_widen_then_refuse(tmp_path):
    """Up to 2^31 vertices PLY's indices are int, as every reader takes; then uint; past
    2^32 the file is refused, with nothing written."""
    assert "property list uchar int vertex_indices" in ply_header(2**31, 1)
    assert "property list uchar uint vertex_indices" in ply_header(2**31 + 1, 1)
    records = ply_face_records(np.array([[2**31 + 5, 0, 1]]), 2**31 + 6)
    assert records[0, 1:5].view("<u4")[0] == 2**31 + 5
    with pytest.raises(ValueError, match="PLY's widest vertex index"):
        ply_header(2**32 + 1, 1)
    for name, counts, message in (
            ("huge.ply", (2**32 + 1, 10), "numbers at most 4294967296"),
            ("huge.stl", (3, 2**32), "binary STL counts at most 4294967295")):
        file = BlockFile(tmp_path / name)
        with pytest.raises(OutputError, match=f"{message}: nothing written"):
            file.allocate(*counts)
        file.discard()
    assert os.listdir(tmp_path) == []


def ball(n, radius):
    x = np.arange(n) - (n - 1) / 2
    return radius - np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + x[None, None, :] ** 2)


def test_close_reads_the_volume_once_unless_the_border_is_inside():
    """With linear aux values close's background is a guess (from the first layer)
    checked afterwards: a ball inside the box (no cut next to the padding) is read once,
    slab by slab; a ball cut by the box is read again where it meets the border, with
    the true background (the volume's minimum, which the first layer does not hold
    here): extract's bytes either way."""
    for radius, read_again in ((6.0, False), (11.0, True)):
        volume = ball(20, radius).astype(np.float32)
        volume[10, 10, 10] = -100  # the minimum, inside
        source = ArraySource(volume)
        result = extract_chunked(source, 0.0, close=True, block=4)
        assert same_mesh(result.surface, mtiso.extract(volume, 0.0, close=True))
        assert source.reads[0] == (0, 1)  # the guess
        assert (len(source.reads) > result.slabs + 1) == read_again, (radius, source.reads)


class ChunkedSource(ArraySource):
    """An ArraySource stored in chunks of ``depth`` layers (as zarr's): reads are
    counted per row of chunks they decode."""

    def __init__(self, array, depth):
        super().__init__(array)
        self.chunks, self.path = (depth,) + self.shape[1:], "chunked-test-source"

    def decoded_rows(self):
        depth = self.chunks[0]
        return Counter(row for a, b in self.reads for row in range(a // depth,
                                                                   (b - 1) // depth + 1))


@pytest.mark.parametrize("close", [False, True])
@pytest.mark.parametrize("aux", ["linear", "cubic"])
def test_each_row_of_chunks_is_decoded_once(aux, close):
    """Slabs start where rows of storage chunks do (the block rounded to a multiple of
    their depth), and the few layers of a neighbouring row that a slab's halo needs come
    from the row's decoded edges: every row is decoded once (twice for closed cubic
    aux values: their background is found by a pass of its own)."""
    volume = smooth_field((60, 9, 10), 8).astype(np.float32)
    volume[[0, -1]] = volume[:, [0, -1]] = volume[:, :, [0, -1]] = -5  # no cut at the border:
    source = ChunkedSource(volume, 12)  # close extracts no slab again
    options = dict(scheme="24", aux=aux, close=close)
    result = extract_chunked(source, 0.1, block=20, workers=2, **options)
    assert same_mesh(result.surface, mtiso.extract(volume, 0.1, **options))
    assert result.slabs == 3 + close  # 24 layers a slab (with close: and the padding's)
    passes = 2 if close and aux == "cubic" else 1
    assert set(source.decoded_rows().values()) == {passes}, source.reads


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A blob with folds (int16) as a zarr store, an HDF5 dataset and a .npy file."""
    zarr = pytest.importorskip("zarr")
    h5py = pytest.importorskip("h5py")
    folder = tmp_path_factory.mktemp("stored")
    volume = np.round(100 * smooth_field((19, 14, 16), 9)).astype(np.int16)
    zarr.create_array(folder / "v.zarr", shape=volume.shape, chunks=(8, 8, 8),
                      dtype=volume.dtype)[:] = volume
    with h5py.File(folder / "v.h5", "w") as f:
        f.create_dataset("scan/volume", data=volume, chunks=(4, 14, 16))
    np.save(folder / "v.npy", volume)
    return folder, volume


@pytest.mark.parametrize("name", ["v.zarr", "v.h5:/scan/volume", "v.npy"])
@pytest.mark.parametrize("close", ["--close", "--no-close"])
def test_the_command_writes_extracts_bytes(stored, tmp_path, name, close):
    """``mtiso extract INPUT --block N`` writes the file ``mtiso extract INPUT`` writes,
    and its report has what is summed by slabs, the same as the whole mesh's report."""
    folder, _ = stored
    source = folder / name if ":" not in name else f"{folder / name.split(':')[0]}:/scan/volume"
    whole, blocks = tmp_path / "whole.ply", tmp_path / "blocks.ply"
    done = run("extract", source, "-l", "20", close, "-o", whole, "--report",
               tmp_path / "whole.json", "-q")
    assert done.exit_code == 0, done.stderr
    done = run("extract", source, "-l", "20", close, "--block", "5", "-o", blocks, "--report",
               tmp_path / "blocks.json", "-q")
    assert done.exit_code == 0, done.stderr
    assert done.stderr == "" and done.stdout == ""
    assert blocks.read_bytes() == whole.read_bytes()
    wanted, got = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("whole", "blocks"))
    for key in ("vertices", "faces", "watertight", "boundary_edges", "nonmanifold_edges",
                "misoriented_edges", "degenerate_faces"):
        assert got["mesh"][key] == wanted["mesh"][key], key
    if close == "--close":  # an open surface's volume depends on the origin of its cones
        assert got["volume"] == pytest.approx(wanted["volume"], rel=1e-9)
    assert got["area"] == pytest.approx(wanted["area"], rel=1e-9)
    assert got["voxel_volume"] == wanted["voxel_volume"]
    assert set(got["not_computed"]) >= {"components", "estimate"}
    assert got["chunked"]["slabs"] > 1


def test_the_command_says_what_it_cannot_do(stored, tmp_path):
    folder, _ = stored
    source = folder / "v.zarr"
    out = tmp_path / "m.ply"
    for args, code, message in (
            (["-l", "20", "--block", "4", "--smooth", "3", "-o", out], 2,
             "Option '--smooth' does not apply with --block."),
            (["-l", "20", "--block", "4", "-o", tmp_path / "m.obj"], 2,
             "--block writes binary .ply or .stl"),
            (["--block", "4", "-o", out], 2, "a chunked extraction (--block) needs a numeric "
                                             "--level"),
            (["-l", "20", "--block", "4"], 2, "nothing to write"),
            (["-l", "5000", "--block", "4", "-o", out], 4,
             "nothing crosses level 5000: empty surface"),
    ):
        done = run("extract", source, *args)
        assert done.exit_code == code, (args, done.stderr)
        assert message in done.stderr, done.stderr
        assert code == 2 or done.stderr.count("\n") == 1, done.stderr  # usage: with usage
    done = run("extract", folder / "missing.zarr", "-l", "20", "--block", "4", "-o", out)
    assert done.exit_code == 3 and "missing.zarr: no such file or directory" in done.stderr
    out.write_bytes(b"mine")
    done = run("extract", source, "-l", "20", "--block", "4", "-o", out)
    assert done.exit_code == 5 and "exists (use --force to overwrite)" in done.stderr
    assert out.read_bytes() == b"mine" and os.listdir(tmp_path) == ["m.ply"]


def test_json_and_summary(stored, tmp_path):
    folder, _ = stored
    done = run("extract", folder / "v.npy", "-l", "20", "--block", "4", "--json")
    assert done.exit_code == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["mesh"]["watertight"] is True and report["output"] is None
    assert report["input"]["format"] == "npy"
    done = run("extract", folder / "v.npy", "-l", "20", "--block", "4", "-o", tmp_path / "m.stl")
    assert done.exit_code == 0
    assert re.fullmatch(r".*m\.stl: \d+ vertices, \d+ triangles, level 20, scheme 6, aux linear, "
                        r"space physical, volume [\d.e+]+ mm\^3, area [\d.e+]+ mm\^2, \d+ slabs\n",
                        done.stderr), done.stderr


def test_rows_too_big_to_keep_are_read_by_their_edges(monkeypatch):
    """A row bigger than ROW_BYTES is not kept for its slab: a neighbour that comes first
    reads only the edge it needs (and the row's slab decodes it once more): the same
    bytes; a row is decoded at most by its slab and its two neighbours."""
    from mtiso.chunked import _RowEdges

    monkeypatch.setattr(_RowEdges, "ROW_BYTES", 0)
    volume = smooth_field((60, 9, 10), 11).astype(np.float32)
    source = ChunkedSource(volume, 12)
    result = extract_chunked(source, 0.1, block=12, workers=2)
    assert same_mesh(result.surface, mtiso.extract(volume, 0.1))
    assert max(source.decoded_rows().values()) <= 3
    assert max(b - a for a, b in source.reads) <= 12


def test_a_bar_over_the_tasks_on_a_terminal(stored, tmp_path, monkeypatch):
    """On a terminal a bar counts the slabs' tasks (two passes for a file) on stderr;
    ``-q`` silences it."""
    import mtiso.cli.extract as command

    monkeypatch.setattr(command, "on_terminal", lambda: True)
    folder, volume = stored
    args = ["extract", folder / "v.npy", "-l", "20", "--block", "6", "-o", tmp_path / "m.ply"]
    done = run(*args)
    slabs = len(range(0, volume.shape[0] + 1, 6))  # closed: the padded lattice's cells
    assert done.exit_code == 0 and f"{2 * slabs}/{2 * slabs} [" in done.stderr, done.stderr
    done = run(*args, "-f", "-q")
    assert done.exit_code == 0 and done.stderr == ""
