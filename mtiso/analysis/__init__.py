"""Measures of an extracted surface: topology, normals, sphere calibration, the report."""

from mtiso.analysis.report import build_report, format_report

__all__ = ["build_report", "format_report"]
