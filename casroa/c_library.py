"""Compiling generated C into a shared library, cached by a hash of source, flags, compiler and CPU.

The cache lives in ``$CASROA_KERNEL_CACHE`` or else ``$XDG_CACHE_HOME/casroa/kernels``
(``~/.cache/casroa/kernels``).  A library is compiled to a temporary name and
renamed into place, so concurrent builds (Dask workers on one host) never load a
half-written file.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from casroa.cache_dirs import kernel_cache_dir
from casroa.errors import CasroaError

__all__ = ["CompileError", "FAST_FLAGS", "STRICT_FLAGS", "Library", "build_library", "find_compiler",
           "kernel_cache_dir"]

log = logging.getLogger(__name__)

# Fast-math style, minus -ffinite-math-only (the NaN/inf test must survive) and with
# sin/cos kept apart (gcc would fuse them into a sincos call it cannot vectorise).
# tests/test_compiled.py shows these do not change any classification against STRICT_FLAGS
# and CasADi's VM on the reference problems (the median final state moves by ~5e-16, the worst,
# on trajectories that nearly leave the ROA, by ~2e-6).  gcc caps the preferred vector width at
# what -march=native has: 512 bits was 1.3x faster than 256 on an AVX-512 core, same on AVX2.
FAST_FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp-simd", "-fno-math-errno",
              "-fno-trapping-math", "-fno-signed-zeros", "-fassociative-math", "-freciprocal-math",
              "-ffp-contract=fast", "-fno-builtin-sin", "-fno-builtin-cos", "-DCASROA_SIMD_MATH")
# IEEE evaluation in source order, no fused multiply-add: the reference for FAST_FLAGS.
STRICT_FLAGS = ("-O2", "-ffp-contract=off", "-fno-fast-math")


class CompileError(CasroaError, RuntimeError):
    """No working C compiler, or the generated source did not compile."""


@dataclass(frozen=True)
class Library:
    """A compiled shared library and how long getting it took (0 when it was cached)."""

    path: Path
    compile_seconds: float
    cached: bool


def find_compiler() -> str | None:
    """``$CC`` if set (empty means none), else ``gcc`` or ``cc`` on the PATH."""
    cc = os.environ.get("CC")
    if cc is not None:
        return shutil.which(cc) if cc else None
    return shutil.which("gcc") or shutil.which("cc")


def _compiler_identity(cc: str) -> str:
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        raise CompileError(f"the C compiler '{cc}' does not run: {exc}") from exc


def _cpu_identity() -> str:
    """What ``-march=native`` compiles for: a library built on an AVX-512 host must not be
    loaded from a shared cache on an AVX2 one (it would die of an illegal instruction)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.machine() + platform.processor()
    first = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        first.setdefault(key.strip(), value.strip())
    return " ".join([platform.machine(), first.get("model name", ""), first.get("flags", "")])


def build_library(source: str, name: str, flags: tuple[str, ...] = FAST_FLAGS, *,
                  cache_dir: Path | None = None, compiler: str | None = None) -> Library:
    """Compile ``source`` into ``<cache>/<name>-<hash>.so`` unless it is there already."""
    cc = compiler or find_compiler()
    if cc is None:
        raise CompileError("no C compiler found (set CC or install gcc)")
    cache = Path(cache_dir) if cache_dir is not None else kernel_cache_dir()
    ident = _compiler_identity(cc)
    target = _cpu_identity() if any(f.startswith("-march=native") for f in flags) else platform.machine()
    key = hashlib.sha256("\0".join([source, " ".join(flags), ident, target]).encode()).hexdigest()[:20]
    path = cache / f"{name}-{key}.so"
    if path.exists():
        try:
            ctypes.CDLL(str(path))  # a truncated or foreign file in the cache is rebuilt, not trusted
            return Library(path, 0.0, True)
        except OSError as exc:
            log.warning("discarding the cached kernel %s, which cannot be loaded (%s); compiling it again",
                        path, exc)
            path.unlink(missing_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=cache, prefix=".build-") as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source)
        out = Path(tmp) / f"{name}.so"
        cmd = [cc, *flags, "-fPIC", "-shared", "-o", str(out), str(src), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        except (OSError, subprocess.SubprocessError) as exc:
            raise CompileError(f"compiling {name} failed to run: {exc}") from exc
        if proc.returncode != 0:
            raise CompileError(f"compiling {name} failed ({' '.join(cmd[:1] + list(flags))}):\n"
                               f"{proc.stderr.strip()[-2000:]}")
        os.replace(out, path)
    seconds = time.perf_counter() - t0
    log.info("compiled %s in %.2f s", path.name, seconds)
    return Library(path, seconds, False)
