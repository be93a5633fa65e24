"""``mtiso info``: what a volume is and where it lies."""

from __future__ import annotations

import dataclasses
import json

import click
import numpy as np

from mtiso.cli import exitcodes
from mtiso.cli.options import Command, handle_errors, loader_options

EPILOG = """\b
Examples:
  mtiso info brain.nii.gz
  mtiso info ct_series/ --series 1.2.840.113619.2.55.3
  mtiso info scan.raw --shape 256x256x128 --dtype int16 --json
  mtiso info ct.zarr
  mtiso info scan.h5:/data/volume

""" + exitcodes.help_text()

PERCENTILES = (1, 5, 50, 95, 99)


def axis_codes(affine, space):
    """Orientation letters of the index axes (e.g. ``RAS``), or None outside RAS/LPS."""
    from nibabel.orientations import aff2axcodes

    if space == "RAS":
        labels = (("L", "R"), ("P", "A"), ("I", "S"))
    elif space == "LPS":
        labels = (("R", "L"), ("A", "P"), ("I", "S"))
    else:
        return None
    return "".join(aff2axcodes(affine, labels=labels))


def describe(volume) -> dict:
    """The facts ``mtiso info`` prints, as a JSON-serialisable dict."""
    from mtiso.analysis.levels import data_range, otsu_threshold

    data = volume.data
    low, high = data_range(data, source=volume.source)
    finite = data if data.dtype.kind in "biu" else data[np.isfinite(data)]
    nonfinite = int(data.size - finite.size)
    # a copy may be sorted in place, and is gone before Otsu makes its own
    percentiles = np.percentile(finite, PERCENTILES, overwrite_input=finite is not data)
    del finite
    facts = {
        "source": volume.source, "format": volume.format, "shape": list(volume.shape),
        "dtype": str(data.dtype), **_geometry(volume), "range": [low, high],
        "percentiles": {str(p): float(v) for p, v in zip(PERCENTILES, percentiles)},
        "nonfinite": nonfinite,
        "otsu": otsu_threshold(data, source=volume.source) if low < high else None,
    }
    truth = volume.truth
    known = dict(volume.meta)
    if truth is not None and truth.volume is not None and truth.area is not None:
        known["truth"] = {"volume": truth.volume, "area": truth.area}
    if truth is not None:
        known["level"] = truth.level
    for key in ("series_uid", "modality", "description", "files", "volume_index", "volumes",
                "affine_source", "truth", "level", "phantom"):
        if key in known:
            facts[key] = known[key]
    return facts


def _geometry(volume) -> dict:
    """Where the volume lies: its spacing, space, orientation, affine, world bounds."""
    corners = np.array(np.meshgrid(*[[0, n - 1] for n in volume.shape], indexing="ij"))
    corners = corners.reshape(3, -1)
    world = volume.affine[:3, :3] @ corners + volume.affine[:3, 3:4]
    return {
        "spacing": [round(s, 9) for s in volume.spacing],
        "space": volume.space, "orientation": axis_codes(volume.affine, volume.space),
        "affine": volume.affine.round(9).tolist(),
        "bounding_box": [world.min(axis=1).round(6).tolist(), world.max(axis=1).round(6).tolist()],
    }


def describe_storage(source, space=None) -> dict:
    """The facts ``mtiso info`` prints of a zarr / OME-Zarr / HDF5 input, from its
    metadata alone (no voxel is read): a :class:`mtiso.io.sources.Source`, in ``space``
    (see :func:`mtiso.volume.to_space`)."""
    from mtiso.volume import to_space

    facts = {"source": source.path, "format": source.format, "shape": list(source.shape),
             "dtype": str(source.dtype), **_geometry(to_space(source.stand_in(), space)),
             "chunks": None if source.chunks is None else list(source.chunks)}
    facts.update(source.meta)
    return facts


_fmt = lambda values: " x ".join(f"{v:g}" for v in values)  # noqa: E731


def _where_lines(facts):
    """The lines both prints begin with: what the volume is and where it lies."""
    return [
        ("source", facts["source"]), ("format", facts["format"]),
        ("shape", " x ".join(map(str, facts["shape"]))), ("dtype", facts["dtype"]),
        ("spacing (mm)", _fmt(facts["spacing"])),
        ("space", facts["space"] + (f" (from {facts['affine_source']})"
                                    if "affine_source" in facts else "")),
        ("orientation", facts["orientation"] or "n/a (no anatomical orientation)"),
        ("bounding box (mm)", "  to  ".join("(" + ", ".join(f"{v:g}" for v in corner) + ")"
                                            for corner in facts["bounding_box"])),
    ]


def _echo(lines, affine):
    width = max(len(label) for label, _ in lines)
    for label, value in lines:
        click.echo(f"{label + ':':<{width + 2}}{value}")
    click.echo("affine (index -> world mm):")
    for row in affine:
        click.echo("  " + " ".join(f"{v:12.6g}" for v in row))


def _print_storage(facts):
    lines = _where_lines(facts)
    if facts["stored_dtype"] != facts["dtype"]:
        lines[3] = ("dtype", f"{facts['dtype']} (stored {facts['stored_dtype']})")
    chunks = facts["chunks"]
    lines.append(("chunks", "none (contiguous)" if chunks is None
                  else " x ".join(map(str, chunks))))
    for key, label in (("shards", "shards"), ("compressor", "compressor"),
                       ("zarr_format", "zarr format"), ("array", "array"),
                       ("dataset", "dataset"), ("volume_index", "volume index"),
                       ("volumes", "volumes in file")):
        if key in facts:
            value = facts[key]
            lines.append((label, " x ".join(map(str, value)) if key == "shards" else value))
    ome = facts.get("ome")
    if ome is not None:
        lines.append(("OME-Zarr", f"version {ome['version']}, axes {ome['axes']}, level "
                                  f"{ome['level']} of {len(ome['levels'])}"))
        for index, level in enumerate(ome["levels"]):
            lines.append((f"  level {index}", f"{' x '.join(map(str, level['shape']))}, "
                                              f"scale {_fmt(level['scale'])}"))
    lines.append(("value range", "not read (info reads the metadata of zarr and HDF5 "
                                 "inputs only)"))
    _echo(lines, facts["affine"])


def _print(facts):
    lines = _where_lines(facts) + [
        ("value range", f"{facts['range'][0]:g} .. {facts['range'][1]:g}"
                        + (f" ({facts['nonfinite']} non-finite)" if facts["nonfinite"] else "")),
        ("percentiles", "  ".join(f"{p}%: {v:g}" for p, v in facts["percentiles"].items())),
        ("otsu threshold", "n/a (constant volume)" if facts["otsu"] is None
         else f"{facts['otsu']:g}"),
    ]
    for key, label in (("series_uid", "DICOM series"), ("modality", "modality"),
                       ("description", "description"), ("files", "files"),
                       ("volume_index", "volume index"), ("volumes", "volumes in file"),
                       ("phantom", "phantom"), ("level", "default level")):
        if key in facts and facts[key] != "":
            lines.append((label, facts[key]))
    if "truth" in facts:
        lines.append(("analytic", f"volume {facts['truth']['volume']:.10g} mm^3, "
                                  f"area {facts['truth']['area']:.10g} mm^2"))
    _echo(lines, facts["affine"])


def _storage_facts(input, options):
    """The facts of a zarr / HDF5 input (no voxel read), or None for other inputs."""
    from mtiso.errors import SeveralVolumesError
    from mtiso.io.registry import checked_loader
    from mtiso.io.sources import LOADERS, open_source

    if checked_loader(input, options.load).name not in {loader.name for loader in LOADERS}:
        return None
    try:
        source = open_source(input, level=options.load.get("resolution"),
                             volume_index=options.load.get("volume_index"))
    except SeveralVolumesError:  # the metadata are those of every volume
        source = open_source(input, level=options.load.get("resolution"), volume_index=0)
        del source.meta["volume_index"]
    return describe_storage(source, options.space)


def _series_listing(input, opts):
    """The DICOM series of a folder or DICOMDIR when it holds several and none was chosen,
    else None."""
    import os

    from mtiso.io.dicom import is_dicomdir, list_series
    from mtiso.io.sources import sniff_zarr

    if opts.series is not None or not isinstance(input, str) or not (
            os.path.isdir(input) or is_dicomdir(input)) or sniff_zarr(input):
        return None

    found = list_series(input)
    return found if len(found) > 1 else None


@click.command(cls=Command, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("input", metavar="INPUT")
@click.option("--json", "json_out", is_flag=True, help="Print the facts as JSON.")
@loader_options
@handle_errors
def info(input, json_out, opts):
    """Describe INPUT: format, shape, dtype, spacing, orientation, world bounding box,
    value range, percentiles, Otsu threshold and, for DICOM, the series found; every
    volume of a 4D file unless --volume-index picks one. zarr, OME-Zarr and HDF5
    inputs: their metadata only (chunks, compressor, zarr format, OME levels), no
    voxel is read."""
    series = _series_listing(input, opts)
    if series is not None:
        if json_out:
            click.echo(json.dumps({"source": input, "series": series}, indent=2))
            return
        click.echo(f"{input}: {len(series)} DICOM series (pick one with --series UID):")
        for s in series:
            click.echo(f"  {s['uid']}  {s['modality']:<4} {s['size']:>9}  {s['files']:>4} files"
                       f"  {s['description']}")
        return
    from mtiso.errors import SeveralVolumesError
    from mtiso.pipeline import load_volume  # here: `mtiso --help` imports every command

    options = opts.pipeline()
    facts = _storage_facts(input, options)
    if facts is not None:
        if json_out:
            click.echo(json.dumps(facts, indent=2))
        else:
            _print_storage(facts)
        return
    try:
        facts = describe(load_volume(input, options))
    except SeveralVolumesError as several:  # a 4D file, no --volume-index: every volume
        every = [describe(load_volume(input, dataclasses.replace(
                     options, load={**options.load, "volume_index": index})))
                 for index in range(several.volumes)]
        if json_out:
            click.echo(json.dumps({"source": input, "volumes": every}, indent=2))
            return
        for index, facts in enumerate(every):
            if index:
                click.echo()
            click.echo(f"volume {index} of {several.volumes}:")
            _print(facts)
        return
    if json_out:
        click.echo(json.dumps(facts, indent=2))
    else:
        _print(facts)
