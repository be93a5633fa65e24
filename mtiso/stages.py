"""Stages of a run: their timing, and a callback for progress display (standard library
only, so that the command line's start-up does not pay for the pipeline)."""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager


class Stages:
    """Times the stages of a run and tells ``on_stage`` about them:
    ``on_stage("begin", key, label)``, ``on_stage("end", key, seconds)`` and
    ``on_stage("detail", None, text)``, where ``text`` may be a function that returns
    it (called only by a display that shows details), and ``on_stage("warning", None,
    text)`` when a step did not do what was asked."""

    def __init__(self, on_stage=None):
        self.on_stage = on_stage or (lambda event, key, value: None)
        self.timing: dict = {}

    @contextmanager
    def stage(self, key: str, label: str):
        start = self._begin(key, label)
        try:
            yield
        finally:
            self._end(key, start)

    def background(self, key: str, label: str, work, *args, **kwargs) -> Future:
        """The next stage, ``work(*args, **kwargs)``, run in another thread while this
        one goes on; ``result()`` of the returned future waits for it (and raises its
        error)."""
        start = self._begin(key, label)

        def timed():
            try:
                return work(*args, **kwargs)
            finally:
                self._end(key, start)

        pool = ThreadPoolExecutor(max_workers=1)
        try:
            return pool.submit(timed)
        finally:
            pool.shutdown(wait=False)

    def detail(self, text: str):
        self.on_stage("detail", None, text)

    def warn(self, text: str):
        self.on_stage("warning", None, text)

    def _begin(self, key, label):
        self.on_stage("begin", key, label)
        return time.perf_counter()

    def _end(self, key, start):
        elapsed = time.perf_counter() - start
        self.timing[key] = self.timing.get(key, 0.0) + elapsed
        self.on_stage("end", key, elapsed)
