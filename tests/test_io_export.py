"""Writing outputs: never replacing what is not a regular file, atomic no-clobber,
signals during a write, coordinates that are not finite, diverging smoothing."""

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner

from mtiso.cli import exitcodes
from mtiso.cli.main import cli
from mtiso.errors import OutputError
from mtiso.io import export

SPHERE = "phantom:sphere:radius=4"
ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def one_error_line(result, code, text):
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and text in lines[0], lines


def test_force_writes_through_devices_fifos_and_links_never_replacing_them(tmp_path):
    null = tmp_path / "null.ply"
    null.symlink_to(os.devnull)
    for extra in ([], ["--force"]):  # nothing to clobber in a device: no --force needed
        result = run("extract", SPHERE, "-o", null, *extra)
        assert result.exit_code == 0, result.output
        assert os.readlink(null) == os.devnull
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)

    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    time.sleep(0.2)  # the reader opens the FIFO
    result = run("extract", SPHERE, "--report", fifo, "--force", "-q")
    reader.join(30)
    assert result.exit_code == 0, result.output
    assert json.loads(received[0])["mesh"]["watertight"] is True
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    # no reader: refused at once, never waiting, the FIFO kept
    one_error_line(run("extract", SPHERE, "--report", fifo, "-o", tmp_path / "m.ply", "-q"),
                   exitcodes.OUTPUT, "report.fifo: is a FIFO without a reader: not written")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # and the mesh was not left either

    mine = tmp_path / "mine.ply"
    mine.write_text("keep")
    link = tmp_path / "link.ply"
    link.symlink_to(mine.name)
    one_error_line(run("extract", SPHERE, "-o", link), exitcodes.OUTPUT,
                   "link.ply: exists (use --force to overwrite)")
    assert mine.read_text() == "keep"
    assert run("extract", SPHERE, "-o", link, "--force").exit_code == 0
    assert os.readlink(link) == "mine.ply"  # the link stays, the file it names is replaced
    assert mine.read_bytes().startswith(b"ply\n")

    dangling = tmp_path / "dangling.ply"
    dangling.symlink_to(tmp_path / "nowhere.ply")
    for extra in ([], ["--force"]):
        one_error_line(run("extract", SPHERE, "-o", dangling, *extra), exitcodes.OUTPUT,
                       "dangling.ply: is a dangling symbolic link")
        assert os.readlink(dangling) == str(tmp_path / "nowhere.ply")
    assert sorted(os.listdir(tmp_path)) == ["dangling.ply", "link.ply", "mine.ply", "null.ply",
                                            "report.fifo"]


def test_block_devices_and_sockets_are_refused(tmp_path):
    import socket

    block = tmp_path / "disk.ply"
    try:
        os.mknod(block, 0o600 | stat.S_IFBLK, os.makedev(7, 250))
    except PermissionError:
        pytest.skip("creating a device node needs root")
    one_error_line(run("extract", SPHERE, "-o", block, "--force"), exitcodes.OUTPUT,
                   "disk.ply: is a block device: not written")
    assert stat.S_ISBLK(os.lstat(block).st_mode)
    with socket.socket(socket.AF_UNIX) as server:
        server.bind(str(tmp_path / "s.json"))
        one_error_line(run("extract", SPHERE, "--report", tmp_path / "s.json", "--force"),
                       exitcodes.OUTPUT, "s.json: is a socket: not written")
    assert stat.S_ISSOCK(os.lstat(tmp_path / "s.json").st_mode)


def test_report_on_dev_stdout_pipe_and_redirected_file(tmp_path):
    command = [sys.executable, "-m", "mtiso", "extract", SPHERE, "-q", "--report", "/dev/stdout"]
    piped = subprocess.run(command, capture_output=True, text=True, env=ENV, timeout=120)
    assert piped.returncode == 0, piped.stderr
    assert json.loads(piped.stdout)["mesh"]["watertight"] is True
    log = tmp_path / "log.json"
    with open(log, "wb") as out:
        redirected = subprocess.run(command, stdout=out, stderr=subprocess.PIPE, env=ENV,
                                    timeout=120)
    assert redirected.returncode == 0, redirected.stderr
    assert json.loads(log.read_text())["mesh"]["watertight"] is True
    assert os.listdir(tmp_path) == ["log.json"]  # no temporary file beside it either


@pytest.mark.parametrize("rounds", [12])
def test_no_clobber_is_atomic_between_racing_writers(tmp_path, rounds):
    """Writers that all passed the early check race to put their file in place: one
    wins, the others fail with "exists", and the file is the winner's, whole."""
    size = 1 << 20
    for round_ in range(rounds):
        target = tmp_path / f"out{round_}.ply"
        staged = [export.stage(target, bytes([k]) * size) for k in range(6)]
        start = threading.Barrier(len(staged))
        outcomes = [None] * len(staged)

        def commit(k):
            start.wait()
            try:
                staged[k].commit()
                outcomes[k] = "won"
            except OutputError as err:
                outcomes[k] = str(err)

        threads = [threading.Thread(target=commit, args=(k,)) for k in range(len(staged))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert outcomes.count("won") == 1, outcomes
        lost = [o for o in outcomes if o != "won"]
        assert all(o == f"{target}: exists (use --force to overwrite)" for o in lost), lost
        winner = outcomes.index("won")
        assert target.read_bytes() == bytes([winner]) * size
    assert sorted(os.listdir(tmp_path)) == sorted(f"out{r}.ply" for r in range(rounds))


def test_no_clobber_between_two_processes(tmp_path):
    """Two real commands on one new output: exactly one succeeds. Slow syncs and slow
    renames/links make both pass every check before either puts its file in place."""
    script = ("import os, sys, time\n"
              "def slow(call):\n"
              "    return lambda *args: (time.sleep(0.5), call(*args))[1]\n"
              "os.fsync, os.replace, os.link = map(slow, (os.fsync, os.replace, os.link))\n"
              "from mtiso.cli.main import main; main(sys.argv[1:])")
    command = [sys.executable, "-c", script, "extract", SPHERE, "-q", "-o", str(tmp_path / "o.ply")]
    racers = [subprocess.Popen(command, stderr=subprocess.PIPE, text=True, env=ENV)
              for _ in range(2)]
    results = [(p.wait(120), p.stderr.read()) for p in racers]
    assert sorted(code for code, _ in results) == [0, exitcodes.OUTPUT], results
    assert [e for c, e in results if c] == [f"Error: {tmp_path / 'o.ply'}: exists "
                                            f"(use --force to overwrite)\n"]
    assert os.listdir(tmp_path) == ["o.ply"]


def test_hard_links_unavailable_falls_back_to_an_exclusive_claim(tmp_path, monkeypatch):
    def no_links(source, target):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    export.write_atomic(tmp_path / "a.json", b"first")
    with pytest.raises(OutputError, match="exists"):
        export.write_atomic(tmp_path / "a.json", b"second")
    staged = export.stage(tmp_path / "c.json", b"late")
    (tmp_path / "c.json").write_text("made meanwhile")
    with pytest.raises(OutputError, match="exists"):
        staged.commit()
    assert (tmp_path / "a.json").read_text() == "first"
    assert (tmp_path / "c.json").read_text() == "made meanwhile"
    assert sorted(os.listdir(tmp_path)) == ["a.json", "c.json"]


# A command whose writes are slow (each fsync sleeps), so that a signal arrives
# while a temporary file exists.
SLOW_WRITES = ("import os, sys, time; sync = os.fsync; "
               "os.fsync = lambda fd: (time.sleep(1.5), sync(fd)); "
               "from mtiso.cli.main import main; main(sys.argv[1:])")


@pytest.mark.parametrize("signum, report", [(signal.SIGINT, True), (signal.SIGTERM, False),
                                            (signal.SIGHUP, True)])
def test_signal_during_a_write_leaves_nothing(tmp_path, signum, report):
    out = tmp_path / "out"
    out.mkdir()
    args = ["extract", SPHERE, "-q", "-o", str(out / "s.ply")]
    if report:  # the mesh is written on a worker thread while the report is measured
        args += ["--report", str(out / "r.json")]
    process = subprocess.Popen([sys.executable, "-c", SLOW_WRITES, *args],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    deadline = time.monotonic() + 120
    while not any(n.endswith(".part") for n in os.listdir(out)):
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()
        time.sleep(0.02)
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=60)
    name = "interrupted" if signum == signal.SIGINT else f"terminated by {signum.name}"
    assert (process.returncode, stderr, stdout) == (128 + signum, f"Error: {name}\n", "")
    assert os.listdir(out) == []


def test_a_signal_surfacing_wrapped_by_numba_is_an_interrupt():
    """numba reports a signal handled inside a dispatcher call as a SystemError whose
    cause is the KeyboardInterrupt: still exit 130, one line."""
    import click

    from mtiso.cli.options import handle_errors

    @click.command()
    @handle_errors
    def command():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as err:
            raise SystemError("CPUDispatcher(<function f>) returned a result with an "
                              "exception set") from err

    result = CliRunner().invoke(command, [])
    assert (result.exit_code, result.stderr) == (130, "Error: interrupted\n")


def _cube(tmp_path, affine=None):
    nib = pytest.importorskip("nibabel")
    data = np.zeros((6, 6, 6), np.float32)
    data[2:4, 2:4, 2:4] = 1
    np.save(tmp_path / "cube.npy", data)
    nib.save(nib.Nifti1Image(data, np.diag([1e38, 1e38, 1e38, 1])), tmp_path / "huge.nii")
    return data


def test_coordinates_that_overflow_are_refused_before_writing(tmp_path):
    _cube(tmp_path)
    inputs = ["cube.npy", "huge.nii"]
    # 1e38 mm fit float64 but not the 32-bit floats of PLY, STL and GLB
    for name in ("m.ply", "m.stl", "m.glb"):
        one_error_line(run("extract", tmp_path / "huge.nii", "-l", "0.5", "-o", tmp_path / name),
                       exitcodes.OUTPUT, f"{name}: coordinates up to 3.5e+38 mm do not fit the "
                                         f"32-bit floats of .{name[2:]}")
    assert run("extract", tmp_path / "huge.nii", "-l", "0.5", "-q", "-o",
               tmp_path / "m.obj").exit_code == 0  # text holds them
    # 1e300 mm: a volume of 1e900 is no number
    for output in (["-o", tmp_path / "m.off"], ["--report", tmp_path / "r.json"]):
        one_error_line(run("extract", tmp_path / "cube.npy", "-l", "0.5", "--spacing", "1e300",
                           *output), exitcodes.INPUT,
                       "cube.npy: world coordinates up to 6e+300 mm: too large to measure")
    assert sorted(os.listdir(tmp_path)) == sorted(inputs + ["m.obj"])


def test_library_save_refuses_non_finite_vertices(tmp_path):
    import mtiso

    surface = mtiso.extract(_cube(tmp_path), 0.5, close=True)
    surface.vertices[3, 1] = np.inf
    with pytest.raises(OutputError, match=f"1 of {len(surface.vertices)} vertices have "
                                          f"coordinates that are not finite"):
        export.save(surface, tmp_path / "m.obj")
    assert not (tmp_path / "m.obj").exists()


def test_smoothing_that_diverges_is_refused(tmp_path):
    pytest.importorskip("scipy")
    result = run("extract", SPHERE, "--smooth", "100000", "-o", tmp_path / "s.ply")
    assert result.exit_code == exitcodes.USAGE
    assert ("Invalid value for '--smooth': smoothing diverges: after 1" in result.stderr
            and "of 100000 passes the mesh has grown beyond its bounds" in result.stderr)
    assert not (tmp_path / "s.ply").exists()
    result = run("extract", SPHERE, "--smooth", "200", "-q", "-o", tmp_path / "s.ply",
                 "--json")
    assert result.exit_code == 0, result.output
    volume = json.loads(result.stdout)["volume"]
    assert volume == pytest.approx(4 / 3 * np.pi * 4 ** 3, rel=0.1)


def test_png_writer_never_replaces_a_device_link(tmp_path):
    pytest.importorskip("PIL")
    from mtiso.io.render import write_png

    picture = tmp_path / "p.png"
    picture.symlink_to(os.devnull)
    write_png(np.zeros((4, 4, 3), np.uint8), picture, force=True)
    assert os.readlink(picture) == os.devnull and os.listdir(tmp_path) == ["p.png"]


def test_a_cancelled_write_is_never_committed(tmp_path):
    """Where numba swallows the exception a signal handler raised, the cancel flag the
    handler set still stops the run at its next write or commit."""
    from mtiso.errors import Interrupted

    staged = export.stage(tmp_path / "m.json", b"{}")
    export.cancel_writes(signum=signal.SIGTERM)
    try:
        with pytest.raises(Interrupted) as caught:
            staged.commit()
        assert caught.value.signum == signal.SIGTERM
        with pytest.raises(Interrupted):
            export.write_atomic(tmp_path / "n.json", b"{}")
    finally:
        export.resume_writes()
    assert os.listdir(tmp_path) == []
    export.write_atomic(tmp_path / "n.json", b"{}")
    assert os.listdir(tmp_path) == ["n.json"]


def test_a_file_that_became_a_fifo_meanwhile_is_not_replaced(tmp_path):
    target = tmp_path / "r.json"
    target.write_text("old")
    staged = export.stage(target, b"{}", force=True)
    target.unlink()
    os.mkfifo(target)
    with pytest.raises(OutputError, match="r.json: is no longer a regular file: not replaced"):
        staged.commit()
    assert stat.S_ISFIFO(os.lstat(target).st_mode) and os.listdir(tmp_path) == ["r.json"]


def test_a_failed_report_leaves_neither_mesh_nor_temporary_file(tmp_path, monkeypatch):
    from mtiso.analysis import report
    from mtiso.errors import UnavailableError

    def failing_report(*args, **kwargs):
        time.sleep(0.5)  # the mesh is written meanwhile
        raise UnavailableError("--report", "the report builder is not available")

    monkeypatch.setattr(report, "build_report", failing_report)
    one_error_line(run("extract", SPHERE, "-o", tmp_path / "s.ply", "--report",
                       tmp_path / "r.json"), exitcodes.UNAVAILABLE,
                   "--report: the report builder is not available")
    assert os.listdir(tmp_path) == []


def test_writes_never_change_the_process_umask(tmp_path, monkeypatch):
    # setting the umask to read it would make files of other threads world-writable
    # for a moment; the written file still gets the mode the umask gives
    old = os.umask(0o027)
    try:
        def no_umask(mask):
            raise AssertionError("os.umask called while writing")

        monkeypatch.setattr(os, "umask", no_umask)
        export.write_atomic(tmp_path / "m.json", b"{}")
        export.write_atomic(tmp_path / "m.json", b"[]", force=True)
    finally:
        monkeypatch.undo()
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "m.json").st_mode) == 0o640
    assert (tmp_path / "m.json").read_bytes() == b"[]"


@pytest.mark.parametrize("name", ["m.ply", "m.stl"])
def test_binary_meshes_are_encoded_a_chunk_at_a_time(tmp_path, monkeypatch, name):
    """PLY and STL are encoded as they are written, ``_CHUNK`` rows at a time: the same
    bytes as in one piece, with temporaries of a chunk's size (the write runs beside the
    report, whose peak they would add to)."""
    import tracemalloc

    import mtiso

    grid = np.stack(np.meshgrid(*[np.arange(40.0)] * 3, indexing="ij"), -1)
    surface = mtiso.extract(17.0 - np.linalg.norm(grid - 19.5, axis=-1), 0.0, scheme="12")
    surface.normals = surface.vertices / np.linalg.norm(surface.vertices, axis=1)[:, None]
    whole = tmp_path / ("whole." + name)
    export.save(surface, whole)
    monkeypatch.setattr(export, "_CHUNK", 1000)
    tracemalloc.start()
    export.save(surface, tmp_path / name)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert (tmp_path / name).read_bytes() == whole.read_bytes()
    assert len(surface.faces) > 20 * 1000
    assert peak < 0.25 * whole.stat().st_size, (peak, whole.stat().st_size)  # whole: > 1
