"""A roomier heap for loops that make and drop large numpy arrays, step after step.

glibc's ``malloc`` serves a block above its mmap threshold by a fresh ``mmap`` and gives it back
at ``free``, and hands the top of its heap back to the kernel once more than its trim threshold is
free there: either way the pages are faulted in again at the next allocation.  A loop whose
temporaries are a few hundred kilobytes to a few megabytes each (the validated integrator's stacks
of Lohner sets) then spends its time in page faults.  Measured on 256 cells of the planar quadrotor,
one process: 45.8 s wall, 7.2 s of it in the kernel; with the heap kept, 35.7 s, none in the
kernel, the same steps and enclosures to the bit (where memory lives is not an operand of any
floating-point operation here).

:func:`roomy_heap` keeps it for a block: a 64 MiB pad at the heap's top, a trim threshold above it,
and an mmap threshold of 32 MiB (the most glibc's own dynamic threshold would ever reach; without
it, the pad helps only once large blocks have been freed before, since setting any of these
switches the dynamic threshold off for good).  After the last open block the pad and the trim
threshold are glibc's defaults again; the mmap threshold stays at 32 MiB.  Nothing is done on
another C library, or where the user chose malloc's settings (``MALLOC_*_`` variables or malloc
tunables in ``GLIBC_TUNABLES``).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import threading

__all__ = ["roomy_heap"]

# glibc's mallopt parameters, and the defaults of mallopt(3).
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
_DEFAULT_PAD = _DEFAULT_TRIM = 128 * 1024
PAD_BYTES = 64 * 1024 * 1024
MMAP_THRESHOLD = 32 * 1024 * 1024


@functools.cache
def _mallopt():
    """glibc's ``mallopt`` from the symbols the process already has (no library search, which runs
    other programs), or None (another C library, or a platform without ``dlopen(NULL)``)."""
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):
            return None
        fn = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return fn


def _user_chose() -> bool:
    return (any(k.startswith("MALLOC_") and k.endswith("_") for k in os.environ)
            or "glibc.malloc" in os.environ.get("GLIBC_TUNABLES", ""))


class _OpenBlocks:
    """The blocks open in this process (the allocator is one per process, and so is this count):
    the defaults come back when the last one closes, not while another thread's is running."""

    def __init__(self):
        self.lock = threading.Lock()
        self.count = 0


_OPEN = _OpenBlocks()


@contextlib.contextmanager
def roomy_heap(pad_bytes: int = PAD_BYTES):
    """glibc's heap kept for the block (module docstring).  Yields whether it was."""
    if not 0 < pad_bytes < 2 ** 30:
        raise ValueError(f"pad_bytes must be in (0, 2^30), not {pad_bytes!r}")
    mallopt = None if _user_chose() else _mallopt()
    if mallopt is None:
        yield False
        return
    with _OPEN.lock:
        ok = (mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(_M_TOP_PAD, int(pad_bytes)) == 1
              and mallopt(_M_TRIM_THRESHOLD, 2 * int(pad_bytes)) == 1)
        _OPEN.count += 1
    try:
        yield ok
    finally:
        with _OPEN.lock:
            _OPEN.count -= 1
            if _OPEN.count == 0:
                mallopt(_M_TOP_PAD, _DEFAULT_PAD)
                mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM)
