"""One BLAS thread while the solver runs.

The solver's linear algebra is small (6 x 6 to about 100 x 100). The OpenBLAS that numpy's wheels
bundle (and Blender's numpy with them) splits such calls over every core, and its threads wait by
spinning: on this 2-core machine a 300-frame solve took 3x the CPU time of one thread on numpy 1.26
for the same wall time, and 6x when another process held the second core (numpy 2). So the public
solver calls run with OpenBLAS set to one thread and put the caller's setting back afterwards.

Found through the library numpy loaded, by ctypes (what threadpoolctl does, without the
dependency). A numpy on another BLAS (Accelerate, MKL) is left as it is.

The switch is process-wide (OpenBLAS has no per-thread setting): while a solve runs, in the
add-on's worker thread too, every other numpy call in Blender also runs on one BLAS thread, and a
count set by someone else during the solve is replaced by the one found when it started.
"""
from __future__ import annotations

import ctypes
import functools
import glob
import os
import threading

import numpy as np

__all__ = ["blas_threads", "single_threaded"]

# Symbol prefixes: numpy 2's wheels bundle scipy-openblas, numpy 1.26's OpenBLAS; the 64-bit integer
# builds add the 64_ suffix.
_PREFIXES = ("scipy_openblas", "openblas")
_SUFFIXES = ("64_", "")


def _library_candidates():
    """Paths of the OpenBLAS libraries numpy ships (Linux / Windows: numpy.libs beside numpy or
    numpy/.libs; macOS: numpy/.dylibs)."""
    package = os.path.dirname(np.__file__)
    folders = (package + ".libs", os.path.join(package, ".libs"), os.path.join(package, ".dylibs"))
    for folder in folders:
        yield from sorted(glob.glob(os.path.join(folder, "*openblas*")))


def _find():
    """(get, set) ctypes functions of numpy's OpenBLAS, or None."""
    for path in _library_candidates():
        try:
            lib = ctypes.CDLL(path)  # already loaded by numpy: the same handle
        except OSError:
            continue
        for prefix in _PREFIXES:
            for suffix in _SUFFIXES:
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype, get.argtypes = ctypes.c_int, []
                    put.restype, put.argtypes = None, [ctypes.c_int]
                    return get, put
    return None


_LOCK = threading.Lock()
_DEPTH = 0
_SAVED = None


@functools.cache
def _library():
    """``_find``'s answer, looked up once."""
    try:
        return _find()
    except Exception:  # a strange install must not stop the solver: leave BLAS as it is
        return None


def blas_threads() -> int | None:
    """The number of threads numpy's OpenBLAS uses now, or None when numpy has another BLAS."""
    lib = _library()
    return None if lib is None else int(lib[0]())


def single_threaded(function):
    """Decorator: run ``function`` with one OpenBLAS thread, the caller's count restored after.
    Nested and concurrent calls (the add-on's worker thread) share one switch."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        global _DEPTH, _SAVED
        lib = _library()
        if lib is None:
            return function(*args, **kwargs)
        with _LOCK:
            if _DEPTH == 0:
                _SAVED = lib[0]()
                if _SAVED != 1:
                    lib[1](1)
            _DEPTH += 1
        try:
            return function(*args, **kwargs)
        finally:
            with _LOCK:
                _DEPTH -= 1
                if _DEPTH == 0 and _SAVED != 1:
                    lib[1](_SAVED)

    return wrapper
