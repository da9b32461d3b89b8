"""Where casroa keeps what it can rebuild: compiled kernels and trained networks.

Each lives in the folder its environment variable names, or else in the user cache
directory (``$XDG_CACHE_HOME/casroa/<kind>``, default ``~/.cache/casroa/<kind>``), so a
run from any working directory finds it.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["kernel_cache_dir", "network_cache_dir"]


def _user_cache(kind: str, variable: str) -> Path:
    env = os.environ.get(variable)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "casroa" / kind


def kernel_cache_dir() -> Path:
    """``$CASROA_KERNEL_CACHE``, else ``~/.cache/casroa/kernels``."""
    return _user_cache("kernels", "CASROA_KERNEL_CACHE")


def network_cache_dir() -> Path:
    """``$CASROA_NETWORK_CACHE``, else ``~/.cache/casroa/networks``."""
    return _user_cache("networks", "CASROA_NETWORK_CACHE")
