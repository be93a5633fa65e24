"""Experiments of the paper: the sphere study, the closed-form single-voxel cases, charts."""


def csv_text(rows, columns) -> str:
    """Rows (dicts) as CSV with the header ``columns``, floats with 17 digits."""
    import csv
    import io

    handle = io.StringIO(newline="")
    writer = csv.DictWriter(handle, fieldnames=columns)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (repr(float(v)) if isinstance(v, float) else v)
                         for k, v in row.items()})
    return handle.getvalue()
