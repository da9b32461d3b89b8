"""A roomier heap for loops that make and drop large numpy arrays, step after step.

glibc's ``malloc`` hands the top of its heap back to the kernel once more than its pad is free
there, and takes it back, page by page, at the next allocation: a loop whose temporaries are a
few hundred kilobytes each (the validated integrator's stacks of Lohner sets) then spends its time
in page faults. Measured on 256 cells of the planar quadrotor, one process: 45.8 s wall, 7.2 s of
it in the kernel; with a 64 MiB pad 36.0 s, none in the kernel, every bound the same (the pad
changes where memory lives, not a single floating-point operation). :func:`roomy_heap` sets that pad
for a block and puts glibc's default back after it. It does nothing on another C library, or where
the user has chosen the pad (``MALLOC_TOP_PAD_`` in the environment).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os

__all__ = ["roomy_heap"]

_M_TOP_PAD = -2  # glibc's mallopt parameter
_GLIBC_DEFAULT_PAD = 128 * 1024  # mallopt(3): "The default value for this parameter is 128*1024"
PAD_BYTES = 64 * 1024 * 1024


@functools.cache
def _mallopt():
    """glibc's ``mallopt`` from the symbols the process already has (no library search, which runs
    other programs), or None (another C library)."""
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):
            return None
        fn = libc.mallopt
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return fn


@contextlib.contextmanager
def roomy_heap(pad_bytes: int = PAD_BYTES):
    """glibc's heap keeps ``pad_bytes`` at its top for the block (module docstring); its default
    after.  Yields whether the pad was set."""
    mallopt = None if "MALLOC_TOP_PAD_" in os.environ else _mallopt()
    if mallopt is None or mallopt(_M_TOP_PAD, int(pad_bytes)) != 1:
        yield False
        return
    try:
        yield True
    finally:
        mallopt(_M_TOP_PAD, _GLIBC_DEFAULT_PAD)
