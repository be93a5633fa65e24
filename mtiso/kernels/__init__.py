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

import numpy as np

# the dtypes the kernels read in place (mtiso.kernels.lattice); others are converted
KERNEL_DTYPES = (np.uint8, np.int16, np.uint16, np.int32, np.float32, np.float64)
BOUNDSCHECK = os.environ.get("MTISO_BOUNDSCHECK", "") == "1"


def _boundscheck_cache_dir():
    """The bounds-checked build's cache folder, or None (no cache) if it cannot be written."""
    import numba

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
    import numba  # here, so that importing mtiso does not import numba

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


def on_first_compile(callback):
    """Call ``callback(module)`` once, when numba next starts compiling a function of mtiso
    (``module`` is its module's name, e.g. ``"mtiso.kernels.march"``).

    numba compiles a kernel on its first call and caches it on disk; loading it from
    the cache is not a compile. So the callback runs on a first run (or the first after
    an upgrade), before the seconds that compiling takes: for a "compiling ..." line.
    """
    from numba.core import event

    class FirstCompile(event.Listener):
        def on_start(self, ev):
            module = ev.data["dispatcher"].py_func.__module__
            if module.startswith("mtiso.") and self in listeners:
                listeners.remove(self)
                event.unregister("numba:compile", self)
                callback(module)

        def on_end(self, ev):
            pass

    listeners = [FirstCompile()]
    event.register("numba:compile", listeners[0])
