"""The benchmark table: per system, the simulated ROA, our certificates and the peers' published
numbers beside ours, with who is ahead (``casroa bench`` writes it)."""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from casroa.certificates.certificate import CertificateStatus
from casroa.problems.spec import BenchmarkSpec
from casroa.report.notes import Notes

__all__ = ["bench_rows", "bench_table", "compare"]

# Two levels or fractions closer than this (relative) are a tie: the peers publish 3 to 4 digits.
TIE = 1e-3
# What the table says of a peer's number above the system's true limit (``above_limit``).
ABOVE_LIMIT = "peer's number is above the true limit: not a certificate"


def compare(ours: float | None, theirs: float, *, larger_is_better: bool = True) -> str:
    """``"casroa"``, ``"peer"``, ``"level"`` (within :data:`TIE`) or ``"no number of ours"``."""
    if ours is None or not math.isfinite(ours):
        return "no number of ours"
    if abs(ours - theirs) <= TIE * max(abs(theirs), 1e-300):
        return "level"
    ahead = ours > theirs if larger_is_better else ours < theirs
    return "casroa" if ahead else "peer"


def _proven(summary: Mapping) -> dict:
    """Our certificates as measured by the volume estimator, proven ones only; validated cells only
    while no set they entered is contradicted by the samples (their proof rests on those sets)."""
    vol = summary["estimates"].get("volume") or {}
    measured = vol.get("certificates", {})
    out = {n: c for n, c in measured.items() if c["proven"]}
    cells = summary["estimates"].get("validated")
    if cells and "validated" in out and any(k and measured.get(t, {}).get("samples_inside_not_converged")
                                            for t, k in cells.get("entered", {}).items()):
        del out["validated"]
    return out


def _best_level(summary: Mapping) -> tuple[float | None, str, bool]:
    """The largest proven level of the certificates' quadratic V (the interval proof's, or the SOS
    level where it is proven exactly for the plant itself), how, and whether the search stopped at
    its cap (the level is then a lower bound of what holds)."""
    e = summary["estimates"]
    found = []
    if e.get("interval", {}).get("status") == CertificateStatus.PROVEN:
        found.append((e["interval"]["level"], "interval; its search stopped at max_level"
                      if e["interval"].get("reached_max_level") else "interval",
                      bool(e["interval"].get("reached_max_level"))))
    rob = e.get("robust", {})
    if rob.get("status") == CertificateStatus.PROVEN and rob.get("certifies", "plant") == "plant":
        found.append((rob["level"], "robust SOS; its search stopped at max_level" if rob.get("reached_max_level")
                      else "robust SOS", bool(rob.get("reached_max_level"))))
    sos = e.get("sos")
    if sos and sos.get("proven") and sos.get("certifies", "plant") == "plant":
        found.append((sos["rho"], "sos, exact", False))
    return max(found) if found else (None, "", False)


def _verification_time(e: Mapping, best: str | None) -> float | None:
    """The time to find and prove our best certificate: the polynomial V's search and proof; validated
    cells' integration with what the sets they enter took (the run's other proofs, as it ran them)."""
    if best == "lyapunov":
        return e["lyapunov"]["wall_time_s"]
    if best == "validated":
        return sum(e[k]["wall_time_s"] for k in ("sos", "interval", "robust", "lyapunov", "validated") if k in e)
    return e.get("interval", {}).get("wall_time_s")


def bench_rows(entries: Sequence[tuple[BenchmarkSpec | None, Mapping]]) -> list[dict]:
    """One record per system: our numbers, and each peer number beside the matching one of ours."""
    rows = []
    for bench, s in entries:
        e = s["estimates"]
        vol = e.get("volume")
        certs = _proven(s)
        best = max(certs.items(), key=lambda kv: kv[1]["certified_fraction"], default=(None, None))
        best_box = max(certs.items(), key=lambda kv: kv[1]["fraction_of_domain"], default=(None, None))
        level, level_by, capped = _best_level(s)
        times = {"other": None}  # building (x*, LQR, converged set), the figure, the files
        run = s["machine"].get("run_wall_time_s")
        spent = sum(v["wall_time_s"] for v in e.values())
        if run is not None:
            times["other"] = max(run - spent, 0.0)
        times.update({name: v["wall_time_s"] for name, v in e.items()})
        ours = {
            "quadratic_level": level,
            "certified_fraction": None if best[1] is None else best[1]["certified_fraction"],
            "certified_box_fraction": None if best_box[1] is None else best_box[1]["fraction_of_domain"],
            "ground_truth": None if vol is None else vol["wall_time_s"],
            # The verification beside theirs is that of our best certificate's V: the polynomial V's search and
            # proof where it is the best, else the interval proof of the quadratic V (the row says which).
            "verification": _verification_time(e, best[0]),
            "verification_V": {"lyapunov": "polynomial V, search and proof",
                               "validated": "validated cells, with the sets they enter"}.get(best[0], "quadratic V"),
            "training": None,  # casroa trains no V
        }
        peers = []
        for p in (bench.peers if bench else ()):
            mine = ours.get(p.step if p.quantity == "time_s" else p.quantity)
            peers.append({"tool": p.tool, "quantity": p.quantity, "V": p.V, "step": p.step, "what": p.what,
                          "ours_V": ours["verification_V"],
                          "value": p.value, "source": p.source, "ours": mine,
                          "above_limit": p.above_limit,
                          # A level above the true limit is no certificate: nothing to be ahead of.
                          "ahead": (ABOVE_LIMIT if p.above_limit else
                                    compare(mine, p.value, larger_is_better=p.quantity != "time_s"))})
        rows.append({
            "system": bench.system if bench else s["problem"]["name"],
            "problem": s["problem"]["name"],
            "states": len(s["equilibrium"]["state_names"]),
            "status": s["status"],
            "volume": vol and {k: vol[k] for k in ("fraction", "fraction_interval", "n_simulated", "counts",
                                                   "wall_time_s", "domain", "sequence")},
            "quadratic_level": level, "quadratic_level_by": level_by, "quadratic_level_capped": capped,
            "sos": e.get("sos") and {k: e["sos"].get(k) for k in ("status", "rho", "rho_upper", "verified", "proven",
                                                                   "truncated", "certifies", "approximation",
                                                                   "not_covered")},
            "certificates": vol and {n: {k: c[k] for k in ("level", "proven", "certified_fraction", "fraction_of_domain",
                                                            "samples_inside",
                                                            "certified_fraction_interval",
                                                            "samples_inside_not_converged", "method")}
                                     for n, c in vol["certificates"].items()},
            "best_certified": best[0],
            "times_s": times,
            "run_wall_time_s": run,
            "peers": peers,
        })
    return rows


def _pct(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{100 * v:.2f} %"


def _num(v, fmt=".5g") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def bench_table(rows: Sequence[Mapping], *, total_s: float | None = None, machine: str = "",
                folder: str = "problems/benchmarks", status: str = "complete") -> str:
    lines = ["# casroa on the field's ROA benchmarks", "",
             f"Written by `casroa bench` from the problems in `{folder}/` ({status}). The simulated ROA is the "
             "converged fraction of uniform samples of each problem's domain (95 % Clopper-Pearson interval); a "
             "certified fraction is the share of the converged samples inside a certified set, counted only for "
             "certificates proven for the model itself (no Taylor truncation, nothing left uncovered). Every "
             "certificate is also checked "
             "against the samples: a sample inside it that does not converge is counted (must be 0).", ""]
    if machine:
        lines += [f"Machine: {machine}." + (f" Whole suite: {total_s:.0f} s." if total_s is not None else ""), ""]
    LEVEL_NOTE = "largest proven level of the problem's quadratic V, and the certificate that proves it"
    sizes = {r["volume"]["n_simulated"] for r in rows if r["volume"] is not None}
    one_size = len(sizes) == 1  # then the note says how many, not every row
    of_n = f"{next(iter(sizes)):,} samples" if one_size else "the samples (each row says how many)"
    cited = Notes()
    lines += [f"| system | states | simulated ROA{cited.cite(f'converged fraction of {of_n} of the domain, with its 95 % interval')}"
              f" | quadratic V level{cited.cite(LEVEL_NOTE)}"
              f" | SOS rho (rho*){cited.cite('the SOS estimator: its rho, the bound rho* no certificate of this V can pass, and how the level is proven')}"
              f" | certified fraction{cited.cite('share of the converged samples inside each certificate: converged set / SOS / interval / robust SOS / polynomial V / validated cells (one marked not proven counts in nothing above)')}"
              f" | contradicted{cited.cite('samples inside a certificate that did not converge (must be 0), of the samples inside one')}"
              f" | time (s){cited.cite('other (build, figure) / SOS / interval / robust SOS / polynomial V / validated cells / volume')} |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        v = r["volume"]
        frac = "-" if v is None else (f"{_pct(v['fraction'])} [{_pct(v['fraction_interval'][0])}, "
                                      f"{_pct(v['fraction_interval'][1])}]"
                                      + ("" if one_size else f" of {v['n_simulated']:,}"))
        certs = r["certificates"] or {}

        def cf(name):
            c = certs.get(name)
            if c is None:
                return "-"
            return _pct(c["certified_fraction"]) + ("" if c["proven"] else " (not proven)")

        bad = sum(c["samples_inside_not_converged"] for c in certs.values())
        # The converged set's count is 0 by construction (a sample starting in it is converged at once).
        inside = max((c["samples_inside"] for n, c in certs.items() if n != "converged_set"), default=0)
        checked = (f"**{bad}: a certificate is contradicted**" if bad else
                   f"0 of {inside:,}" if inside else "none inside: not checked")
        sos = r["sos"]
        if sos is None:
            sos_cell = "-"
        elif sos["status"] in (CertificateStatus.PROVEN, CertificateStatus.VERIFIED, CertificateStatus.UNVERIFIED):
            how = ("exact" if sos.get("proven") else "Taylor model" if sos.get("truncated") else
                   "exact but for the dropped f(x*)" if sos.get("verified") and sos.get("not_covered") else
                   "verified" if sos.get("verified") else "unverified")
            sos_cell = f"{_num(sos['rho'])} ({_num(sos['rho_upper'])}), {how}"
        else:
            sos_cell = sos["status"]
        t = r["times_s"]
        times = " / ".join(_num(t.get(k), ".2g") for k in ("other", "sos", "interval", "robust", "lyapunov",
                                                                 "validated", "volume"))
        level = "-" if r["quadratic_level"] is None else f"{r['quadratic_level']:.5g} ({r['quadratic_level_by']})"
        if r["quadratic_level_capped"]:
            level = ">= " + level
        lines.append(f"| {r['system']} | {r['states']} | {frac} | {level} | {sos_cell} | "
                     f"{cf('converged_set')} / {cf('sos')} / {cf('interval')} / {cf('robust')} / {cf('lyapunov')} / "
                     f"{cf('validated')} | "
                     f"{checked} | {times} |")
    lines += [""] + cited.lines()
    if any(r["peers"] for r in rows):
        lines += ["", "## Beside the peers' published numbers", "",
                  "Ours: the quadratic level is the largest proven level of the same V; the certified fraction is our "
                  "best proven certificate's (against the peers' V named in the row); times are this "
                  "machine's wall times (ground truth: the volume estimator; verification: finding and proving our best "
                  "certificate's V, named in the cell, beside their verification of the V named), the peers' are "
                  "their publications', on their machines.", "",
                  "| system | quantity | peer | peer's number | casroa | ahead |", "|---|---|---|---|---|---|"]
    for r in rows:
        for p in r["peers"]:
            if p["quantity"] == "time_s":
                what, theirs, ours = f"time: {p['what']}", f"{p['value']:g} s", _num(p["ours"], ".3g")
                ours = ours if ours == "-" else f"{ours} s" + (f" ({p.get('ours_V', 'quadratic V')})" if p["step"] == "verification"
                                                      else "")
            elif p["quantity"] == "quadratic_level":
                what, theirs, ours = "quadratic V level", f"{p['value']:g}", _num(p["ours"], ".5g")
            elif p["quantity"] == "certified_box_fraction":
                what, theirs, ours = f"certified share of the box ({p['V']} V)", _pct(p["value"]), _pct(p["ours"])
            else:
                what, theirs, ours = f"certified fraction ({p['V']} V)", _pct(p["value"]), _pct(p["ours"])
            ahead = "**casroa**" if p["ahead"] == "casroa" else p["ahead"]
            lines.append(f"| {r['system']} | {what} | {p['tool']} | {theirs} | {ours} | {ahead} |")
    sources = sorted({p["source"] for r in rows for p in r["peers"] if p["source"]})
    if sources:
        lines += ["", "Sources: " + "; ".join(sources) + "."]
    return "\n".join(lines) + "\n"
