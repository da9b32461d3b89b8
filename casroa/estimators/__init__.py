"""The one registry of estimators, in the order a run does them (the volume estimator measures the
certificates found before it).  Each entry is a whole plug-in (:class:`Estimator`): its settings
class, how its problem-file table is read and checked, how it runs, and its row of a table.
Adding an estimator is one module here and its line below."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from casroa.estimators import (
    grid,
    interval,
    lyapunov,
    rays,
    robust,
    sampling,
    sos,
    validated,
    volume,
)
from casroa.estimators.base import EstimationContext, Estimator
from casroa.toml_tables import TableReader, settings_from_table

__all__ = ["ESTIMATORS", "EstimationContext", "Estimator", "FileContext", "estimator_of", "read_settings"]

ESTIMATORS: dict[str, Estimator] = {e.name: e for e in (
    rays.ESTIMATOR, sampling.ESTIMATOR, grid.ESTIMATOR, sos.ESTIMATOR, interval.ESTIMATOR, robust.ESTIMATOR,
    lyapunov.ESTIMATOR, validated.ESTIMATOR, volume.ESTIMATOR,
)}


@dataclass(frozen=True, kw_only=True)
class FileContext:
    """What an estimator's ``validate`` may check its settings against: the file, the estimators it
    runs, every estimator's settings, the controllers compared, whether there is a learned model."""

    path: Path
    run: tuple[str, ...]
    settings: Mapping[str, Any]
    controllers: tuple[str, ...]
    learning: bool


def estimator_of(result_name: str, estimate: Mapping | None = None) -> Estimator:
    """The estimator of a ``summary.json`` entry: its ``estimator`` field, else its name (``robust_learned``
    is the ``robust`` estimator's)."""
    name = (estimate or {}).get("estimator") or result_name
    return ESTIMATORS.get(name) or ESTIMATORS[name.split("_", 1)[0]]


def read_settings(estimator: Estimator, reader: TableReader, seed: int):
    """``estimator``'s settings from its table (absent: an empty one), the problem's ``seed`` given to
    the settings that draw at random."""
    if estimator.read is not None:
        return estimator.read(reader, seed)
    return settings_from_table(estimator.settings, reader, fixed={"seed": seed})
