"""A 2-D slice of the state space through the equilibrium."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from casroa.errors import ModelError

__all__ = ["Slice2D"]


@dataclass(frozen=True, kw_only=True, eq=False)
class Slice2D:
    """The plane spanned by two states, every other state held at ``centre``.

    Points of the slice are given in the two states' own coordinates
    (absolute values, not offsets), shape ``(N, 2)``.
    """

    state_names: tuple[str, str]
    indices: tuple[int, int]
    centre: np.ndarray

    @classmethod
    def through(cls, state_names, all_names, centre) -> "Slice2D":
        names = tuple(state_names)
        if len(names) != 2 or names[0] == names[1]:
            raise ModelError(f"a slice needs two different state names, got {list(names)}")
        missing = [n for n in names if n not in all_names]
        if missing:
            raise ModelError(f"slice states {missing} are not states of the model; its states are {list(all_names)}")
        idx = tuple(list(all_names).index(n) for n in names)
        centre = np.asarray(centre, dtype=float).ravel()
        if centre.size != len(all_names):
            raise ModelError(f"slice centre: expected {len(all_names)} values, got {centre.size}")
        return cls(state_names=names, indices=idx, centre=centre)

    @property
    def centre2(self) -> np.ndarray:
        return self.centre[list(self.indices)]

    def lift(self, points) -> np.ndarray:
        """Full states for slice points (rows of ``points``)."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        X = np.tile(self.centre, (P.shape[0], 1))
        X[:, self.indices[0]] = P[:, 0]
        X[:, self.indices[1]] = P[:, 1]
        return X
