"""Measures of an extracted surface: topology, normals, sphere calibration, the report
(:func:`mtiso.analysis.report.build_report`); mesh operations; levels."""
