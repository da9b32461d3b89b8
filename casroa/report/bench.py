"""The benchmark table: per system, the simulated ROA, our certificates and the peers' published
numbers beside ours, with who is ahead (``casroa bench`` writes it)."""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from casroa.problems.spec import BenchmarkSpec

__all__ = ["bench_rows", "bench_table", "compare"]

# Two levels or fractions closer than this (relative) are a tie: the peers publish 3 to 4 digits.
TIE = 1e-3


def compare(ours: float | None, theirs: float, *, larger_is_better: bool = True) -> str:
    if ours is None or not math.isfinite(ours):
        return "no number of ours"
    if abs(ours - theirs) <= TIE * max(abs(theirs), 1e-300):
        return "level"
    ahead = ours > theirs if larger_is_better else ours < theirs
    return "**casroa**" if ahead else "peer"


def _proven(summary: Mapping) -> dict:
    """Our certificates as measured by the volume estimator, proven ones only."""
    vol = summary["estimates"].get("volume") or {}
    return {n: c for n, c in vol.get("certificates", {}).items() if c["proven"]}


def _best_level(summary: Mapping) -> tuple[float | None, str]:
    """The largest proven level of the certificates' quadratic V (interval, or SOS on a polynomial model)."""
    e = summary["estimates"]
    found = []
    if e.get("interval", {}).get("status") == "proven":
        capped = e["interval"].get("reached_max_level")
        found.append((e["interval"]["level"], "interval, its max_level: more holds" if capped else "interval"))
    sos = e.get("sos")
    if sos and sos.get("verified") and str(sos.get("approximation", "")).startswith("none"):
        found.append((sos["rho"], "sos"))
    return max(found) if found else (None, "")


def bench_rows(entries: Sequence[tuple[BenchmarkSpec | None, Mapping]]) -> list[dict]:
    """One record per system: our numbers, and each peer number beside the matching one of ours."""
    rows = []
    for bench, s in entries:
        e = s["estimates"]
        vol = e.get("volume")
        certs = _proven(s)
        best = max(certs.items(), key=lambda kv: kv[1]["certified_fraction"], default=(None, None))
        level, level_by = _best_level(s)
        times = {"build (x*, LQR, converged set)": None}
        run = s["machine"].get("run_wall_time_s")
        spent = sum(v["wall_time_s"] for v in e.values())
        if run is not None:
            times["build (x*, LQR, converged set)"] = max(run - spent, 0.0)
        times.update({name: v["wall_time_s"] for name, v in e.items()})
        ours = {
            "quadratic_level": level,
            "certified_fraction": None if best[1] is None else best[1]["certified_fraction"],
            "ground truth (90,000 samples)": None if vol is None else vol["wall_time_s"],
            "verification (dReal)": e.get("interval", {}).get("wall_time_s"),
        }
        peers = []
        for p in (bench.peers if bench else ()):
            key = p.quantity if p.quantity != "time_s" else p.what
            mine = ours.get(key)
            peers.append({"tool": p.tool, "quantity": p.quantity, "V": p.V, "what": p.what, "value": p.value,
                          "source": p.source, "ours": mine,
                          "ahead": compare(mine, p.value, larger_is_better=p.quantity != "time_s")})
        rows.append({
            "system": bench.system if bench else s["problem"]["name"],
            "problem": s["problem"]["name"],
            "states": len(s["equilibrium"]["state_names"]),
            "status": s["status"],
            "volume": vol and {k: vol[k] for k in ("fraction", "fraction_interval", "n_simulated", "counts",
                                                   "wall_time_s", "domain", "sequence")},
            "quadratic_level": level, "quadratic_level_by": level_by,
            "sos": e.get("sos") and {k: e["sos"].get(k) for k in ("status", "rho", "rho_upper", "verified",
                                                                   "approximation")},
            "certificates": vol and {n: {k: c[k] for k in ("level", "proven", "certified_fraction",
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


def bench_table(rows: Sequence[Mapping], *, total_s: float | None = None, machine: str = "") -> str:
    lines = ["# casroa on the field's ROA benchmarks", "",
             "Written by `casroa bench` from the problems in `problems/benchmarks/`. The simulated ROA is the "
             "converged fraction of uniform samples of each problem's domain (95 % Clopper-Pearson interval); a "
             "certified fraction is the share of the converged samples inside a certified set, counted only for "
             "certificates proven for the model itself (no Taylor truncation). Every certificate is also checked "
             "against the samples: a sample inside it that does not converge is counted (must be 0).", ""]
    if machine:
        lines += [f"Machine: {machine}." + (f" Whole suite: {total_s:.0f} s." if total_s is not None else ""), ""]
    lines += ["| system | states | simulated ROA: converged fraction of the domain | quadratic V level (proven) | "
              "SOS rho (rho*) | certified fraction: converged set / SOS / interval | contradicted | times (s): "
              "build / SOS / interval / volume |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        v = r["volume"]
        frac = "-" if v is None else (f"{_pct(v['fraction'])} [{_pct(v['fraction_interval'][0])}, "
                                      f"{_pct(v['fraction_interval'][1])}] of {v['n_simulated']:,}")
        certs = r["certificates"] or {}

        def cf(name):
            c = certs.get(name)
            if c is None:
                return "-"
            return _pct(c["certified_fraction"]) + ("" if c["proven"] else " (approx.)")

        bad = sum(c["samples_inside_not_converged"] for c in certs.values())
        sos = r["sos"]
        sos_cell = "-" if sos is None else (
            f"{_num(sos['rho'])} ({_num(sos['rho_upper'])})" + ("" if str(sos["approximation"]).startswith("none")
                                                                else ", Taylor")
            if sos["status"] in ("verified", "ok", "unverified") else sos["status"])
        t = r["times_s"]
        times = " / ".join(_num(t.get(k), ".2g") for k in ("build (x*, LQR, converged set)", "sos", "interval",
                                                            "volume"))
        level = "-" if r["quadratic_level"] is None else f"{r['quadratic_level']:.5g} ({r['quadratic_level_by']})"
        lines.append(f"| {r['system']} | {r['states']} | {frac} | {level} | {sos_cell} | "
                     f"{cf('converged_set')} / {cf('sos')} / {cf('interval')} | {bad if bad else 0} | {times} |")
    lines += ["", "## Beside the peers' published numbers", "",
              "Ours: the quadratic level is the largest proven level of the same V; the certified fraction is our "
              "best proven certificate's (a quadratic V, against the peers' V named in the row); times are this "
              "machine's wall times (ground truth: the volume estimator; verification: the interval proof), the "
              "peers' are their publications', on their machines.", "",
              "| system | quantity | peer | peer's number | casroa | ahead |", "|---|---|---|---|---|---|"]
    for r in rows:
        for p in r["peers"]:
            if p["quantity"] == "time_s":
                what, theirs, ours = f"time: {p['what']}", f"{p['value']:g} s", _num(p["ours"], ".3g")
                ours = ours if ours == "-" else f"{ours} s"
            elif p["quantity"] == "quadratic_level":
                what, theirs, ours = "quadratic V level", f"{p['value']:g}", _num(p["ours"], ".5g")
            else:
                what, theirs, ours = f"certified fraction ({p['V']} V)", _pct(p["value"]), _pct(p["ours"])
            lines.append(f"| {r['system']} | {what} | {p['tool']} | {theirs} | {ours} | {p['ahead']} |")
    sources = sorted({p["source"] for r in rows for p in r["peers"] if p["source"]})
    if sources:
        lines += ["", "Sources: " + "; ".join(sources) + "."]
    return "\n".join(lines) + "\n"
