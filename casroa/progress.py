"""The progress hook every long piece of work reports to (silent unless one is given): a leaf."""

from __future__ import annotations

from typing import Callable, Protocol

__all__ = ["ProgressHook", "ProgressFactory", "advance_fn"]


class ProgressHook(Protocol):
    """Told how much work is planned (``total`` in ``unit``, None when unknown) and how much is done."""

    def plan(self, total: int | None, label: str, unit: str = "trajectories") -> None: ...

    def advance(self, n: int, note: str = "") -> None: ...


# Gives the hook for one labelled piece of work ("rays", "nominal/grid", "training", ...).
ProgressFactory = Callable[[str], ProgressHook]


def advance_fn(hook: ProgressHook | None) -> Callable[[int], None] | None:
    return None if hook is None else hook.advance
