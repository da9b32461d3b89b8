"""The table comparing controller designs on the same plant: where each design's gains and trim
came from, its x*, each estimator's area cell (from the registry), its converged set and gains."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from casroa.estimators import estimator_of
from casroa.estimators.sos import sos_cell
from casroa.report.scale import area_heading, table_scale

__all__ = ["comparison_table", "learned_jacobian_error"]


def _area_cell(name: str, e: Mapping | None, sc: float | None = None) -> str:
    return "-" if e is None else estimator_of(name, e).area_cell(e, sc)


def learned_jacobian_error(blocks: Mapping, states, inputs) -> str:
    """How far the learned model's linearisation at hover (eq. 16: the re-designed LQR's A, B) is from
    the plant's (the oracle's), largest entry; "" without both designs."""
    a, b = blocks.get("redesigned"), blocks.get("oracle_redesigned")
    if not (a and b and a.get("lqr") and b.get("lqr")):
        return ""
    dA = np.abs(np.array(a["lqr"]["A"]) - np.array(b["lqr"]["A"]))
    dB = np.abs(np.array(a["lqr"]["B"]) - np.array(b["lqr"]["B"]))
    i, j = np.unravel_index(np.argmax(dA), dA.shape)
    k, m = np.unravel_index(np.argmax(dB), dB.shape)
    return (f"Learned model's linearisation at hover against the plant's (eq. 16, the re-designed LQR's model, "
            f"each at its own trim): largest error in A {dA[i, j]:.3g}, d{states[i]}'/d{states[j]} (the plant's "
            f"{b['lqr']['A'][i][j]:.3g}); in B {dB[k, m]:.3g}, d{states[k]}'/d{inputs[m]} (the plant's "
            f"{b['lqr']['B'][k][m]:.3g}).")


def _moved_notes(blocks: Mapping) -> list[str]:
    """A line per controller whose certificates are an earlier one's proofs, moved (its loop is an
    exact translate of that one's: casroa.certificates.translate)."""
    lines = []
    for name, b in blocks.items():
        moved = {n: e for n, e in b["estimates"].items() if e.get("moved_from")}
        if not moved:
            continue
        m = next(iter(moved.values()))["moved_from"]
        shift = ", ".join(f"{n} {d:+.4g}" for n, d in zip(m["state_order"], m["shift"]) if d) or "0"
        lost = max((1 - e["level"] / e["moved_from"]["level_before"] for e in moved.values()
                    if e["moved_from"]["level_before"] > 0), default=0.0)
        lines.append(f"- {name}: its closed loop is the {m['variant']} loop moved by {shift}, exactly (the plant "
                     f"does not depend on {', '.join(m['invariant_states'])}; the trims differ by K times the shift): "
                     f"its {', '.join(moved)} certificates are that loop's proofs, moved, not proven again (levels "
                     f"lowered by {lost:.2g} of theirs, for the rounding of x*).")
    return lines


def comparison_table(summary: Mapping) -> str:
    """One row per controller design: where its gains and trim came from, x*, the areas, and K."""
    names = summary["equilibrium"]["state_names"]
    blocks = summary["controllers"]
    est_names = []
    for b in blocks.values():
        est_names += [n for n, e in b["estimates"].items() if n not in est_names and estimator_of(n, e).in_comparison]
    head = "| controller | gains from | trim from | x* offset | " + " | ".join(
        estimator_of(n).comparison_heading or f"{n} area{area_heading(summary)}" for n in est_names) + \
        f" | undecided ({'/'.join(est_names)}) |"
    lines = ["## Controllers compared on the same plant", "", head, "|" + "---|" * (5 + len(est_names))]
    sc = table_scale(e for b in blocks.values() for e in b["estimates"].values())
    for name, b in blocks.items():
        r = b["recipe"] or {"gains": "-", "trim": "-"}
        if b["failure"]:
            lines.append(f"| {name} | {r['gains']} | {r['trim']} | no stable x* near x_des | "
                         + " | ".join("0 (no ROA)" for _ in est_names) + " | - |")
            continue
        off = ", ".join(f"{n} {o:+.3g}" for n, o in zip(names, b["equilibrium"]["offset"]) if abs(o) > 1e-6) or "0"
        und = "/".join(str(b["estimates"][n]["counts"]["undecided"]) if n in b["estimates"] else "-"
                       for n in est_names) or "-"
        cells = " | ".join(_area_cell(n, b["estimates"].get(n), sc) for n in est_names)
        lines.append(f"| {name} | {r['gains']} | {r['trim']} | {off} | {cells} | {und} |")
    for name, b in blocks.items():
        lines += [f"- **Warning** ({name}): {w}." for w in b.get("warnings", [])]
    lines += _moved_notes(blocks)
    sos = [(name, b["estimates"]["sos"]) for name, b in blocks.items() if "sos" in b["estimates"]]
    if sos:
        model = summary["settings"].get("sos_model", "plant")
        lines += ["", f"## SOS certificate (model: {model}"
                  + (", the controller closed around the model without the disturbance" if model == "nominal"
                     else ", the plant itself") + ")", ""]
        lines += [f"- {name}: {_area_cell('sos', e)}; {sos_cell(e)}" for name, e in sos]
    lines += ["", "Converged sets (level proven, never sampled):", ""]
    lines += [f"- {name}: level {b['converged_set']['level']:.4g} by {b['converged_set']['proof_method']} in "
              f"{b['converged_set']['proof_time_s']:.1f} s" for name, b in blocks.items() if b["converged_set"]]
    inputs = summary["settings"].get("input_names") or [f"u{i + 1}" for i in range(len(next(
        (b["lqr"]["K"] for b in blocks.values() if b["lqr"]), [[]])))]
    lines += ["", f"Gains K (rows {', '.join(inputs)}; columns " + ", ".join(names) + ") and hover input u_eq:", ""]
    for name, b in blocks.items():
        if b["lqr"] is None:
            continue
        K = b["lqr"]["K"]
        rows = "; ".join("[" + ", ".join(f"{k:+.4f}" for k in row) + "]" for row in K)
        lines.append(f"- {name}: K = [{rows}], u_eq = [" + ", ".join(f"{u:.5f}" for u in b["lqr"]["u_eq"]) + "]")
    jac = learned_jacobian_error(blocks, names, inputs)
    if jac:
        lines += ["", jac]
    if "learning" in summary:
        L = summary["learning"]
        t = L["training"]
        lines += ["", "Learned disturbance: "
                  f"{L['dataset']['n_samples']} samples from {L['dataset']['n_trajectories']} stable trajectories; "
                  f"validation MSE {', '.join(f'{v:.3g}' for v in t['val_mse'])} (m/s^2)^2 against label variance "
                  f"{', '.join(f'{v:.3g}' for v in t['label_variance'])} (ratio "
                  f"{', '.join(f'{v:.2g}' for v in t['val_mse_over_variance'])}); normalised validation loss "
                  f"{t['final_val_loss_normalised']:.3g}; trained in {t['wall_time_s']:.1f} s"
                  + (" (reused from cache)" if L["reused_from_cache"] else "") + "."]
    return "\n".join(lines) + "\n"
