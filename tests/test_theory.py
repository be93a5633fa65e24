"""Closed-form single-voxel errors: formula, kernels and the paper agree."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from mtiso.cli.main import cli
from mtiso.study.contour2d import contour_measures, contour_segments
from mtiso.study.theory import theory_table


@pytest.fixture(scope="module")
def table():
    return {row["case"]: row for row in theory_table()}


def test_formula_kernels_and_paper_agree_to_a_tenth_of_a_percent(table):
    assert set(table) == {"2e", "2o", "4", "5e", "5o", "6", "12", "24a", "24", "48"}
    for case, row in table.items():
        assert row["measured"] == pytest.approx(row["closed_form"], abs=1e-6), case  # float32 scene values
        if row["paper"] is not None:
            assert abs(row["closed_form"] - row["paper"]) <= 0.001, case
    papers = {c for c, row in table.items() if row["paper"] is not None}
    assert papers == {"2e", "2o", "4", "5o", "5e", "24a"}


def test_closed_forms_do_not_depend_on_the_radius(table):
    for radius in (0.2, 0.45):
        for row in theory_table(radius=radius):
            assert row["measured"] == pytest.approx(table[row["case"]]["measured"], abs=1e-6)


def test_cases_outside_their_bound_are_not_measured():
    rows = {row["case"]: row for row in theory_table(radius=0.7)}
    assert rows["48"]["measured"] is None and rows["24"]["measured"] is not None
    assert rows["24"]["measured"] == pytest.approx(rows["24"]["closed_form"], abs=1e-6)


@pytest.mark.parametrize("scheme", ["2e", "2o", "4"])
def test_contourer_converges_on_a_circle_with_closed_oriented_loops(scheme):
    # a square |x|, |y| <= 2.5: crossings at the half-way points, exact away from corners
    axis = np.arange(-5.0, 6.0)
    square = 2.5 - np.maximum(np.abs(axis)[:, None], np.abs(axis)[None, :])
    area, _ = contour_measures(square, 0.0, scheme)
    assert 20 < area <= 25  # positive: inside is on the left of every segment
    # segments chain into closed loops around a circle, whose area they approach
    axis = np.arange(-24.0, 25.0)
    image = 20.0 - np.hypot(axis[:, None], axis[None, :])
    area, length = contour_measures(image, 0.0, scheme)
    assert area == pytest.approx(math.pi * 400, rel=2e-3)
    assert length == pytest.approx(2 * math.pi * 20, rel=5e-3)
    segments = contour_segments(image, 0.0, scheme)
    starts = {tuple(np.round(p, 9)) for p in segments[:, 0]}
    ends = {tuple(np.round(p, 9)) for p in segments[:, 1]}
    assert starts == ends


def test_theory_cli_table_and_json():
    runner = CliRunner()
    result = runner.invoke(cli, ["theory", "--json"])
    assert result.exit_code == 0
    rows = json.loads(result.output)
    assert [r["case"] for r in rows][:3] == ["2e", "2o", "4"]
    result = runner.invoke(cli, ["theory"])
    assert result.exit_code == 0 and "-68.17 %" in result.output and "paper" in result.output
    result = runner.invoke(cli, ["theory", "--radius", "-1"])
    assert result.exit_code == 2 and "Traceback" not in result.output
