"""mtiso: isosurfaces of volumes by marching tetrahedra, with error estimates.

Public API: :func:`extract`, :func:`extract_block`, :func:`extract_labels`, :func:`measure`,
:func:`extract_chunked` and :func:`measure_chunked` (volumes bigger than memory),
:func:`load`, :class:`Volume`, :class:`GroundTruth`, :class:`Surface`, :data:`SCHEMES`.
"""

from mtiso.surface import Surface
from mtiso.volume import GroundTruth, Volume
from mtiso.schemes import SCHEMES
from mtiso.extract import Measures, extract, extract_block, measure
from mtiso.labels import extract_labels
from mtiso.chunked import ChunkedResult, extract_chunked, measure_chunked

__version__ = "0.1.0"


def load(path, **options):
    """Load a volume file, DICOM directory or ``phantom:`` spec into a :class:`Volume`.

    See :func:`mtiso.io.load` for the options.
    """
    from mtiso.io import load as _load

    return _load(path, **options)


__all__ = ["extract", "extract_block", "extract_labels", "measure", "Measures",
           "extract_chunked", "measure_chunked", "ChunkedResult", "load", "Volume",
           "GroundTruth", "Surface", "SCHEMES", "__version__"]
