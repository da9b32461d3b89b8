"""The ``sos`` estimator: the largest ``{V <= rho}`` of the quadratic ``V`` certified by an SOS program,
for polynomial loops (:mod:`casroa.certificates.quadratic_sos`); the paper's Lyapunov row."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from casroa.certificates.certificate import CertificateStatus, Certifies
from casroa.certificates.quadratic_sos.estimator import (
    SosSettings,
    certify_roa,
    failed_sos,
)
from casroa.errors import (
    CasroaError,
    InvalidSetting,
    NonPolynomialError,
)
from casroa.estimators.base import (
    Estimator,
    FigureStyle,
    check_controllers,
    for_variant,
)
from casroa.estimators.loops import certificate_matrix, model_loop
from casroa.formatting import area
from casroa.toml_tables import settings_from_table

__all__ = ["ESTIMATOR", "SosSpec"]

log = logging.getLogger(__name__)

SOS_MODELS = ("plant", "nominal")


@dataclass(frozen=True, kw_only=True)
class SosSpec:
    """The ``[estimators.sos]`` table.

    Parameters
    ----------
    settings : SosSettings
        The program's settings (their keys sit in the same table).
    model : {"plant", "nominal"}
        ``plant`` certifies the variant's own closed loop; ``nominal`` closes the variant's
        controller around the model without the disturbance (the paper's Lyapunov row).
    controllers : list of str
        The controller variants to certify (empty: all).
    """

    settings: SosSettings = field(default_factory=SosSettings)
    model: str = "plant"
    controllers: tuple[str, ...] = ()

    def __post_init__(self):
        if self.model not in SOS_MODELS:
            raise InvalidSetting("model", f"one of {', '.join(repr(m) for m in SOS_MODELS)}", self.model)


def _read(reader, seed: int) -> SosSpec:
    fixed = {"seed": seed}
    if reader.raw("lambda_degrees") == "auto":  # the default, written out
        fixed["lambda_degrees"] = ()
    return settings_from_table(SosSpec, reader, fixed=fixed)


def _run(ctx):
    spec = ctx.settings
    if not for_variant(spec, ctx.variant):
        return []
    loop, eq = model_loop(ctx.problem, ctx.variant, spec.model)
    S, _ = certificate_matrix(ctx.problem, ctx.variant)
    certifies = Certifies.PLANT if spec.model == "plant" else Certifies.NOMINAL_MODEL
    try:
        return certify_roa(loop, eq.x_star, S, spec.settings, certifies=certifies)
    except CasroaError as exc:
        # A result, not an error: the table says not_polynomial (and the interval certificate needs no polynomial).
        log.log(logging.INFO if isinstance(exc, NonPolynomialError) else logging.WARNING, "%s / sos: %s",
                ctx.variant.name, exc)
        return failed_sos(exc, eq.x_star, S, spec.settings, certifies, loop.state_names)


def sos_cell(e) -> str:
    if e["status"] == CertificateStatus.TOO_LARGE:
        return f"not certified: {e['message']}"
    if e["status"] in (CertificateStatus.NOT_POLYNOMIAL, CertificateStatus.FAILED):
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
             "truncation only**" if e["verified"] and math.isfinite(up) and e["rho"] > up else "")
    return (f"rho = {e['rho']:.5g} ({how}{approx}); "
            + (f"rho* <= {up:.5g}" if math.isfinite(up) else "rho*: no point with Vdot >= 0 found")
            + (f", rho/rho* >= {ratio:.4f}" if ratio and not above else "") + above)


def sos_area_cell(e, sc=None) -> str:
    return f"{area(e['area'])} (rho {e['rho']:.4g})" if e["verified"] else f"0 ({e['status']})"


def sos_levels_note(e) -> str:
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


ESTIMATOR = Estimator(
    name="sos", settings=SosSpec, run=_run, proves=True, cell=lambda e, sc: sos_cell(e), area_cell=sos_area_cell,
    notes=lambda e, summary: [sos_levels_note(e)], read=_read, parts=lambda settings: [settings],
    validate=lambda ctx: check_controllers(ctx, "sos"), in_comparison=False,
    figure=FigureStyle(title="SOS certified set", colour="tab:purple", linestyle="-", width=3.0, zorder=5.4, alpha=0.5,
                       short="SOS"),
)
