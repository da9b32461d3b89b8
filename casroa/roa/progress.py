"""Progress reporting hook shared by the estimators (silent unless given)."""

from __future__ import annotations

from typing import Callable, Protocol

__all__ = ["ProgressHook", "advance_fn"]


class ProgressHook(Protocol):
    """Told how many trajectories are planned and how many have finished."""

    def plan(self, total: int | None, label: str, unit: str = "trajectories") -> None: ...

    def advance(self, n: int, note: str = "") -> None: ...


def advance_fn(hook: ProgressHook | None) -> Callable[[int], None] | None:
    return None if hook is None else hook.advance
