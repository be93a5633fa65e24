"""Label lookup tables: the names and colours of a label map's labels.

Three formats, told apart by their lines (the suffix does not matter):

- FreeSurfer's ``FreeSurferColorLUT.txt`` (and 3D Slicer's colour tables, the same
  layout): ``label name r g b a`` separated by spaces, ``#`` comments;
- ITK-SNAP label descriptions: ``label r g b alpha visible mesh-visible "name"``, the
  name in double quotes, ``#`` comments;
- CSV or TSV: ``label,name[,r,g,b]`` (commas or tabs), an optional header line.

Colours are 0..255; a table without colours gives None for them. A 3D Slicer
segmentation (``.seg.nrrd``) carries its own table in its header (:func:`segment_table`).
"""

from __future__ import annotations

import csv
import os
import re
import shlex
from typing import NamedTuple

from mtiso.errors import InputError

_MAX_BYTES = 16 * 2 ** 20  # FreeSurfer's full table is 60 KB; a bigger file is not a table


class LabelInfo(NamedTuple):
    """A label's name and colour (``(r, g, b)`` in 0..255, or None)."""

    name: str
    color: tuple | None


def read_lut(path) -> dict:
    """The lookup table in ``path``: label -> :class:`LabelInfo`.

    Raises
    ------
    InputError
        The file cannot be read, or a line is not of its format (the message names
        the line), or a label is given twice.
    """
    try:
        if not os.path.lexists(path):
            raise InputError(path, "no such lookup table")
        if not os.path.isfile(path):
            raise InputError(path, "the lookup table is not a regular file")
        if os.path.getsize(path) > _MAX_BYTES:
            raise InputError(path, f"a lookup table of {os.path.getsize(path)} bytes "
                                   f"(more than {_MAX_BYTES} is not a table)")
        with open(path, encoding="utf-8-sig") as file:
            text = file.read()
    except OSError as err:
        raise InputError(path, f"cannot read the lookup table: {err.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(path, "the lookup table is not UTF-8 text") from None
    lines = [(number, line.strip()) for number, line in enumerate(text.splitlines(), 1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InputError(path, "the lookup table has no labels")
    first = lines[0][1]
    if "," in first or "\t" in first:
        return _table(path, _csv_rows(path, lines, "\t" if "\t" in first else ","))
    if '"' in first:
        return _table(path, _itksnap_rows(path, lines))
    return _table(path, _freesurfer_rows(path, lines))


def segment_table(header) -> dict:
    """The label -> :class:`LabelInfo` table that a 3D Slicer segmentation (``.seg.nrrd``)
    holds in its header, from the string fields ``SegmentN_LabelValue``, ``SegmentN_Name``
    and ``SegmentN_Color`` (three numbers 0..1); empty for any other header. A segment
    whose fields do not parse is left out (its label is then named by its number)."""
    table = {}
    for key, value in header.items():
        match = re.fullmatch(r"Segment(\d+)_LabelValue", key)
        if not match or not _is_integer(value.strip()):
            continue
        prefix = f"Segment{match.group(1)}_"
        name = header.get(prefix + "Name", "").strip()
        try:
            color = tuple(round(255 * float(c)) for c in header.get(prefix + "Color", "").split())
        except ValueError:
            color = ()
        if name:
            table[int(value)] = LabelInfo(name, color if len(color) == 3
                                          and all(0 <= c <= 255 for c in color) else None)
    return table


def safe_name(name: str) -> str:
    """``name`` as part of a file name: path separators and control characters become
    ``_`` (so a name can never reach outside the output folder)."""
    return re.sub(r"[/\\\x00-\x1f\x7f]", "_", name) or "_"


def _table(path, rows):
    table = {}
    for number, label, name, color in rows:
        if label in table:
            raise InputError(path, f"line {number}: label {label} is given twice")
        table[label] = LabelInfo(name, color)
    return table


def _freesurfer_rows(path, lines):
    for number, line in lines:
        fields = line.split()
        if len(fields) < 2:
            raise InputError(path, f"line {number}: expected 'label name r g b a', "
                                   f"got {line[:60]!r}")
        label = _label(path, number, fields[0])
        color = _color(path, number, fields[2:5]) if len(fields) >= 5 else None
        yield number, label, fields[1], color


def _itksnap_rows(path, lines):
    for number, line in lines:
        try:
            fields = shlex.split(line)
        except ValueError:
            raise InputError(path, f"line {number}: an unclosed quote") from None
        if len(fields) != 8:
            raise InputError(path, f"line {number}: expected ITK-SNAP's 'label r g b alpha "
                                   f"visible mesh \"name\"', got {line[:60]!r}")
        yield number, _label(path, number, fields[0]), fields[7], _color(path, number,
                                                                         fields[1:4])


def _csv_rows(path, lines, delimiter):
    rows = csv.reader([line for _, line in lines], delimiter=delimiter)
    for (number, line), fields in zip(lines, rows):
        fields = [field.strip() for field in fields]
        if number == lines[0][0] and not _is_integer(fields[0]):
            continue  # a header line
        if len(fields) not in (2, 5) or not fields[1]:
            raise InputError(path, f"line {number}: expected 'label,name' or "
                                   f"'label,name,r,g,b', got {line[:60]!r}")
        color = _color(path, number, fields[2:5]) if len(fields) == 5 else None
        yield number, _label(path, number, fields[0]), fields[1], color


def _is_integer(text):
    return re.fullmatch(r"[+-]?\d+", text) is not None


def _label(path, number, text):
    if not _is_integer(text):
        raise InputError(path, f"line {number}: the label {text[:20]!r} is not an integer")
    return int(text)


def _color(path, number, fields):
    try:
        color = tuple(int(field) for field in fields)
    except ValueError:
        raise InputError(path, f"line {number}: the colour {' '.join(fields)[:40]!r} is not "
                               f"three integers 0..255") from None
    if not all(0 <= c <= 255 for c in color):
        raise InputError(path, f"line {number}: colour components must be 0..255, "
                               f"got {' '.join(fields)}")
    return color
