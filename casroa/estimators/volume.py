"""The ``volume`` estimator: uniform samples of a full-state box, each simulated to its outcome, and
every certificate of the run measured against them (:mod:`casroa.roa.volume`)."""

from __future__ import annotations

from casroa.errors import ProblemFileError
from casroa.estimators.base import Estimator
from casroa.formatting import percent
from casroa.roa.volume import VolumeSettings, estimate_volume

__all__ = ["ESTIMATOR"]


def _run(ctx):
    """``ctx.certificates`` are measured (the converged set first); the proven ones among the others
    join the converged set as the converged test of a second pass over the same samples."""
    measured = ctx.certificates
    proven = [c for c in measured[1:] if c.proven and c.V.has_expression]  # a union of cells cannot stop a kernel
    stopping = ctx.stopping_simulator((measured[0], *proven)) if proven else None
    return estimate_volume(ctx.simulator, ctx.variant.slice, ctx.settings, progress=ctx.progress,
                           certificates=measured, stopping=stopping)


def _validate(ctx) -> None:
    if "volume" in ctx.run and ctx.settings["volume"].domain is None:
        raise ProblemFileError(ctx.path, "estimators.volume.domain", "one [low, high] per state (the box sampled)",
                               detail="the key is missing")


def _cell(e, sc) -> str:
    lo, hi = e["fraction_interval"]
    vlo, vhi = e["volume_interval"]
    return (f"{percent(e['fraction'])} of the domain [{percent(lo)}, {percent(hi)}]; volume {e['volume']:.5g} "
            f"[{vlo:.5g}, {vhi:.5g}] of {e['domain_volume']:.5g}")


def _area_cell(e, sc) -> str:  # a fraction of its domain, not an area
    lo, hi = e["fraction_interval"]
    return f"{percent(e['fraction'])} [{percent(lo)}, {percent(hi)}]"


def certified_fractions_note(e) -> str:
    """Each certificate against the volume estimator's samples: the peers' "volume ratio of the
    verified ROA", and the samples that contradict it (must be none)."""
    seq = {"random": "pseudo-random (PCG64)", "sobol": "scrambled Sobol'", "halton": "scrambled Halton"}[e["sequence"]]
    rows = [f"- volume: {e['n_simulated']} {seq} samples of the domain "
            + " x ".join(f"[{a:g}, {b:g}]" for a, b in e["domain"]) + f"; intervals {e['interval_method']}.", "",
            "  | certificate | level | proven | certified fraction of the converged samples | samples inside | "
            "inside, not converged |", "  |---|---|---|---|---|---|"]
    for name, c in e["certificates"].items():
        lo, hi = c["certified_fraction_interval"]
        bad = c["samples_inside_not_converged"]
        rows.append(f"  | {name} | {c['level']:.6g} | {'yes' if c['proven'] else 'no: ' + c.get('caveat', '')} | "
                    f"{percent(c['certified_fraction'])} [{percent(lo)}, {percent(hi)}] | {c['samples_inside']} | "
                    + (f"**{bad}: the certificate is contradicted**" if bad else "0") + " |")
    return "\n".join(rows)


def _notes(e, summary) -> list[str]:
    notes = [certified_fractions_note(e)]
    st = e.get("certified_stopping")
    if st:
        notes.append(f"- volume, simulated again with the proven certificates ({', '.join(st['certificates'])}) "
                     f"joining the converged set as the converged test: mean integrator steps per trajectory "
                     f"{st['steps_before']['mean']:.1f} -> {st['steps_after']['mean']:.1f} "
                     + (f"({st['mean_steps_ratio']:.2f}x fewer)" if st["mean_steps_ratio"] else
                        "(every sample starts inside a certified set)")
                     + f", wall time {st['wall_time_before_s']:.2f} s -> "
                     f"{st['wall_time_after_s']:.2f} s; outcomes that differ: {st['outcomes_that_differ']} "
                     "(must be 0: the ground truth and the certificates' check use the converged set alone).")
    return notes


ESTIMATOR = Estimator(name="volume", settings=VolumeSettings, run=_run, proves=False, cell=_cell,
                      area_cell=_area_cell, notes=_notes, validate=_validate,
                      by_default=lambda settings: settings.domain is not None,
                      comparison_heading="volume: converged fraction of the domain")
