"""The ``interval`` estimator: the largest level of a quadratic ``V`` proven by interval arithmetic,
a certificate for any closed loop the interval evaluator replays (trig, saturation, networks),
with no polynomial or Taylor approximation of the model."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.certificates.certificate import (
    Certificate,
    CertificateStatus,
    QuadraticV,
    certified_level,
    cross_checked,
)
from casroa.certificates.sampled_check import sample_check
from casroa.errors import CasroaError
from casroa.interval.level import LevelProof, LevelProofSettings, prove_level

__all__ = ["IntervalCertificateSettings", "IntervalProof", "prove_certificate"]


@dataclass(frozen=True, kw_only=True)
class IntervalCertificateSettings(LevelProofSettings):
    """:class:`LevelProofSettings` with the defaults of a search for the largest level: thin
    annuli down to a ratio of ``1 + tolerance``, more boxes per annulus, more annuli.

    Parameters
    ----------
    n_check_points : int
        Points of the proven set where ``Vdot < 0`` is checked by sampling: a cross-check, not
        part of the proof (a proof the samples contradict certifies nothing).
    seed : int
        Seed of those points (the problem's seed).
    """

    max_boxes: int = 50_000
    max_annuli: int = 60
    tolerance: float = 1e-3
    n_check_points: int = 100_000
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class IntervalProof:
    """The interval estimator's record: the proof (None if there is none), where ``P`` came from,
    and the settings."""

    proof: LevelProof | None
    P_source: str
    settings: IntervalCertificateSettings

    def summary(self) -> dict:
        p = self.proof
        return {"P_source": self.P_source, "local_level": None if p is None else p.local_level,
                "annuli": 0 if p is None else len(p.annuli), "boxes": 0 if p is None else p.boxes,
                # The search stops at max_level: the proven level is then a lower bound of what holds.
                "reached_max_level": p is not None and p.level >= self.settings.max_level,
                "settings": asdict(self.settings)}


def prove_certificate(closed_loop, x_star, P, *, P_source: str, settings: IntervalCertificateSettings) -> Certificate:
    """The largest level of ``V = (x - x*)^T P (x - x*)`` that :func:`prove_level` proves with
    ``settings``, cross-checked on ``settings.n_check_points`` sampled points."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    P = np.asarray(P, dtype=float)
    V = QuadraticV(centre=x_star, P=P)
    names = tuple(closed_loop.state_names)
    try:
        proof = prove_level(closed_loop.rhs, closed_loop.x, x_star, P, settings)
    except CasroaError as exc:  # no level (not locally decreasing), or an operation without interval rule
        return Certificate(name="interval", V=V, level=0.0, status=CertificateStatus.NO_LEVEL, message=str(exc),
                           wall_time=time.perf_counter() - t0, state_names=names,
                           details=IntervalProof(proof=None, P_source=P_source, settings=settings))
    bad = sample_check(closed_loop, x_star, P, proof.level, settings.n_check_points, settings.seed)
    cert = Certificate(name="interval", V=V, level=certified_level(proof.level), status=CertificateStatus.PROVEN,
                       method=proof.method, wall_time=time.perf_counter() - t0, state_names=names,
                       details=IntervalProof(proof=proof, P_source=P_source, settings=settings))
    return cross_checked(cert, bad, settings.n_check_points)
