"""The progress hook every long piece of work reports to (silent unless one is given): a leaf.

The simulation estimators are handed their hook.  The provers (SOS, interval, robust, polynomial
V) run deep call chains whose steps (multiplier degrees, shells, box batches, iterations) are
far from the estimator; they report with :func:`step` to the hook that :func:`reporting` made
current for the work now running (a context variable: per thread, so a worker thread reports
nothing), instead of a hook threaded through every signature.
"""

from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from typing import Callable, Protocol

__all__ = ["ProgressHook", "ProgressFactory", "advance_fn", "reporting", "step"]


class ProgressHook(Protocol):
    """Told how much work is planned (``total`` in ``unit``, None when unknown) and how much is done."""

    def plan(self, total: int | None, label: str, unit: str = "trajectories") -> None: ...

    def advance(self, n: int, note: str = "") -> None: ...


# Gives the hook for one labelled piece of work ("rays", "nominal/grid", "training", ...).
ProgressFactory = Callable[[str], ProgressHook]


def advance_fn(hook: ProgressHook | None) -> Callable[[int], None] | None:
    return None if hook is None else hook.advance


_current: ContextVar["ProgressHook | None"] = ContextVar("casroa_progress", default=None)


@contextmanager
def reporting(hook: ProgressHook | None):
    """Within it, :func:`step` reports to ``hook`` (None: nowhere)."""
    token = _current.set(hook)
    try:
        yield hook
    finally:
        _current.reset(token)


def step(note: str, n: int = 1) -> None:
    """One step of the work now running is done (``note`` says which); silent without a hook."""
    hook = _current.get()
    if hook is not None:
        hook.advance(n, note)
