"""numba kernels: values at lattice points (``values``) and the count/emit/measure passes
(``march``).

``MTISO_BOUNDSCHECK=1`` in the environment compiles every kernel with numba's bounds
checks, so that an index past an array raises IndexError instead of reading or writing
memory silently: for the property tests and for debugging (several times slower).
numba's cache key holds the signature and the bytecode but not the compile flags, so
that build is cached in a folder of its own (``boundscheck/`` under ``NUMBA_CACHE_DIR``,
or under this package's ``__pycache__``) and never mixes with the release build.
"""

import os
import tempfile

import numba

BOUNDSCHECK = os.environ.get("MTISO_BOUNDSCHECK", "") == "1"


def _boundscheck_cache_dir():
    """The bounds-checked build's cache folder, or None (no cache) if it cannot be written."""
    base = numba.config.CACHE_DIR or os.path.join(os.path.dirname(__file__), "__pycache__")
    path = os.path.join(base, "boundscheck")
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return None
    return path


def jit(**options):
    """``numba.njit(**options)``, bounds-checked and cached apart under MTISO_BOUNDSCHECK=1."""
    if not BOUNDSCHECK:
        return numba.njit(**options)

    def decorate(func):
        folder = _boundscheck_cache_dir() if options.get("cache") else None
        saved = numba.config.CACHE_DIR  # numba picks the cache folder when it decorates
        numba.config.CACHE_DIR = folder or saved
        try:
            return numba.njit(**{**options, "boundscheck": True, "cache": folder is not None})(func)
        finally:
            numba.config.CACHE_DIR = saved

    return decorate
