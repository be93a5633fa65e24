"""numba kernels: values at lattice points (``values``), the count/emit/measure passes
(``march``), the label map's pass (``labels``) and the refined crossings (``refine``).

A first run compiles them (about a minute) and numba caches them on disk; for small
volumes ``mtiso.extract`` runs them as plain Python instead while they are not compiled
(:func:`cached_only` says so without compiling, :func:`interpreted` gives that form).

``MTISO_BOUNDSCHECK=1`` in the environment compiles every kernel with numba's bounds
checks, so that an index past an array raises IndexError instead of reading or writing
memory silently: for the property tests and for debugging (several times slower).
numba's cache key holds the signature and the bytecode but not the compile flags, so
that build is cached in a folder of its own (``boundscheck/`` under ``NUMBA_CACHE_DIR``,
or under this package's ``__pycache__``) and never mixes with the release build.
"""

import contextlib
import os
import tempfile
import threading
import types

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
    # numba's own inlining types an inlined function again at each call site; the checks
    # are the same without it, and the build compiles about 15 % faster
    options = {name: value for name, value in options.items() if name != "inline"}

    def decorate(func):
        folder = _boundscheck_cache_dir() if options.get("cache") else None
        saved = numba.config.CACHE_DIR  # numba picks the cache folder when it decorates
        numba.config.CACHE_DIR = folder or saved
        try:
            return numba.njit(**{**options, "boundscheck": True, "cache": folder is not None})(func)
        finally:
            numba.config.CACHE_DIR = saved

    return decorate


class NotCompiled(Exception):
    """A kernel of mtiso was about to compile inside :func:`cached_only`."""


_CALLBACKS = []  # on_first_compile's, each called once
_REFUSING = [0]  # cached_only blocks open now
_LISTENING = []


def _listen():
    """Register, once, the one listener of numba's compile events: it refuses compiles inside
    ``cached_only`` (before any callback, so that no "compiling" line announces a compile
    that does not happen), else calls and forgets the waiting callbacks."""
    from numba.core import event

    if _LISTENING:
        return
    _LISTENING.append(True)

    class CompileStart(event.Listener):
        def on_start(self, ev):
            module = ev.data["dispatcher"].py_func.__module__
            if not module.startswith("mtiso."):
                return
            if _REFUSING[0]:
                raise NotCompiled(module)
            callbacks = _CALLBACKS[:]
            del _CALLBACKS[:]
            for callback in callbacks:
                callback(module)

        def on_end(self, ev):
            pass

    event.register("numba:compile", CompileStart())


def on_first_compile(callback):
    """Call ``callback(module)`` once, when numba next starts compiling a function of mtiso
    (``module`` is its module's name, e.g. ``"mtiso.kernels.march"``).

    numba compiles a kernel on its first call and caches it on disk; loading it from
    the cache is not a compile. So the callback runs on a first run (or the first after
    an upgrade), before the seconds that compiling takes: for a "compiling ..." line.
    """
    _listen()
    _CALLBACKS.append(callback)


@contextlib.contextmanager
def cached_only():
    """Within the block, a kernel of mtiso that numba would compile (it is neither compiled
    in this process nor in numba's cache) raises :class:`NotCompiled` instead, before
    it runs: a caller can then run the kernels' plain-Python form (:func:`interpreted`)."""
    _listen()
    with _LOCK:
        _REFUSING[0] += 1
    try:
        yield
    finally:
        with _LOCK:
            _REFUSING[0] -= 1


def interpreted(module):
    """The jitted functions of ``module`` as plain Python, a namespace by name.

    Each is the function numba was given, with globals in which every jitted function
    (of any module) is replaced by its plain form in turn, so that running one compiles
    nothing. Thousands of times slower than compiled, but immediate: for volumes so
    small that compiling (about a minute on a first run) would be most of the time.
    The kernels are written so that both give the same bytes (tests/test_interpreted.py).
    """
    with _LOCK:
        if module.__name__ not in _INTERPRETED:
            namespace = _plain_namespace(module.__dict__, {})
            _INTERPRETED[module.__name__] = types.SimpleNamespace(**{
                name: value for name, value in namespace.items()
                if _is_dispatcher(module.__dict__.get(name))})
        return _INTERPRETED[module.__name__]


_LOCK = threading.Lock()
_INTERPRETED = {}


def _is_dispatcher(value):
    from numba.core.dispatcher import Dispatcher

    return isinstance(value, Dispatcher)


def _plain_namespace(globals_, namespaces):
    """A copy of a module's globals with its jitted functions in plain form (``namespaces``
    maps module names to the copies being made, so that modules importing from each
    other end)."""
    name = globals_["__name__"]
    if name in namespaces:
        return namespaces[name]
    namespace = namespaces[name] = {}
    for key, value in globals_.items():
        if _is_dispatcher(value):
            func = value.py_func
            value = types.FunctionType(func.__code__,
                                       _plain_namespace(func.__globals__, namespaces),
                                       func.__name__, func.__defaults__, func.__closure__)
        namespace[key] = value
    return namespace
