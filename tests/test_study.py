"""The sphere study: values against a slow per-tet reference, the paper's claims, charts, CLI."""

import math
import os
import re
import socket
import stat

import numpy as np
import pytest
from click.testing import CliRunner

from mtiso import SCHEMES
from mtiso.analysis.spheres import sphere_volume
from mtiso.cli.main import cli
from mtiso.study.charts import chart_series, study_figure
from mtiso.study.sphere import COLUMNS, parse_radii, read_csv, run_sphere_study
from naive import doubled_grid

ALL = ("5e", "5o", "6", "12", "24a", "24", "48")
HEADER = ("radius,values,center,scheme,aux,refined,volume,area,true_volume,true_area,"
          "volume_rel_error,area_rel_error,faces")


def _det(u, v, w):
    return np.einsum("ij,ij->i", u, np.cross(v, w))


def _tet_pieces(points, values, level):
    """Inside volume, surface area and triangle count of many tets (N, 4, 3) / (N, 4).

    Case by case on which corners are inside; cut points interpolated from the inside end.
    A cut whose inside end is at the level (the other end a number) is that point, and a
    triangle without three distinct corners is not counted (SCHEMES.md, "Ties").
    """
    inside = values >= level
    on_point = lambda rows, a, b: (values[rows, a] == level) & ~np.isnan(values[rows, b])  # noqa: E731
    pattern = (inside * (1 << np.arange(4))).sum(axis=1)
    whole = np.abs(_det(*(points[:, m] - points[:, 0] for m in (1, 2, 3)))) / 6.0
    volume = np.where(pattern == 15, whole, 0.0)
    area, faces = np.zeros(len(points)), np.zeros(len(points))

    def cut(rows, a, b):  # a inside, b outside
        t = (level - values[rows, a]) / (values[rows, b] - values[rows, a])
        return points[rows, a] + t[:, None] * (points[rows, b] - points[rows, a])

    def tet_volume(p, q, r, s):
        return np.abs(_det(q - p, r - p, s - p)) / 6.0

    def tri_area(p, q, r):
        return 0.5 * np.linalg.norm(np.cross(q - p, r - p), axis=1)

    for code in range(1, 15):
        rows = np.flatnonzero(pattern == code)
        if len(rows) == 0:
            continue
        ins = [v for v in range(4) if code >> v & 1]
        outs = [v for v in range(4) if not code >> v & 1]
        if len(ins) == 1:
            a = ins[0]
            c1, c2, c3 = (cut(rows, a, o) for o in outs)
            volume[rows] = tet_volume(points[rows, a], c1, c2, c3)
            merged = sum(on_point(rows, a, o).astype(int) for o in outs)
            area[rows], faces[rows] = tri_area(c1, c2, c3), merged <= 1
        elif len(ins) == 3:
            b = outs[0]
            c1, c2, c3 = (cut(rows, i, b) for i in ins)
            volume[rows] = whole[rows] - tet_volume(points[rows, b], c1, c2, c3)
            area[rows], faces[rows] = tri_area(c1, c2, c3), 1
        else:
            (a, b), (c, d) = ins, outs
            ac, ad, bc, bd = cut(rows, a, c), cut(rows, a, d), cut(rows, b, c), cut(rows, b, d)
            pa, pb = points[rows, a], points[rows, b]
            volume[rows] = (tet_volume(pa, ac, ad, pb) + tet_volume(ac, ad, pb, bc)
                            + tet_volume(ad, pb, bc, bd))
            area[rows] = 0.5 * np.linalg.norm(np.cross(ac - bd, ad - bc), axis=1)
            faces[rows] = (2 - (on_point(rows, a, c) & on_point(rows, a, d))
                           - (on_point(rows, b, c) & on_point(rows, b, d)))
    return volume, area, faces


def reference_measures(data, scheme, aux, level=0.0):
    """Volume, area and triangles summed tet by tet over every cell (index units)."""
    grid = doubled_grid(data, aux)
    n = np.array(data.shape) - 1
    # cells whose 27 doubled points all agree are either wholly inside or hold no surface
    blocks = np.stack([grid[p0:p0 + 2 * n[0]:2, p1:p1 + 2 * n[1]:2, p2:p2 + 2 * n[2]:2]
                       for p0 in range(3) for p1 in range(3) for p2 in range(3)])
    low, high = blocks.min(axis=0), blocks.max(axis=0)
    total_volume = float(np.count_nonzero(low >= level))
    active = np.argwhere((high >= level) & (low < level))
    total_area = total_faces = 0.0
    for parity in (0, 1):
        cells = active[active.sum(axis=1) % 2 == parity]
        # every tet of every cell at once: (cells x tets, 4 corners, 3)
        g = (2 * cells[:, None, None, :] + SCHEMES[scheme].tet_points(parity)).reshape(-1, 4, 3)
        values = grid[g[..., 0], g[..., 1], g[..., 2]]
        volume, area, faces = _tet_pieces(g / 2.0, values, level)
        total_volume += volume.sum()
        total_area += area.sum()
        total_faces += faces.sum()
    return total_volume, total_area, int(total_faces)


def _independent_sphere(radius, offset, values):
    """The study's scene, built here from its definition: r - distance, centre offset."""
    half = 2 * (math.ceil(radius / 2) + 2)
    axis = np.arange(2 * half + 1, dtype=np.float64)
    centre = half + np.asarray(offset, dtype=np.float64)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    signed = radius - np.sqrt((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2)
    return signed.astype(np.float32) if values == "real" else np.rint(signed).astype(np.int16)


def _check_rows_against_reference(rows, offsets):
    checked = 0
    for row in rows:
        offset = offsets[row["radius"], row["values"]]
        data = _independent_sphere(row["radius"], offset, row["values"])
        np.testing.assert_array_equal(data, sphere_volume(row["radius"], offset=offset,
                                                          values=row["values"])[0])
        volume, area, faces = reference_measures(data, row["scheme"], row["aux"])
        assert row["volume"] == pytest.approx(volume, rel=1e-6, abs=1e-9), row
        assert row["area"] == pytest.approx(area, rel=1e-6, abs=1e-9), row
        assert row["faces"] == faces, row
        true_volume = 4 / 3 * math.pi * row["radius"] ** 3
        assert row["volume_rel_error"] == pytest.approx(volume / true_volume - 1, rel=1e-6,
                                                        abs=1e-9)
        checked += 1
    return checked


def test_study_values_equal_a_per_tet_reference_on_lattice_centres():
    radii = [0.5, 1.5, 3.0, 10.0]
    rows = run_sphere_study(radii=radii, values=("real", "int"), schemes=ALL,
                            aux=("linear", "cubic"))
    assert len(rows) == len(radii) * 2 * len(ALL) * 2
    offsets = {(r, v): (0.0, 0.0, 0.0) for r in radii for v in ("real", "int")}
    assert _check_rows_against_reference(rows, offsets) == len(rows)


def test_study_values_equal_the_reference_off_lattice():
    rows = run_sphere_study(radii=[1.5, 3.0], values=("real",), center="random", samples=1,
                            seed=3, schemes=("5e", "6", "24a", "48"), aux=("linear", "cubic"))
    offset = tuple(np.random.default_rng(3).random((1, 3))[0])
    offsets = {(r, "real"): offset for r in (1.5, 3.0)}
    assert _check_rows_against_reference(rows, offsets) == len(rows)
    assert {row["center"] for row in rows} == {"random"}


def test_linear_finer_schemes_no_better_cubic_24_48_much_better():
    radii = list(np.arange(5.0, 20.01, 0.5))
    rows = run_sphere_study(radii=radii, values=("real",), schemes=("6", "24", "48"),
                            aux=("linear", "cubic"))
    error = {(r["scheme"], r["aux"], r["radius"]): abs(r["volume_rel_error"]) for r in rows}

    def mean(scheme, aux):
        return np.mean([error[scheme, aux, r] for r in radii])

    # the paper: with linear values at the added points, finer is no better in volume
    for scheme in ("24", "48"):
        assert mean(scheme, "linear") >= 0.95 * mean("6", "linear")
    # cubic values carry information: 24 and 48 are >= 2.5x closer than 6 at every radius
    for radius in radii:
        for scheme in ("24", "48"):
            assert error["6", "cubic", radius] >= 2.5 * error[scheme, "cubic", radius], radius


def test_charts_draw_one_curve_per_scheme_with_the_csv_values(tmp_path):
    result = CliRunner().invoke(cli, ["study", "sphere", "--out-dir", str(tmp_path), "--radii",
                                      "1:4:0.5", "--schemes", "6,24,48", "-q", "--jobs", "2"])
    assert result.exit_code == 0, result.output
    csv_text = (tmp_path / "sphere_study.csv").read_text()
    assert csv_text.splitlines()[0] == HEADER == ",".join(COLUMNS)
    rows = read_csv(tmp_path / "sphere_study.csv")
    assert len(rows) == 7 * 2 * 3 * 2
    # the CLI ran worker processes; one process gives the same rows, in the same order
    assert rows == run_sphere_study(radii=parse_radii("1:4:0.5"), schemes=("6", "24", "48"),
                                    jobs=1)
    from PIL import Image

    for name in ("volume_error.png", "area_error.png"):
        with Image.open(tmp_path / name) as image:
            assert image.format == "PNG" and min(image.size) > 400
    for quantity, column in (("volume", "volume_rel_error"), ("area", "area_rel_error")):
        fig = study_figure(rows, quantity)
        axes = [ax for ax in fig.axes if ax.get_lines()]
        assert len(axes) == 4  # real/int x linear/cubic
        for ax in axes:
            assert ax.get_xscale() == ax.get_yscale() == "log"
            value_type, aux = ax.get_title().replace(" values, aux", "").split()
            curves = {line.get_label(): line for line in ax.get_lines() if line.get_label()[0] != "_"}
            assert sorted(curves) == ["24", "48", "6"]
            assert [t.get_text() for t in ax.get_legend().get_texts()] == list(curves)
            for scheme, line in curves.items():
                expected = sorted((r["radius"], 100 * r[column]) for r in rows
                                  if (r["scheme"], r["values"], r["aux"]) == (scheme, value_type, aux))
                radius, error = np.array(expected).T
                if value_type == "int":  # the RMS of the errors within 1 voxel of radius
                    error = [np.sqrt(np.mean(error[abs(radius - r) <= 1.0] ** 2)) for r in radius]
                np.testing.assert_allclose(line.get_xdata(), radius)
                np.testing.assert_allclose(line.get_ydata(), np.maximum(np.abs(error), 1e-4))
    import matplotlib.pyplot as plt

    plt.close("all")


def test_charts_in_several_formats_and_curves_that_coincide_said_so(tmp_path):
    result = CliRunner().invoke(cli, ["study", "sphere", "--out-dir", str(tmp_path / "out"),
                                      "--radii", "2:3:1", "--schemes", "6,24", "--values",
                                      "real", "--aux", "linear", "--format", "svg,pdf,png",
                                      "-q", "--jobs", "1"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "out"
    assert sorted(os.listdir(out)) == sorted(
        ["sphere_study.csv"] + [f"{q}_error.{k}" for q in ("volume", "area")
                                for k in ("svg", "pdf", "png")])
    assert (out / "volume_error.svg").read_text().lstrip().startswith("<?xml")
    assert (out / "area_error.pdf").read_bytes().startswith(b"%PDF")
    fig = study_figure(read_csv(out / "sphere_study.csv"), "volume")
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert texts == ["all schemes within 5% of each other"]  # aux linear: the same surface
    import matplotlib.pyplot as plt

    plt.close("all")
    bad = CliRunner().invoke(cli, ["study", "sphere", "--out-dir", str(tmp_path / "x"),
                                   "--format", "png,jpg"])
    assert bad.exit_code == 2 and "'jpg' is not a chart format; use png, svg, pdf" in bad.output


def test_a_study_without_matplotlib_leaves_no_folder(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib fails
    out = tmp_path / "new" / "study"
    result = CliRunner().invoke(cli, ["study", "sphere", "--out-dir", str(out), "--radii",
                                      "2:2:1", "-q"])
    assert result.exit_code == 6
    assert "matplotlib is not installed" in result.output
    assert not (tmp_path / "new").exists()


def test_chart_series_shows_mean_and_spread_over_random_centres():
    rows = run_sphere_study(radii=[2.0, 3.0], values=("real",), center="random", samples=3,
                            schemes=("6",), aux=("linear",))
    radius, mean, low, high = chart_series(rows, "volume")[("real", "linear")]["6"]
    errors = np.array([100 * r["volume_rel_error"] for r in rows]).reshape(2, 3)
    np.testing.assert_allclose(mean, errors.mean(axis=1))
    np.testing.assert_allclose(low, errors.min(axis=1))
    assert np.all(high > low)  # different offsets really give different errors


def test_cli_refuses_to_overwrite_and_rejects_bad_options(tmp_path):
    runner = CliRunner()
    (tmp_path / "sphere_study.csv").write_text("mine\n")
    options = {"--radii": "1:2:1", "--schemes": "6", "--values": "real", "--aux": "linear"}

    def args(**bad):  # each option once: a repeated one is an error of its own
        given = dict(options, **{f"--{k}": v for k, v in bad.items()})
        return ["study", "sphere", "--out-dir", str(tmp_path), "-q"] + [
            part for item in given.items() for part in item]

    result = runner.invoke(cli, args())
    assert result.exit_code == 5
    assert result.output.startswith("Error: ") and "exists" in result.output
    assert (tmp_path / "sphere_study.csv").read_text() == "mine\n"
    assert not (tmp_path / "volume_error.png").exists()
    result = runner.invoke(cli, args() + ["--force"])
    assert result.exit_code == 0 and len(read_csv(tmp_path / "sphere_study.csv")) == 2
    for bad in ({"radii": "3:1:1"}, {"values": "complex"}, {"schemes": "7"},
                {"aux": "quintic"}):
        result = runner.invoke(cli, args(**bad) + ["--force"])
        assert result.exit_code == 2, (bad, result.output)
        assert "Invalid value for" in result.output, (bad, result.output)
        assert "Traceback" not in result.output


def test_default_radii_are_the_papers_200_scenes():
    radii = parse_radii("0.1:20:0.1")
    assert len(radii) == 200 and radii[0] == 0.1 and radii[-1] == 20.0 and radii[2] == 0.3


def test_cli_never_replaces_an_output_that_is_not_a_regular_file(tmp_path):
    # the study writes through the one atomic writer: a socket is refused, even with --force
    with socket.socket(socket.AF_UNIX) as server:
        server.bind(str(tmp_path / "sphere_study.csv"))
        result = CliRunner().invoke(cli, ["study", "sphere", "--out-dir", str(tmp_path), "-q",
                                          "--radii", "1:2:1", "--schemes", "6", "--values",
                                          "real", "--aux", "linear", "--force"])
    assert result.exit_code == 5
    assert result.output == f"Error: {tmp_path / 'sphere_study.csv'}: is a socket: not written\n"
    assert stat.S_ISSOCK(os.lstat(tmp_path / "sphere_study.csv").st_mode)
    assert sorted(os.listdir(tmp_path)) == ["sphere_study.csv"]


def test_the_estimate_study_scores_the_estimate_against_analytic_truth(tmp_path, monkeypatch):
    """``mtiso study estimate`` on spheres (analytic truth): a CSV row per case and scheme,
    meshes too small as the truth says, estimates within the study's 25 % of their true
    errors, the table of hit rates on stdout, and the chart. The samples are float64 here,
    not the study's float32: the estimate's kernels are a build per dtype (20 s), the
    suite has one, and a build made during the suite would change other tests' reports."""
    import csv

    from PIL import Image

    from mtiso.study import estimate as estimate_study

    monkeypatch.setattr(estimate_study, "values_of",
                        lambda data, kind, scale, rng: np.asarray(data, np.float64))

    result = CliRunner().invoke(cli, ["study", "estimate", "--out-dir", str(tmp_path),
                                      "--families", "sphere", "--sizes", "4,6", "--positions",
                                      "1", "--values", "real", "-q"])
    assert result.exit_code == 0, result.output
    with open(tmp_path / "estimate_validation.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["size"], r["scheme"], r["aux"]) for r in rows] == [
        ("4.0", "6", "linear"), ("4.0", "24", "cubic"), ("6.0", "6", "linear"),
        ("6.0", "24", "cubic")]
    for row in rows:
        true, est = float(row["true_volume_error"]), float(row["est_volume_error"])
        assert true < 0 and abs(est - true) <= estimate_study.HIT * abs(true)
        assert row["trustworthy"] == "True"
    table = result.output.split("all objects:")[0]
    assert re.search(r"^sphere +4 +100\.0% +100\.0%", table, re.M), table
    with Image.open(tmp_path / "estimate_validation.png") as image:
        assert image.format == "PNG" and min(image.size) > 400


def test_the_estimate_study_refuses_unknown_shapes_and_sizes(tmp_path):
    for option, value, message in (("--families", "cube", "'cube' is not one of sphere"),
                                   ("--sizes", "1", "'1' is not a size from 2 to 40 voxels"),
                                   ("--values", "complex", "'complex' is not one of real")):
        result = CliRunner().invoke(cli, ["study", "estimate", "--out-dir",
                                          str(tmp_path / "out"), option, value])
        assert result.exit_code == 2 and message in result.output, result.output
        assert not (tmp_path / "out").exists()


def test_the_refined_study_is_closer_from_r_3_on_and_prints_its_gains(tmp_path):
    """``--refine``: every refined surface closer to the true volume than the same one
    unrefined, at every r >= 3; the gains over marching cubes printed as computed from
    the CSV; the refined surfaces a chart panel of their own, marching cubes in each."""
    from mtiso.study.sphere import gains_text, refinement_gains

    result = CliRunner().invoke(cli, ["study", "sphere", "--out-dir", str(tmp_path), "--radii",
                                      "3:7:1", "--values", "real", "--schemes", "6,24,48",
                                      "--aux", "cubic", "--refine", "--with-mc", "-j", "1", "-q"])
    assert result.exit_code == 0, result.output
    rows = read_csv(tmp_path / "sphere_study.csv")
    by_key = {(r["scheme"], r["radius"], r["refined"]): r for r in rows}
    assert len(rows) == 5 * (2 * 3 + 1)
    for scheme in ("6", "24", "48"):
        for radius in parse_radii("3:7:1"):
            plain, refined = by_key[scheme, radius, False], by_key[scheme, radius, True]
            assert refined["faces"] == plain["faces"]
            assert abs(refined["volume_rel_error"]) < abs(plain["volume_rel_error"]), refined
    gains = refinement_gains(rows)
    assert gains_text(gains) in result.output
    best = next(g for g in gains if g["scheme"] == "48" and g["band"][0] == 5.0)
    assert best["scenes"] == 3 and best["volume_vs_mc"][0] == min(
        abs(by_key["mc", r, False]["volume_rel_error"] / by_key["48", r, True]["volume_rel_error"])
        for r in (5.0, 6.0, 7.0))
    fig = study_figure(rows, "volume")
    titles = sorted(ax.get_title() for ax in fig.axes if ax.get_lines())
    assert titles == ["real values, aux cubic", "real values, aux cubic refined"]
    for ax in fig.axes:
        assert "marching cubes" in [line.get_label() for line in ax.get_lines()]
    import matplotlib.pyplot as plt

    plt.close("all")


def test_refined_rows_off_lattice_and_the_mirrored_octant_agree_with_whole_meshes():
    import mtiso

    rows = run_sphere_study(radii=[3.0, 4.5], values=("real",), center="random", samples=1,
                            seed=2, schemes=("6", "48"), aux=("linear", "cubic"), refine=True)
    rows += run_sphere_study(radii=[4.0], values=("real",), schemes=("24", "48"),
                             aux=("cubic",), refine=True)  # lattice: an octant measured
    offset = np.random.default_rng(2).random((1, 3))[0]
    for row in rows:
        if not row["refined"]:
            continue
        data, _ = sphere_volume(row["radius"], offset=offset if row["center"] == "random"
                                else (0.0, 0.0, 0.0))
        # float64: the same values, and the refine kernels' one build in the suite
        whole = mtiso.extract(data.astype(np.float64), 0.0, scheme=row["scheme"],
                              aux=row["aux"], refine=True)
        volume, area = whole.measures()
        assert row["faces"] == len(whole.faces)
        assert row["volume"] == pytest.approx(volume, rel=1e-12)
        assert row["area"] == pytest.approx(area, rel=1e-12)
