"""Checkpoints of classified points, so an interrupted grid run resumes where it stopped.

A checkpoint is an ``.npz`` of integer lattice points, their outcome codes and steps,
tagged with a fingerprint of everything that decides those outcomes (model,
controller, settings); a checkpoint with another fingerprint is ignored, never
mixed in.  It is rewritten atomically after every finished tile.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from casroa.atomic import UNREADABLE

__all__ = ["PointCheckpoint"]

log = logging.getLogger(__name__)


class PointCheckpoint:
    """``{lattice point: (outcome code, steps)}`` persisted at ``path`` under ``fingerprint``."""

    def __init__(self, path: Path, fingerprint: str):
        self.path = Path(path)
        self.fingerprint = fingerprint

    def load(self) -> dict[tuple[int, int], tuple[int, int]]:
        if not self.path.is_file():
            return {}
        try:
            with np.load(self.path, allow_pickle=False) as data:
                if str(data["fingerprint"]) != self.fingerprint:
                    log.warning("ignoring %s: it was written for other settings", self.path)
                    return {}
                keys, codes, steps = data["points"], data["codes"], data["steps"]
        except UNREADABLE as exc:
            log.warning("ignoring unreadable checkpoint %s: %s", self.path, exc)
            return {}
        log.info("resuming from %s: %d points already classified", self.path, len(codes))
        return dict(zip(map(tuple, keys.tolist()), zip(codes.tolist(), steps.tolist())))

    def save(self, known: dict[tuple[int, int], tuple[int, int]]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        keys = np.array(list(known), dtype=np.int64).reshape(-1, 2)
        values = np.array(list(known.values()), dtype=np.int64).reshape(-1, 2)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, fingerprint=np.array(self.fingerprint), points=keys, codes=values[:, 0].astype(np.int8),
                         steps=values[:, 1])
            os.replace(tmp, self.path)
        except BaseException:
            os.unlink(tmp)
            raise

    def remove(self) -> None:
        """Delete the checkpoint, and its folder if nothing else is left in it."""
        self.path.unlink(missing_ok=True)
        try:
            self.path.parent.rmdir()
        except OSError:  # not empty, or not there
            pass
