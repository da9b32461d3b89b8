"""The largest level of a quadratic ``V`` proven by interval arithmetic: a certificate for any
closed loop the interval evaluator replays (trig, saturation, networks), with no polynomial
or Taylor approximation of the model."""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.errors import CasroaError
from casroa.interval.level import LevelProof, LevelProofSettings, prove_level
from casroa.roa.certificate import ProvenLevelResult, sample_check

__all__ = ["IntervalCertificate", "IntervalCertificateSettings", "prove_certificate"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class IntervalCertificateSettings(LevelProofSettings):
    """:class:`LevelProofSettings` with the defaults of a search for the largest level: thin
    annuli down to a ratio of ``1 + tolerance``, more boxes per annulus, more annuli."""

    max_boxes: int = 50_000
    max_annuli: int = 60
    tolerance: float = 1e-3
    n_check_points: int = 100_000  # a sampled cross-check of Vdot < 0 in the set (not part of the proof)
    seed: int = 0


@dataclass(frozen=True, kw_only=True, eq=False)
class IntervalCertificate(ProvenLevelResult):
    """``{(x - centre)^T P (x - centre) <= level}`` lies in the ROA (``proof``), or ``status`` says why
    there is no level."""

    proof: LevelProof | None
    P: np.ndarray
    P_source: str
    centre: np.ndarray
    slice_indices: tuple[int, int] | None
    wall_time: float
    settings: IntervalCertificateSettings
    status: str = "proven"
    message: str = ""
    sampled_violations: int = 0  # points of the set with Vdot >= 0 found by sampling: must be 0

    name = "interval"

    def summary(self) -> dict:
        p = self.proof
        return {
            "area": self.area, "status": self.status, "message": self.message, "level": self.level,
            "P": self.P, "P_source": self.P_source, "centre": self.centre,
            "how": None if p is None else p.method,
            "local_level": None if p is None else p.local_level,
            "annuli": 0 if p is None else len(p.annuli), "boxes": 0 if p is None else p.boxes,
            # The search stops at max_level: the proven level is then a lower bound of what holds.
            "reached_max_level": p is not None and p.level >= self.settings.max_level,
            "sampled_points": self.settings.n_check_points if p is not None else 0,
            "sampled_violations": self.sampled_violations,
            "counts": self.counts, "n_simulated": 0, "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def prove_certificate(closed_loop, x_star, P, *, P_source: str, settings: IntervalCertificateSettings,
                      slice_indices: tuple[int, int] | None = None) -> IntervalCertificate:
    """The largest level of ``V`` that :func:`prove_level` proves with ``settings``."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    P = np.asarray(P, dtype=float)
    try:
        proof = prove_level(closed_loop.rhs, closed_loop.x, x_star, P, settings)
    except CasroaError as exc:  # no level (not locally decreasing), or an operation without interval rule
        return IntervalCertificate(proof=None, P=P, P_source=P_source, centre=x_star, slice_indices=slice_indices,
                                   wall_time=time.perf_counter() - t0, settings=settings, status="no_level",
                                   message=str(exc))
    bad = sample_check(closed_loop, x_star, P, proof.level, settings.n_check_points, settings.seed)
    if bad:  # a proof the samples contradict is a bug: say so, and certify nothing
        log.error("interval certificate contradicted: %d of %d sampled points of V <= %.6g have Vdot >= 0", bad,
                  settings.n_check_points, proof.level)
        return IntervalCertificate(proof=None, P=P, P_source=P_source, centre=x_star, slice_indices=slice_indices,
                                   wall_time=time.perf_counter() - t0, settings=settings, status="contradicted",
                                   message=f"{bad} sampled points of the proven set have Vdot >= 0",
                                   sampled_violations=bad)
    return IntervalCertificate(proof=proof, P=P, P_source=P_source, centre=x_star, slice_indices=slice_indices,
                               wall_time=time.perf_counter() - t0, settings=settings)
