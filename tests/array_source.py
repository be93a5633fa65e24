"""A Source (``mtiso.io.sources``) of an in-memory array that records what it is asked to
read: the chunked extraction's tests use it to check the layers each task reads."""

import numpy as np


class ArraySource:
    """``array``'s layers, read as a Source is (a new C-contiguous array a call); the
    (first, stop) of every read in ``reads`` (in this process)."""

    def __init__(self, array, affine=None, space="voxel"):
        self.array = np.asarray(array)
        self.shape, self.dtype = self.array.shape, self.array.dtype
        self.affine = np.eye(4) if affine is None else np.asarray(affine, dtype=np.float64)
        self.space, self.path, self.format, self.chunks, self.meta = (space, "<test array>",
                                                                      "array", None, {})
        self.reads = []

    def read(self, first, stop, rows=None):
        assert 0 <= first < stop <= self.shape[0], (first, stop)
        if rows is None or rows[0] == 0:  # a slab read a chunk high at a time: one read
            self.reads.append((first, stop))
        rows = slice(None) if rows is None else slice(*rows)
        return np.ascontiguousarray(self.array[first:stop, rows])
