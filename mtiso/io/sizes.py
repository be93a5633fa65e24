"""Sizes of the data a loader is about to hold, checked before anything is allocated.

A header or an option can claim any size; the loaders compare the claim with what
the file holds (:mod:`mtiso.io.nifti`, :mod:`mtiso.io.raw`) and with the memory this
machine has free (:func:`check_memory`), so that a hostile or mistaken claim is one
line, not a process that commits gigabytes and then fails.
"""

from __future__ import annotations

import math
import os
from decimal import Decimal

from mtiso.errors import InputError


def format_bytes(count) -> str:
    """``count`` bytes for people: ``"5.49 GB"``, ``"1.1 kB"``, ``"200 bytes"`` (SI units)."""
    count = int(count)
    if count < 1000:
        return f"{count} bytes"
    for power, unit in enumerate(("kB", "MB", "GB", "TB", "PB", "EB"), 1):
        value = float(Decimal(count) / 1000 ** power)
        if value < 999.5:
            return f"{value:.3g} {unit}" if value < 100 else f"{value:.0f} {unit}"
    return f"{short_number(Decimal(count) / 10 ** 21)} ZB"


def short_number(value) -> str:
    """An integer as written (up to 9 digits), else 3 significant digits: ``"2e+100"``."""
    if isinstance(value, int) and value < 10 ** 9:
        return str(value)
    if abs(Decimal(value)) < Decimal("1e300"):
        return f"{float(value):.3g}"
    value = Decimal(value)  # a Python int or Decimal beyond float64
    return f"{float(value.scaleb(-value.adjusted())):.3g}e+{value.adjusted()}"


def describe_claim(shape, dtype) -> str:
    """``"1400x1400x1400 int16 (5.49 GB)"``: what a header or an option claims."""
    count = math.prod(int(n) for n in shape) * dtype.itemsize
    return f"{'x'.join(map(str, shape))} {dtype.name} ({format_bytes(count)})"


def available_memory():
    """Bytes of memory a new allocation can use now, or None when unknown.

    Linux's ``MemAvailable`` (free memory plus caches it can drop), else the free
    physical pages.
    """
    try:
        with open("/proc/meminfo", "rb") as f:
            for line in f:
                if line.startswith(b"MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def check_memory(source, nbytes, what):
    """Raise when ``nbytes`` cannot fit in the memory available now.

    Parameters
    ----------
    source : str
        Named in the message.
    nbytes : int
        Bytes the load would hold at its peak.
    what : str
        What they hold, e.g. ``"5000x5000x5000 float64"``.

    Raises
    ------
    InputError
        ``"<what> would take 1 TB of memory; 21.4 GB is available"``.
    """
    free = available_memory()
    if free is not None and nbytes > free:
        raise InputError(source, f"{what} would take {format_bytes(nbytes)} of memory; "
                                 f"{format_bytes(free)} is available")


def out_of_memory(err, params) -> str:
    """The one-line message for a :class:`MemoryError`: ``"<input>: out of memory: ..."``.

    Parameters
    ----------
    err : MemoryError
        NumPy's says the shape and type of the array that did not fit.
    params : dict
        The command's parameters; its ``input`` (or only one of ``inputs``) is named.
    """
    inputs = params.get("inputs") or [params.get("input")]
    source = f"{inputs[0]}: " if len(inputs) == 1 and inputs[0] is not None else ""
    shape, dtype = getattr(err, "shape", None), getattr(err, "dtype", None)
    if shape is not None and dtype is not None:
        what = (f"{format_bytes(math.prod(shape) * dtype.itemsize)} for "
                f"{'x'.join(map(str, shape))} {dtype.name} did not fit")
    else:
        what = str(err) or "an allocation failed"
    return (f"{source}out of memory: {what}; try a coarser scheme (-s 6), a smaller or "
            f"downsampled volume, or --decimate")
