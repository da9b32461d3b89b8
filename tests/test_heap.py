"""casroa.heap.roomy_heap: the validated integrator's loop without a page fault per temporary."""

import os
import subprocess
import sys

import pytest

from casroa.heap import _mallopt

pytestmark = pytest.mark.skipif(_mallopt() is None or "MALLOC_TOP_PAD_" in os.environ,
                                reason="glibc's mallopt is not there, or the user set the pad")

# A loop shaped like a Lohner step's (temporaries of a few hundred kB, made and dropped), in a fresh
# process so the heap starts the same each time: its minor page faults, inside roomy_heap or not,
# and after the block.
_LOOP = """
import contextlib, resource, sys
import numpy as np
from casroa.heap import roomy_heap

def faults(rounds=100):
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.ones((300, 6, 14))
    for _ in range(rounds):
        b = a * 2.0
        c = b + a
        d = np.abs(c) @ np.ones((14, 6))
        del b, c, d
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start

faults()
with roomy_heap() if sys.argv[1] == "roomy" else contextlib.nullcontext(False) as applied:
    inside = faults()
print(inside, faults(), applied)
"""


def _run(mode: str) -> tuple[int, int, bool]:
    # Only what the interpreter needs of the environment: the tests before this one may have set
    # variables (the CLI's OPENBLAS_NUM_THREADS, CC, the caches) that change a process's heap.
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG", "TMPDIR", "VIRTUAL_ENV")}
    out = subprocess.run([sys.executable, "-c", _LOOP, mode], capture_output=True, text=True, check=True, env=env)
    inside, after, applied = out.stdout.split()
    return int(inside), int(after), applied == "True"


def test_roomy_heap_keeps_the_pages_and_gives_the_default_back():
    plain, _, _ = _run("plain")
    roomy, after, applied = _run("roomy")
    assert applied  # glibc's mallopt took the pad
    assert plain > 2000, plain  # glibc's default pad: the heap's top goes back and forth, page by page
    assert roomy < plain / 20, (roomy, plain)
    assert after > plain / 4, (after, plain)  # the default is back after the block
