"""casroa.heap.roomy_heap: the validated integrator's loop without a page fault per temporary."""

import os
import subprocess
import sys

import pytest

from casroa.heap import _mallopt, roomy_heap

glibc = pytest.mark.skipif(_mallopt() is None, reason="glibc's mallopt is not there")

# A loop shaped like a Lohner step's (temporaries made and dropped, of `rows` x 6 x 14 doubles: 300
# rows are 200 kB, 3000 rows 2 MB), in a fresh process so the heap starts the same each time: its
# minor page faults inside roomy_heap or not, after the block, and whether the block kept the heap.
# The warm-up makes and frees only the small size, so a large size meets a heap with no history.
_LOOP = """
import contextlib, resource, sys
import numpy as np
from casroa.heap import roomy_heap

def faults(rows, rounds=100):
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.ones((rows, 6, 14))
    for _ in range(rounds):
        b = a * 2.0
        c = b + a
        d = np.abs(c) @ np.ones((14, 6))
        del b, c, d
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start

rows = int(sys.argv[2])
faults(300)
with roomy_heap() if sys.argv[1] == "roomy" else contextlib.nullcontext(False) as applied:
    inside = faults(rows)
print(inside, faults(rows), applied)
"""


def _run(mode: str, rows: int = 300, **env) -> tuple[int, int, bool]:
    base = {k: v for k, v in os.environ.items() if not (k.startswith("MALLOC_") or k == "GLIBC_TUNABLES")}
    out = subprocess.run([sys.executable, "-c", _LOOP, mode, str(rows)], capture_output=True, text=True,
                         check=True, env={**base, **env})
    inside, after, applied = out.stdout.split()
    return int(inside), int(after), applied == "True"


@glibc
@pytest.mark.parametrize("rows", [300, 3000])
def test_roomy_heap_keeps_the_pages_and_gives_the_pad_back(rows):
    plain, _, _ = _run("plain", rows)
    roomy, after, applied = _run("roomy", rows)
    assert applied
    assert plain > 2000, plain  # glibc's defaults: the temporaries' pages come and go
    assert roomy < plain / 20, (roomy, plain)
    if rows == 300:  # small blocks live in the heap: with the default pad back, its top comes and goes again
        assert after > plain / 4, (after, plain)


@glibc
def test_roomy_heap_leaves_the_users_malloc_settings_alone():
    plain, _, _ = _run("plain", MALLOC_MMAP_THRESHOLD_="131072")
    roomy, _, applied = _run("roomy", MALLOC_MMAP_THRESHOLD_="131072")
    assert not applied and roomy > plain / 2, (roomy, plain)


def test_roomy_heap_refuses_a_pad_it_cannot_pass_to_malloc():
    with pytest.raises(ValueError, match="pad_bytes"):
        with roomy_heap(2 ** 31):
            pass
