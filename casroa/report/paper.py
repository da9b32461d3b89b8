"""The paper's comparison table (its Table I) beside what casroa measured."""

from __future__ import annotations

import math
from typing import Mapping

from casroa.certificates.certificate import CertificateStatus
from casroa.report.notes import Notes

__all__ = ["PAPER_AREAS", "ordering_verdict", "paper_table"]

# m^2, from the paper's Table I (one random draw of 150 points, settings not given).
PAPER_AREAS = {
    "graphical, with disturbance estimation": 88426.0145,
    "graphical, without disturbance estimation": 81763.019,
    "Lyapunov analysis": 12.715,
}
LEARNED = ("compensated", "redesigned")


def _est(block: Mapping, name: str) -> Mapping | None:
    return block["estimates"].get(name) if block else None


def _graphical_cells(block: Mapping | None) -> list[str]:
    out = []
    s = _est(block, "sampling")
    out.append(f"{s['area']:,.0f} ± {s['area_std']:,.0f}" if s else "-")
    r = _est(block, "rays")
    out.append(f"{r['area']:,.0f} [{r['area_lower']:,.0f}, {r['area_upper']:,.0f}]" if r else "-")
    g = _est(block, "grid")
    out.append(f"{g['area']:,.0f} [{g['area_lower']:,.0f}, {g['area_upper']:,.0f}]" if g else "-")
    return out


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("holds" if ok else "does not hold")


def ordering_verdict(a: Mapping, b: Mapping) -> str:
    """Is estimate ``b`` above ``a``?  Equal areas are "equal"; a difference inside the seed spread
    (sampling) or overlapping bounds (rays, grid) is "not distinguishable"."""
    diff = b["area"] - a["area"]
    if abs(diff) <= 1e-9 * abs(a["area"]):  # the same region, up to the rounding of the polygon sums
        return "equal (the same area to 9 digits)"
    if "area_std" in a:
        if abs(diff) <= a["area_std"] + b.get("area_std", 0.0):
            return "not distinguishable (the difference is inside the seed spread)"
        return _verdict(diff > 0)
    if "area_lower" in a:
        if b["area_lower"] <= a["area_upper"] and a["area_lower"] <= b["area_upper"]:
            return "not distinguishable (the bounds overlap)"
        return _verdict(b["area_lower"] > a["area_upper"])
    return _verdict(diff > 0)


def paper_table(summary: Mapping) -> str:
    """Markdown: the paper's three areas beside ours, and the paper's two orderings tested."""
    blocks = summary.get("controllers") or {"nominal": {"estimates": summary["estimates"]}}
    nominal = blocks.get("nominal") or next(iter(blocks.values()))
    lines = ["## The paper's Table I beside casroa", "",
             "Ours: `sampling` is the paper's graphical method (mean ± sd of the convex-hull area over seeds, "
             "same box); `rays` and `grid` resolve the same slice finely, inside their max radius. "
             "All on the true payload plant.", "",
             "| technique | paper (m^2) | casroa controller | sampling | rays [bracket] | grid [bounds] |",
             "|---|---|---|---|---|---|"]
    lines.append(f"| graphical, without disturbance estimation | {PAPER_AREAS['graphical, without disturbance estimation']:,.3f} "
                 f"| nominal | " + " | ".join(_graphical_cells(nominal)) + " |")
    for name in LEARNED:
        if name in blocks:
            lines.append(f"| graphical, with disturbance estimation | "
                         f"{PAPER_AREAS['graphical, with disturbance estimation']:,.4f} | {name} | "
                         + " | ".join(_graphical_cells(blocks[name])) + " |")
    for name, b in blocks.items():
        if name.startswith("oracle"):
            lines.append(f"| (oracle: the true disturbance model) | - | {name} | "
                         + " | ".join(_graphical_cells(b)) + " |")
    cited = Notes()
    sos = None
    for name, b in blocks.items():
        if _est(b, "sos"):
            sos = (name, _est(b, "sos"))
            break
    if sos is not None:
        name, e = sos
        levels = "; ".join(f"lambda degree {lv['lambda_degree']}: rho {lv['rho']:.4g}"
                           f"{'' if lv['verified'] else ' (unverified)'}" for lv in e["levels"])
        lines.append(f"| Lyapunov analysis (SOS) | {PAPER_AREAS['Lyapunov analysis']:.3f} | {name} "
                     f"(model: {summary['settings'].get('sos_model', 'plant')}) | certified area "
                     f"{e['area']:.4g} m^2" + cited.cite(f"{levels}; rho* <= {e['rho_upper']:.4g}") + " | - | - |")
    for name, b in blocks.items():
        iv = _est(b, "interval")
        if iv is None:
            continue
        # No time in a note: two controllers with the same proof share one note, whatever the machine.
        cell = (f"certified area {iv['area']:.4g} m^2" + cited.cite(
                    f"level {iv['level']:.4g} of V with P from {iv['P_source']}, proven")
                if iv["status"] == CertificateStatus.PROVEN else "no level" + cited.cite(iv["message"]))
        lines.append(f"| Lyapunov analysis (interval arithmetic, the plant itself) | - | {name} | {cell} | - | - |")
    for label, key in (("the plant itself", "robust"), ("the learned model", "robust_learned"),
                       ("the nominal model", "robust_nominal")):
        for name, b in blocks.items():
            rb = _est(b, key)
            if rb is None:
                continue
            if rb["status"] == CertificateStatus.PROVEN:
                p = rb["proof"]
                rem = {}
                for sh in p["shells"]:
                    for k, v in sh["remainder"].items():
                        rem[k] = max(rem.get(k, 0.0), v)
                worst = max(rem.values(), default=0.0)
                up = rb.get("rho_upper")
                bound = f", rho* <= {up:.4g}" if isinstance(up, float) and math.isfinite(up) else ""
                cell = f"certified area {rb['area']:.4g} m^2" + cited.cite(
                    f"level {rb['level']:.4g}{bound}; proven: contraction to {p['local_level']:.3g}, then "
                    f"{len(p['shells'])} SOS shells, Taylor degree {p['order']}, largest remainder {worst:.2g} per s")
            else:
                cell = "no level" + cited.cite(rb["message"])
            lines.append(f"| Lyapunov analysis (robust SOS, {label}) | - | {name} | {cell} | - | - |")
    lines += [""] + cited.lines()
    lines += ["", "The paper's 12.715 m^2 is exactly the slice of {V <= 100} for the nominal S "
              "(pi 100 / sqrt(det S_xy) = 12.715)."]
    if any(_est(b, "interval") for b in blocks.values()):
        lines.append("The interval rows are certificates the paper lacks: proven for the payload plant itself (drag "
                     "included) under each controller, the learned designs included (their gain and trim come from the "
                     "network; the network is not in the plant's loop), with no polynomial approximation; in 6 states "
                     "they are proven by contraction only (branch and bound is off beyond 4 states), so they are small.")
    if any(_est(b, k) for b in blocks.values() for k in ("robust", "robust_learned", "robust_nominal")):
        lines.append("The robust SOS rows are proven for the closed loop named, in exact arithmetic for the SOS "
                     "identities and interval arithmetic for the Taylor-model remainder (which covers the |v| drag, "
                     "the trigonometry and the tanh network) and for the contraction near x*; the remainder is the "
                     "largest radius of the bound on any row of the loop, in that state's units per second.")
    if sos is not None:
        e = sos[1]
        if e["rho"] >= 100:
            lines.append(f"Our certified rho is {e['rho']:.4g}: at least 100, so the paper's {{V <= 100}} is "
                         f"certified, and our certified set is {e['rho'] / 100:.2f}x its level; no certificate "
                         f"for this V can pass rho* <= {e['rho_upper']:.4g}.")
        else:
            lines.append(f"Our certified rho is {e['rho']:.4g}: below 100, so our SOS program does not certify "
                         f"the paper's {{V <= 100}}; no certificate for this V can pass rho* <= "
                         f"{e['rho_upper']:.4g}.")
    # The orderings the paper claims.
    lines += ["", "The paper's claims, tested:", ""]
    nom_s = _est(nominal, "sampling")
    if sos is not None and nom_s:
        lines.append(f"- Lyapunov far below graphical: {_verdict(sos[1]['area'] < 0.01 * nom_s['area'])} "
                     f"({sos[1]['area']:.4g} vs {nom_s['area']:,.0f} m^2).")
    for name in LEARNED:
        if name not in blocks:
            continue
        for est in ("sampling", "rays", "grid"):
            a, b = _est(nominal, est), _est(blocks[name], est)
            if not (a and b):
                continue
            diff = b["area"] - a["area"]
            change = "" if abs(diff) <= 1e-9 * abs(a["area"]) else f", {100 * diff / a['area']:+.1f} %"
            lines.append(f"- learned ({name}) above nominal, by {est}: {ordering_verdict(a, b)} "
                         f"({b['area']:,.0f} vs {a['area']:,.0f} m^2{change}).")
    return "\n".join(lines) + "\n"
