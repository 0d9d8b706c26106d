"""Threads of the OpenBLAS libraries loaded in this process (numpy's, scipy's).

threadpoolctl does this for Python in general; Blender does not ship it, so the add-on and
``core`` call each library's own ``*_set_num_threads`` through ctypes (the OpenBLAS builds
numpy and scipy bundle export them under the names of :data:`BLAS_CALLS`). Only OpenBLAS is
handled: it is what numpy and scipy's wheels (and Blender's numpy) bundle on linux-x64, the
platform of blender_manifest.toml. On other systems nothing is found and nothing changes.

Why ``core`` needs it: the synthesis (``core.synthesis``) is many small solves (least squares of
a few dozen unknowns, 4x4 products); on this 2-core machine OpenBLAS's second thread only costs
there. phone_dial with the intersection avoidance, wall time: 1.17 s with 2 threads, 0.73 s with
one (``benchmarks/bench_synthesis.py``).
"""

from __future__ import annotations

import ctypes
import numbers
import os
import sys
from contextlib import contextmanager

from .errors import InvalidInputError

#: (set function, get function) of OpenBLAS builds: the reference names, the 64-bit integer
#: builds numpy bundles, scipy's own prefixed build
BLAS_CALLS = (("openblas_set_num_threads", "openblas_get_num_threads"),
              ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
              ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
              ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"))

_HANDLES: dict = {}


def blas_libraries() -> list:
    """Paths of the OpenBLAS shared libraries loaded in this process (from /proc/self/maps)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            paths = {line.split(None, 5)[-1].strip() for line in fh if "openblas" in line.lower()}
    except OSError:           # not Linux: nothing found
        return []
    return sorted(p for p in paths if p.startswith("/") and os.path.isfile(p))


_SCANNED: dict = {"modules": -1, "paths": []}


def _calls() -> list:
    """[(path, setter, getter or None)] of every loaded OpenBLAS library with a set call.

    /proc/self/maps is read again only after a module was imported (a new library, e.g.
    scipy's, comes with an import); reading it costs milliseconds, a job step may be shorter."""
    if _SCANNED["modules"] != len(sys.modules):
        _SCANNED["paths"], _SCANNED["modules"] = blas_libraries(), len(sys.modules)
    found = []
    for path in _SCANNED["paths"]:
        if path not in _HANDLES:
            try:
                library = ctypes.CDLL(path)
            except OSError:
                _HANDLES[path] = None
                continue
            _HANDLES[path] = next(((getattr(library, s), getattr(library, g, None))
                                   for s, g in BLAS_CALLS if getattr(library, s, None) is not None), None)
        if _HANDLES[path] is not None:
            found.append((path, *_HANDLES[path]))
    return found


def get_blas_threads() -> dict:
    """{library path: its thread count} (libraries without a get call are left out)."""
    return {path: int(getter()) for path, _, getter in _calls() if getter is not None}


def set_blas_threads(count: int) -> dict:
    """Every loaded OpenBLAS library to ``count`` (>= 1) threads; {library path: threads it now reports}."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InvalidInputError(f"BLAS threads must be a whole number >= 1, not {count!r}")
    out = {}
    for path, setter, getter in _calls():
        setter(ctypes.c_int(count))
        out[path] = int(getter()) if getter is not None else count
    return out


def check_thread_count(value, what: str) -> None:
    """Refuse a BLAS thread count setting (``what`` names it in the message) that is neither None
    nor a whole number >= 1."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1):
        raise InvalidInputError(f"{what} must be a whole number >= 1 or None, not {value!r}")


@contextmanager
def blas_threads(count: int | None):
    """Run the block with ``count`` BLAS threads, then restore each library's own count.
    None leaves the threads as they are."""
    if count is None:
        yield
        return
    before = get_blas_threads()
    set_blas_threads(count)
    try:
        yield
    finally:
        for path, setter, _ in _calls():
            if path in before:
                setter(ctypes.c_int(before[path]))


def limited(generator, count: int | None):
    """A job generator (``core.jobs``) whose every step runs with ``count`` BLAS threads; between
    steps (the caller's code, e.g. Blender's event loop) the threads are the caller's. Returns the
    generator's return value."""
    while True:
        with blas_threads(count):
            try:
                item = next(generator)
            except StopIteration as stop:
                return stop.value
        yield item


__all__ = ["BLAS_CALLS", "blas_libraries", "check_thread_count", "get_blas_threads", "set_blas_threads", "blas_threads", "limited"]
