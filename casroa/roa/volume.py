"""The full-state ROA volume: uniform samples of a box ``domain``, each simulated to its outcome.

This is how the field's tools measure a ROA and a certificate (LyZNet, neural-Lyapunov
verifiers): the converged fraction of the domain, and the *certified fraction* of a certified
set, the converged samples inside it over all converged samples.  A sample inside a certified
set that does not converge contradicts the certificate; the count is reported and must be 0.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from casroa.errors import InvalidSetting, ModelError
from casroa.progress import ProgressHook, advance_fn
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome, count_outcomes, step_summary

__all__ = ["SEQUENCES", "VolumeResult", "VolumeSettings", "binomial_interval", "estimate_volume", "volume_samples"]

SEQUENCES = ("random", "sobol", "halton")


# Points the estimator holds at once (states, outcomes, steps): 1e8 of a 12-state loop are ~12 GB.
MAX_SAMPLES = 10**8

@dataclass(frozen=True, kw_only=True)
class VolumeSettings:
    """``n_samples`` points in ``domain`` (one ``[low, high]`` per state, absolute coordinates):
    ``sequence = "random"`` draws them pseudo-randomly (numpy's PCG64, ``seed``), so the 95 %
    Clopper-Pearson intervals are exact binomial intervals; ``"sobol"`` and ``"halton"`` are
    scrambled quasi-random points (scipy.stats.qmc): the same intervals are then reported, but
    they are not derived for such points (whose errors are usually smaller).

    Parameters
    ----------
    domain : list
        One ``[low, high]`` per state, absolute coordinates: the box sampled (required to run it).
    n_samples : int
        Points drawn, each simulated to its outcome (at most ``1e8``).
    sequence : {"random", "sobol", "halton"}
        Pseudo-random points, or scrambled quasi-random ones.
    confidence : float
        Of the Clopper-Pearson intervals of every fraction.
    seed : int
        Of the draw (the problem's seed).
    """

    domain: tuple[tuple[float, float], ...] | None = None
    n_samples: int = 90_000
    sequence: str = "random"
    confidence: float = 0.95
    seed: int = 0

    def __post_init__(self):
        if self.domain is not None:
            box = tuple(tuple(float(v) for v in side) for side in self.domain)
            if not box or any(len(side) != 2 or not (np.isfinite(side).all() and side[0] < side[1]) for side in box):
                raise InvalidSetting("domain", "one [low, high] per state with low < high", self.domain)
            object.__setattr__(self, "domain", box)
        if not (isinstance(self.n_samples, int) and 1 <= self.n_samples <= MAX_SAMPLES):
            raise InvalidSetting("n_samples", f"an integer in [1, {MAX_SAMPLES:.0e}]", self.n_samples)
        if self.sequence not in SEQUENCES:
            raise InvalidSetting("sequence", f"one of {', '.join(SEQUENCES)}", self.sequence)
        if not 0 < self.confidence < 1:
            raise InvalidSetting("confidence", "in (0, 1)", self.confidence)


def binomial_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a proportion ``k / n`` (``(0, 1)`` when ``n = 0``)."""
    from scipy.stats import beta

    if n == 0:
        return 0.0, 1.0
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def volume_samples(settings: VolumeSettings) -> np.ndarray:
    """The ``n_samples`` points of ``domain`` (rows), reproducible from ``seed``."""
    lo, hi = np.array(settings.domain).T
    n, d = settings.n_samples, len(lo)
    if settings.sequence == "random":
        U = np.random.default_rng(settings.seed).uniform(size=(n, d))
    else:
        from scipy.stats import qmc

        import warnings

        engine = (qmc.Sobol(d, scramble=True, seed=settings.seed) if settings.sequence == "sobol"
                  else qmc.Halton(d, scramble=True, seed=settings.seed))
        with warnings.catch_warnings():
            # Sobol' points are balanced only in blocks of 2^m (scipy warns for other n): the docs say so.
            warnings.simplefilter("ignore", UserWarning)
            U = engine.random(n)
    return lo + U * (hi - lo)


@dataclass(frozen=True, kw_only=True, eq=False)
class VolumeResult:
    """The samples, their outcomes, and the certified fraction of each certificate of the run."""

    settings: VolumeSettings
    points: np.ndarray
    outcomes: np.ndarray
    steps: np.ndarray
    certificates: tuple
    slice_indices: tuple[int, int] | None
    wall_time: float
    # The same samples simulated again with the proven certificates joining the converged set
    # (a trajectory stops once it enters one): steps, outcomes and time of that pass, if made.
    stopping: dict | None = None

    name = "volume"

    @property
    def box_volume(self) -> float:
        return float(np.prod([b - a for a, b in self.settings.domain]))

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes(self.outcomes)

    @property
    def fraction(self) -> float:
        return float(np.mean(self.outcomes == Outcome.CONVERGED))

    @property
    def volume(self) -> float:
        return self.fraction * self.box_volume

    @property
    def area(self) -> float:
        """For a 2-state system the volume is the area of its (only) slice; otherwise not an area."""
        return self.volume if self.points.shape[1] == 2 else float("nan")

    def certified(self, cert) -> dict:
        inside = cert.contains(self.points)
        converged = self.outcomes == Outcome.CONVERGED
        k, n = int(np.sum(inside & converged)), int(np.sum(converged))
        lo, hi = binomial_interval(k, n, self.settings.confidence)
        bad = inside & ~converged
        return {
            **cert.export(),
            "certified_fraction": k / n if n else float("nan"),
            "certified_fraction_interval": [lo, hi],
            "samples_inside": int(np.sum(inside)),
            "samples_inside_not_converged": int(np.sum(bad)),
            "first_contradictions": self.points[bad][:5].tolist(),
            "fraction_of_domain": float(np.mean(inside)),
            "volume_of_set": cert.volume(),
        }

    def summary(self) -> dict:
        n = self.points.shape[0]
        k = int(np.sum(self.outcomes == Outcome.CONVERGED))
        lo, hi = binomial_interval(k, n, self.settings.confidence)
        return {
            "area": self.area,
            "volume": self.volume,
            "volume_interval": [lo * self.box_volume, hi * self.box_volume],
            "fraction": self.fraction,
            "fraction_interval": [lo, hi],
            "interval_method": f"Clopper-Pearson, {100 * self.settings.confidence:g} %"
                               + ("" if self.settings.sequence == "random" else
                                  " (derived for independent samples, not for quasi-random points)"),
            "domain": [list(side) for side in self.settings.domain],
            "domain_volume": self.box_volume,
            "sequence": self.settings.sequence,
            "certificates": {c.name: self.certified(c) for c in self.certificates},
            "counts": self.counts,
            "n_simulated": n,
            "steps_per_trajectory": step_summary(self.steps),
            "certified_stopping": self.stopping,
            "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def estimate_volume(simulator: BatchSimulator, slice_, settings: VolumeSettings, *,
                    progress: ProgressHook | None = None,
                    certificates: Sequence = (),
                    stopping: BatchSimulator | None = None) -> VolumeResult:
    """Simulate every sample of ``settings.domain``; ``certificates`` are measured against them.

    The ground truth stops a trajectory only in the converged set, so a certificate's count of
    samples inside it that do not converge is a check independent of it.  ``stopping``: a
    simulator whose converged test is the converged set joined by the proven certificates
    (:class:`casroa.simulate.stopping.UnionOfSets`, the converged set first); the samples are simulated again with it,
    and the steps per trajectory before and after, the times and any outcome that differs
    (there must be none) are reported."""
    t0 = time.perf_counter()
    if settings.domain is None:
        raise ModelError("the volume estimator needs a domain: one [low, high] per state")
    if len(settings.domain) != simulator.nx:
        raise ModelError(f"domain has {len(settings.domain)} sides, the model has {simulator.nx} states")
    X = volume_samples(settings)
    if progress is not None:
        progress.plan(X.shape[0], "volume")
    res = simulator.run(X, progress=advance_fn(progress))
    t1 = time.perf_counter()
    stop = None
    if stopping is not None:
        fast = stopping.run(X)
        t2 = time.perf_counter()
        stop = {"certificates": [c.name for c in stopping.stopping.parts[1:]],
                "steps_before": step_summary(res.steps), "steps_after": step_summary(fast.steps),
                # None: every sample starts inside a certified set (no step is taken at all).
                "mean_steps_ratio": float(np.mean(res.steps) / np.mean(fast.steps)) if np.mean(fast.steps) else None,
                "outcomes_that_differ": int(np.sum(fast.outcome != res.outcome)),
                "wall_time_before_s": t1 - t0, "wall_time_after_s": t2 - t1}
    return VolumeResult(settings=settings, points=X, outcomes=res.outcome, steps=res.steps,
                        certificates=tuple(certificates), slice_indices=None if slice_ is None else slice_.indices,
                        wall_time=time.perf_counter() - t0, stopping=stop)
