"""``summary.json`` and ``table.md`` for a problem run."""

from __future__ import annotations

import json
import os
import platform
from typing import TYPE_CHECKING, Mapping

import numpy as np

from casroa._version import __version__

if TYPE_CHECKING:  # the report reads a Problem; importing it here would be circular
    from casroa.problems.build import Problem

__all__ = ["comparison_table", "consistency_warnings", "jsonable", "problem_summary", "markdown_table", "to_json"]


def jsonable(obj):
    """Numpy arrays, scalars and complex numbers as plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, complex) or isinstance(obj, np.complexfloating):
        return {"re": float(obj.real), "im": float(obj.imag)}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def to_json(summary: Mapping) -> str:
    return json.dumps(jsonable(summary), indent=2) + "\n"


UNDECIDED_WARNING = 0.1  # the fraction of undecided uniform samples that a summary warns about


def consistency_warnings(estimates: Mapping[str, Mapping]) -> list[str]:
    """What the estimates of one closed loop say against each other: rays and grid bound the same
    area only where the slice ROA is star-shaped from x* (at their resolutions)."""
    out = []
    r, g = estimates.get("rays"), estimates.get("grid")
    if r is not None and g is not None and (r["area_upper"] < g["area_lower"] or g["area_upper"] < r["area_lower"]):
        out.append(f"rays [{_fmt(r['area_lower'])}, {_fmt(r['area_upper'])}] and grid [{_fmt(g['area_lower'])}, "
                   f"{_fmt(g['area_upper'])}] disagree beyond their bounds: the slice ROA is not star-shaped from "
                   "x* (rays measure the part reachable along rays up to the first crossing), or it has features "
                   "finer than the rays' spacing or the grid's finest cell")
    for name, c in (estimates.get("volume") or {}).get("certificates", {}).items():
        if c["samples_inside_not_converged"]:
            out.append(f"{c['samples_inside_not_converged']} volume samples inside the '{name}' certificate "
                       f"(V <= {c['level']:.6g}) did not converge, e.g. {c['first_contradictions'][0]}: "
                       + ("the certificate is unsound, or the simulation is wrong there" if c["proven"] else
                          "it certifies an approximation of the model, not the model"))
    for name in ("sampling", "volume"):  # uniform draws: rays and grid crowd their points at the boundary,
        counts = (estimates.get(name) or {}).get("counts") or {}  # where undecided ones are the rule
        total, undecided = sum(counts.values()), counts.get("undecided", 0)
        if total and undecided > UNDECIDED_WARNING * total:
            out.append(f"{name}: {undecided} of {total} simulated points ({100 * undecided / total:.0f} %) were still "
                       "undecided when the horizon ran out and count as not converged: either they never converge "
                       "(a bounded motion that does not reach x*) or the horizon is too short for them (a run "
                       "with a longer simulation.horizon tells which)")
    failed = {n: e["counts"].get("failed", 0) for n, e in estimates.items() if e.get("counts", {}).get("failed")}
    if failed:
        out.append("the integrator failed on " + ", ".join(f"{v} {n} points" for n, v in failed.items())
                   + " (outcome 'failed', not counted as diverged; see the log for SUNDIALS' flags)")
    return out


def _variant_block(variant, estimates: Mapping[str, dict]) -> dict:
    eq = variant.equilibrium
    return {
        "recipe": None if variant.recipe is None else {"gains": variant.recipe.gains, "trim": variant.recipe.trim},
        "controller": None if variant.closed_loop is None else variant.closed_loop.controller.describe(),
        "failure": variant.failure,
        "equilibrium": None if eq is None else {"x_star": eq.x_star, "x_des": eq.x_des, "offset": eq.offset,
                                                "residual": eq.residual, "poles": eq.poles, "stable": eq.stable},
        "lqr": None if variant.lqr is None else {
            "K": variant.lqr.K, "S": variant.lqr.S, "poles": variant.lqr.poles, "u_eq": variant.u_eq,
            "A": variant.lqr.A, "B": variant.lqr.B,
        },
        "converged_set": None if variant.target is None else variant.target.describe(),
        "estimates": dict(estimates),
        "warnings": consistency_warnings(estimates),
    }


def problem_summary(problem: "Problem", *, estimates: Mapping[str, Mapping[str, dict]], jobs: int,
                    status: str, backend: Mapping | None = None, run_wall_time_s: float | None = None) -> dict:
    """Everything a reader needs to interpret the areas: settings, x*, LQR, estimates.

    ``estimates`` maps variant name -> estimator name -> that estimator's summary.
    The first variant's blocks are also given at the top level.
    """
    spec = problem.spec
    main = problem.main
    blocks = {v.name: _variant_block(v, estimates.get(v.name, {})) for v in problem.variants}
    first = blocks[main.name]
    out = {
        "problem": {"name": spec.name, "description": spec.description, "file": spec.path.name, "seed": spec.seed,
                    "paper_table": spec.paper_table},
        "status": status,
        "casroa_version": __version__,
        "machine": {"python": platform.python_version(), "jobs": jobs, "cores": os.cpu_count(),
                    "run_wall_time_s": run_wall_time_s,
                    **(dict(backend) if backend else {})},
        "settings": {
            "plant": problem.plant.name,
            "plant_parameters": dict(problem.plant.parameters),
            "input_names": list(problem.plant.input_names),
            "controller": main.closed_loop.controller.describe(),
            "simulation": {"dt": spec.simulation.dt, "horizon": spec.simulation.horizon,
                           "divergence_bound": spec.simulation.divergence_bound, "method": spec.simulation.method,
                           "engine": spec.simulation.engine, "fast_math": spec.simulation.fast_math},
            "slice": {"states": list(spec.slice_states), "through": "x*",
                      "units": [problem.plant.unit(n) for n in spec.slice_states]},
            "converged_set": main.target.describe(),
            "sos_model": spec.sos.model,
            "area_units": area_unit([problem.plant.unit(n) for n in spec.slice_states]),
        },
        "equilibrium": {"state_names": list(problem.plant.state_names), **first["equilibrium"],
                        "poles": main.equilibrium.poles},
        "lqr": first["lqr"],
        "estimates": first["estimates"],
        "warnings": first["warnings"],
    }
    if len(problem.variants) > 1:
        out["controllers"] = blocks
    if problem.learning is not None:
        out["learning"] = problem.learning.summary()
    return jsonable(out)


def area_unit(units) -> str:
    """``m^2`` for two states in metres, ``m rad`` for mixed ones, ``""`` when the model gives none."""
    a, b = (list(units) + ["", ""])[:2]
    if a and a == b:
        return f"{a}^2"
    return f"{a} {b}".strip()


def _fmt(v: float, scale: float | None = None) -> str:
    """One format for every area of a table: the decimals that give the table's largest area
    (``scale``) 6 significant digits, none at or above 1e4; alone, 6 significant digits."""
    if scale is None:
        return f"{v:,.6g}" if abs(v) < 1e5 else f"{v:,.0f}"
    if not (np.isfinite(v) and np.isfinite(scale)) or scale <= 0:
        return f"{v:,.6g}"
    decimals = 0 if scale >= 1e4 else max(0, 5 - int(np.floor(np.log10(scale))))
    return f"{v:,.{decimals}f}"


def _scale(estimates) -> float | None:
    """The largest simulated area among ``estimates`` (certificates keep their own format)."""
    areas = [e["area"] for e in estimates if e.get("n_simulated") and np.isfinite(e["area"])]
    return max(areas) if areas else None


def markdown_table(summary: Mapping) -> str:
    """The estimates as a Markdown table, with x* and the settings that matter."""
    names = summary["equilibrium"]["state_names"]
    offset = summary["equilibrium"]["offset"]
    off = ", ".join(f"{n} {o:+.4g}" for n, o in zip(names, offset) if abs(o) > 1e-9) or "none"
    lines = [
        f"# {summary['problem']['name']}",
        "",
        summary["problem"]["description"],
        "",
        f"- plant: `{summary['settings']['plant']}`",
        f"- equilibrium x* offset from x_des: {off}",
        f"- slice: {' - '.join(summary['settings']['slice']['states'])} through x*; "
        f"RK4 dt = {summary['settings']['simulation']['dt']} s, horizon {summary['settings']['simulation']['horizon']} s",
        f"- status: {summary['status']}",
        _converged_set_line(summary["settings"]["converged_set"]),
        "",
        f"| estimator | area{_unit(summary)} | bounds / spread | converged | diverged | undecided | failed | simulated | "
        "wall time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    sc = _scale(summary["estimates"].values())
    for name, e in summary["estimates"].items():
        if "rho" in e:
            spread = _sos_cell(e)
        elif name == "interval":
            spread = _interval_cell(e)
        elif name.startswith("robust"):
            spread = _robust_cell(e)
        elif name == "lyapunov":
            spread = _lyapunov_cell(e)
        elif name == "volume":
            spread = _volume_cell(e)
        elif "area_lower" in e:
            spread = f"[{_fmt(e['area_lower'], sc)}, {_fmt(e['area_upper'], sc)}]"
        elif "area_std" in e:
            spread = f"± {_fmt(e['area_std'], sc)} (sd over {len(e['areas_by_seed'])} seeds; " \
                     f"min {_fmt(e['area_min'], sc)}, max {_fmt(e['area_max'], sc)})"
        else:
            spread = ""
        c = e["counts"]
        sims = (" - | - | - | - | - |" if not e["n_simulated"] else  # a certificate simulates nothing
                f" {c['converged']} | {c['diverged']} | {c['undecided']} | {c.get('failed', 0)} | {e['n_simulated']} |")
        area = "-" if not np.isfinite(e["area"]) else _fmt(e["area"], None if not e["n_simulated"] else sc)
        lines.append(f"| {name} | {area} | {spread} |{sims} "
                     f"{e['wall_time_s']:.1f} |")
    notes = [f"- **Warning**: {w}." for w in summary.get("warnings", [])]
    for name, e in summary["estimates"].items():
        if name == "rays":
            reached = e["fraction_reached_max_radius"]
            notes.append(f"- rays: {e['settings']['n_rays']} rays, tolerance {e['settings']['tolerance']}, "
                         f"max radius {e['settings']['max_radius']}; "
                         + (f"{100 * reached:.1f} % of rays reached the max radius (the area is then of the ROA "
                            "inside that disk); " if reached else "no ray reached the max radius; ")
                         + f"{e['rays_with_multiple_crossings']} rays with more than one crossing; inner segments "
                         f"checked at spacing {e['inner_segments_verified_at']:.4g} "
                         f"({e['rays_moved_by_the_check']} rays moved by the check).")
        if name == "grid":
            clip = e["settings"]["clip_radius"]
            units = summary["settings"]["slice"].get("units") or ["", ""]
            cell_unit = f" {units[0]}" if units[0] and units[0] == units[1] else ""
            notes.append(f"- grid: finest cell {e['finest_cell']:.4g}{cell_unit}, {e['n_boundary_cells']} boundary cells"
                         + (f", clipped to radius {clip}" if clip else "") + ".")
        if name == "sos":
            notes.append(sos_levels_note(e))
        if name == "volume":
            notes.append(certified_fractions_note(e))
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
        if name == "sampling":
            notes.append(f"- sampling: area is the mean over seeds of the convex hull of converged points "
                         f"({e['settings']['n_initial']} + {e['settings']['n_boundary']} per seed, box "
                         f"{e['settings']['box']}).")
    steps = {n: e["steps_per_trajectory"] for n, e in summary["estimates"].items() if "steps_per_trajectory" in e}
    if steps:
        sim = summary["settings"]["simulation"]
        notes.append(f"- integrator steps per trajectory ({sim['method']}, {sim.get('engine', 'casadi')} engine): "
                     + "; ".join(f"{n} mean {v['mean']:.0f}, max {v['max']}" for n, v in steps.items()) + ".")
    text = "\n".join(lines + [""] + notes) + "\n"
    if "controllers" in summary:
        text += "\n" + comparison_table(summary)
    if summary["problem"].get("paper_table"):
        from casroa.report.paper import paper_table

        text += "\n" + paper_table(summary)
    return text


def _unit(summary: Mapping) -> str:
    u = summary["settings"].get("area_units", "")
    return f" ({u})" if u and "product" not in u else ""


def _converged_set_line(c: Mapping) -> str:
    return (f"- converged set: (x-x*)^T P (x-x*) <= {c['level']:.6g}, P from {c['P_source']}; level proven by "
            f"{c['proof_method']} in {c['proof_time_s']:.1f} s ({c['how']})")


def _sos_cell(e: Mapping) -> str:
    if e["status"] == "too_large":
        return f"not certified: {e['message']}"
    if e["status"] in ("not_polynomial", "failed"):
        return f"not certified: {e['status']}"
    up = e["rho_upper"]
    ratio = e.get("rho_over_rho_upper")
    approx = " for a Taylor truncation of the model: an approximation, not a proof for the model" \
        if e.get("truncated") else ""
    if e.get("certifies") == "nominal model":
        approx += "; for the model without the disturbance, not the plant"
    if e.get("proven"):
        how = "proven in exact arithmetic"
    elif e["verified"]:
        exact = next((lv.get("exact") for lv in e["levels"] if lv["verified"] and lv.get("exact")), None) or {}
        how = "verified" + (f"; exact except: {exact['not_covered']}" if exact.get("not_covered") else "")
    else:
        how = "unverified"
    above = (" **rho > rho*: a point of the model with Vdot >= 0 lies inside, so this set certifies the "
             "truncation only**" if e["verified"] and np.isfinite(up) and e["rho"] > up else "")
    return (f"rho = {e['rho']:.5g} ({how}{approx}); "
            f"rho* <= {up:.5g}" + (f", rho/rho* >= {ratio:.4f}" if ratio and not above else "") + above)


def _interval_cell(e: Mapping) -> str:
    if e["status"] != "proven":
        return f"no level: {e['message']}"
    return (f"level = {e['level']:.5g} (proven), P from {e['P_source']}; sampled Vdot >= 0: "
            f"{e.get('sampled_violations', 0)} of {e.get('sampled_points', 0)}")


def _robust_cell(e: Mapping) -> str:
    if e["status"] != "proven":
        return f"no level: {e['message']}"
    p = e["proof"]
    whose = "" if e.get("certifies", "plant") == "plant" else f" for the {e['certifies']} (not the plant simulated)"
    up = e.get("rho_upper", float("nan"))
    bound = f"; rho* <= {up:.5g} (level/rho* >= {e['level'] / up:.3f})" if up and np.isfinite(up) else ""
    return (f"level = {e['level']:.5g} (proven{whose}){bound}: {p['method']}; P from {e['P_source']}; sampled "
            f"Vdot >= 0: {e.get('sampled_violations', 0)} of {e.get('sampled_points', 0)}")


def _lyapunov_cell(e: Mapping) -> str:
    sr = e.get("search") or {}
    found = (f"V of degree {sr['degree']} ({sr['path']}; {_pct(sr['covered'])} of the training samples that converge "
             f"inside its set, found in {sr['time_s']:.1f} s)") if sr else "no V"
    if e["status"] != "proven":
        return f"no level ({e['status']}): {e['message']}; {found}"
    return (f"level = {e['level']:.4g} of the candidate's 1 (proven): {found}; {e['how']}; sampled Vdot >= 0 in "
            f"the shell: {e.get('sampled_violations', 0)} of {e.get('sampled_points', 0)} drawn")


def _pct(v: float) -> str:
    return f"{100 * v:.2f} %"


def _volume_cell(e: Mapping) -> str:
    lo, hi = e["fraction_interval"]
    vlo, vhi = e["volume_interval"]
    return (f"{_pct(e['fraction'])} of the domain [{_pct(lo)}, {_pct(hi)}]; volume {e['volume']:.5g} "
            f"[{vlo:.5g}, {vhi:.5g}] of {e['domain_volume']:.5g}")


def certified_fractions_note(e: Mapping) -> str:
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
                    f"{_pct(c['certified_fraction'])} [{_pct(lo)}, {_pct(hi)}] | {c['samples_inside']} | "
                    + (f"**{bad}: the certificate is contradicted**" if bad else "0") + " |")
    return "\n".join(rows)


def sos_levels_note(e: Mapping) -> str:
    """The SOS levels tried: multiplier degree vs rho vs time."""
    if not e["levels"]:
        return f"- sos: {e['status']}: {e['message']}"
    rows = [f"- sos ({e['approximation']}; symmetry generators {e['symmetry_generators']}):", "",
            "  | lambda degree | rho (kept) | SDP optimum | verified | sampled Vdot>=0 | exact check | Gram blocks | "
            "build (s) | solve (s) | exact (s) |", "  |---|---|---|---|---|---|---|---|---|---|"]
    for lv in e["levels"]:
        ex = lv.get("exact")
        exact = ("not run (the float rule failed)" if not ex else
                 ("proven" if ex["proven"] and not ex["not_covered"] else
                  f"exact except: {ex['not_covered']}" if ex["proven"] else f"failed: {ex['reason']}"))
        rows.append(f"  | {lv['lambda_degree']} | {lv['rho']:.6g} | {lv['rho_opt']:.6g} | {lv['verified']} | "
                    f"{lv['sampled_violations']} of {lv['sampled_points']} | {exact} | {lv['blocks']} | "
                    f"{lv['build_time_s']:.2f} | {lv['solve_time_s']:.1f} | "
                    + ("-" if not ex else f"{ex['time_s']:.2f}") + " |")
    if e.get("message"):
        rows += ["", f"  {e['message']}"]
    return "\n".join(rows)


def _area_cell(e: Mapping | None, sc: float | None = None) -> str:
    if e is None:
        return "-"
    if "fraction_interval" in e:  # the volume estimator: a fraction of its domain, not an area
        lo, hi = e["fraction_interval"]
        return f"{_pct(e['fraction'])} [{_pct(lo)}, {_pct(hi)}]"
    if "rho" in e:
        return f"{_fmt(e['area'])} (rho {e['rho']:.4g})" if e["verified"] else f"0 ({e['status']})"
    if "area_std" in e:
        return f"{_fmt(e['area'], sc)} ± {_fmt(e['area_std'], sc)}"
    if "area_lower" in e:
        return f"{_fmt(e['area'], sc)} [{_fmt(e['area_lower'], sc)}, {_fmt(e['area_upper'], sc)}]"
    return _fmt(e["area"], sc)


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


def comparison_table(summary: Mapping) -> str:
    """One row per controller design: where its gains and trim came from, x*, the areas, and K."""
    names = summary["equilibrium"]["state_names"]
    blocks = summary["controllers"]
    est_names = []
    for b in blocks.values():
        est_names += [n for n in b["estimates"] if n not in est_names and n != "sos"]
    head = "| controller | gains from | trim from | x* offset | " + " | ".join(
        "volume: converged fraction of the domain" if n == "volume" else f"{n} area{_unit(summary)}"
        for n in est_names) + \
        f" | undecided ({'/'.join(est_names)}) |"
    lines = ["## Controllers compared on the same plant", "", head, "|" + "---|" * (5 + len(est_names))]
    sc = _scale(e for b in blocks.values() for e in b["estimates"].values())
    for name, b in blocks.items():
        r = b["recipe"] or {"gains": "-", "trim": "-"}
        if b["failure"]:
            lines.append(f"| {name} | {r['gains']} | {r['trim']} | no stable x* near x_des | "
                         + " | ".join("0 (no ROA)" for _ in est_names) + " | - |")
            continue
        off = ", ".join(f"{n} {o:+.3g}" for n, o in zip(names, b["equilibrium"]["offset"]) if abs(o) > 1e-6) or "0"
        und = "/".join(str(b["estimates"][n]["counts"]["undecided"]) if n in b["estimates"] else "-"
                       for n in est_names) or "-"
        cells = " | ".join(_area_cell(b["estimates"].get(n), sc) for n in est_names)
        lines.append(f"| {name} | {r['gains']} | {r['trim']} | {off} | {cells} | {und} |")
    for name, b in blocks.items():
        lines += [f"- **Warning** ({name}): {w}." for w in b.get("warnings", [])]
    sos = [(name, b["estimates"]["sos"]) for name, b in blocks.items() if "sos" in b["estimates"]]
    if sos:
        model = summary["settings"].get("sos_model", "plant")
        lines += ["", f"## SOS certificate (model: {model}"
                  + (", the controller closed around the model without the disturbance" if model == "nominal"
                     else ", the plant itself") + ")", ""]
        lines += [f"- {name}: {_area_cell(e)}; {_sos_cell(e)}" for name, e in sos]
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
