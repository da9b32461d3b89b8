"""Self-contained C sources of a problem's closed loops, to embed casroa's models elsewhere.

``export_problem`` writes ``casroa_<problem>.h``, ``casroa_<problem>.c`` (needs
only libm) and ``README.md``: per controller variant the closed-loop right-hand
side, an RK4 step, the N-step integrator with casroa's stopping rule (target
entry, bound, horizon) and the outcome of a state, plus the learned network
where the problem has one.  The integrator runs the very stepper the Python
simulators run, so its results agree with casroa's to rounding.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import casadi as ca

from casroa.compiled.emit import C_HELPERS, emit_statements
from casroa.nn.embed import mlp_expression
from casroa.atomic import write_text_atomic
from casroa.simulate.rk4 import rk4_step
from casroa.simulate.steppers import build_stepper

__all__ = ["export_problem", "c_identifier"]


def c_identifier(name: str) -> str:
    ident = re.sub(r"\W", "_", name)
    return ident if ident and not ident[0].isdigit() else f"p_{ident}"


def _function(signature: str, f: ca.Function, inputs, outputs, locals_: str = "") -> str:
    lines, work = emit_statements(f, inputs, outputs, prefix="w")
    body = "\n".join(f"    {line}" for line in lines)
    decl = f"    double {', '.join(work)};\n" if work else ""
    return f"{signature}\n{{\n{locals_}{decl}{body}\n}}\n"


def _variant_code(prefix: str, variant, settings) -> tuple[str, str]:
    loop = variant.closed_loop
    nx = loop.nx
    stepper = build_stepper(loop, variant.converged_set, dataclasses.replace(settings, method="rk4"))
    nz = stepper.nz
    P = prefix
    x = ca.SX.sym("x", nx)
    dt = ca.SX.sym("dt")
    f = loop.function()
    rk4 = ca.Function("rk4", [x, dt], [rk4_step(f, x, dt)])
    xs = [[f"x[{i}]" for i in range(nx)]]
    U = P.upper()
    t = variant.converged_set
    proof_method = t.details.proof_method
    eq = variant.equilibrium
    nu = loop.system.nu
    inputs = (f"static const char *const {U}_INPUT_NAMES[{nu}] = {{{_c_strings(loop.system.input_names)}}};\n"
              if nu else "")
    header = f"""
/* ---- {variant.name}: {loop.system.name} under {loop.controller.describe().get('kind', 'its controller')} ---- */
#define {U}_NX {nx}
#define {U}_NU {nu}
#define {U}_DT {settings.dt!r}
#define {U}_MAX_STEPS {settings.n_steps}L
/* States are absolute (not offsets from x*), in this order: */
static const char *const {U}_STATE_NAMES[{nx}] = {{{_c_strings(loop.state_names)}}};
{inputs}/* The closed loop's equilibrium x* and the set point x_des the controller aims at (x* differs
   from x_des when the plant has a disturbance the controller does not know). */
static const double {U}_X_STAR[{nx}] = {{{_c_doubles(eq.x_star)}}};
static const double {U}_X_DES[{nx}] = {{{_c_doubles(eq.x_des)}}};
/* The converged set (x - x*)^T P (x - x*) <= LEVEL (P row-major), proven inside the region of
   attraction ({_PROOF.get(proof_method, proof_method)}); a trajectory that enters it counts as converged. */
static const double {U}_TARGET_P[{nx * nx}] = {{{_c_doubles(t.V.P.ravel())}}};
#define {U}_TARGET_LEVEL {t.level!r}
/* A trajectory diverges when some |x_i| exceeds this, or a state is not finite. */
#define {U}_DIVERGENCE_BOUND {settings.divergence_bound!r}
/* xdot = f(x, k(x)); xdot must not alias x. */
void {P}_rhs(const double *x, double *xdot);
/* One classical RK4 step of length dt; x_next must not alias x. */
void {P}_rk4_step(const double *x, double dt, double *x_next);
/* casroa's outcome of a state: CASROA_CONVERGED (inside the converged set), CASROA_DIVERGED
   (|x_i| > bound or not finite), or CASROA_UNDECIDED. */
int {P}_status(const double *x);
/* RK4 with step {P.upper()}_DT from x (overwritten with the final state) until the state enters
   the target, leaves the bound, or max_steps steps are done; returns the outcome (as _status;
   0 when max_steps ran out) and stores the steps taken in *steps. */
int {P}_integrate(double *x, long max_steps, long *steps);
"""
    source = [
        _function(f"void {P}_rhs(const double *restrict x, double *restrict xdot)", f, xs,
                  [[f"xdot[{i}]" for i in range(nx)]]),
        _function(f"void {P}_rk4_step(const double *restrict x, double dt, double *restrict x_next)", rk4,
                  [xs[0], ["dt"]], [[f"x_next[{i}]" for i in range(nx)]]),
        _function(f"static void {P}_freeze_step(const double *restrict z, double *restrict zn, "
                  f"double *restrict running)", stepper.step, [[f"z[{i}]" for i in range(nz)]],
                  [[f"zn[{i}]" for i in range(nz)], ["running[0]"]]),
        _function(f"static void {P}_zstatus(const double *restrict z, double *restrict code, "
                  f"double *restrict running)", stepper.status, [[f"z[{i}]" for i in range(nz)]],
                  [["code[0]"], ["running[0]"]]),
        f"""int {P}_status(const double *x)
{{
    double z[{nz}], code, running;
    for (int i = 0; i < {nx}; i++) z[i] = x[i];
    z[{nx}] = 0.0;
    {P}_zstatus(z, &code, &running);
    return (int)code;
}}

int {P}_integrate(double *x, long max_steps, long *steps)
{{
    /* The stepper freezes at the horizon of the problem ({settings.n_steps} steps), so
       longer runs are cut there. */
    double z[{nz}], zn[{nz}], code, running;
    for (int i = 0; i < {nx}; i++) z[i] = x[i];
    z[{nx}] = 0.0;
    for (long k = 0; k < max_steps; k++) {{
        {P}_freeze_step(z, zn, &running);
        if (running == 0.0) break;  /* z was already decided: zn is z */
        for (int i = 0; i < {nz}; i++) z[i] = zn[i];
    }}
    {P}_zstatus(z, &code, &running);
    for (int i = 0; i < {nx}; i++) x[i] = z[i];
    if (steps) *steps = (long)z[{nx}];
    return (int)code;
}}
""",
    ]
    return header, "\n".join(source)


def _c_doubles(values) -> str:
    return ", ".join(repr(float(v)) for v in values)


def _c_strings(names) -> str:
    return ", ".join('"' + n.replace("\\", "\\\\").replace('"', '\\"') + '"' for n in names)


_PROOF = {"interval": "by interval arithmetic", "sos": "by an SOS certificate"}

_OUTCOMES = """
/* Outcome codes returned by the _status and _integrate functions. */
#define CASROA_UNDECIDED 0
#define CASROA_CONVERGED 1
#define CASROA_DIVERGED 2
"""


def _network_code(prefix: str, mlp) -> tuple[str, str]:
    u = ca.SX.sym("u", mlp.n_inputs)
    f = ca.Function("network", [u], [mlp_expression(mlp, u)])
    names = ", ".join(mlp.input_names) or f"{mlp.n_inputs} inputs"
    outs = ", ".join(mlp.output_names) or f"{mlp.n_outputs} outputs"
    header = f"""
/* ---- the learned network: {mlp.n_inputs} inputs ({names}) -> {mlp.n_outputs} outputs ({outs}),
   normalisation included ---- */
void {prefix}_network(const double *in, double *out);
"""
    return header, _function(f"void {prefix}_network(const double *restrict in, double *restrict out)", f,
                             [[f"in[{i}]" for i in range(mlp.n_inputs)]],
                             [[f"out[{i}]" for i in range(mlp.n_outputs)]])


def export_problem(problem, out_dir: Path) -> list[Path]:
    """Write the C sources, header and a usage note of ``problem`` into ``out_dir``."""
    spec = problem.spec
    base = f"casroa_{c_identifier(spec.name)}"
    out_dir = Path(out_dir)
    headers, sources, prefixes = [], [], []
    for v in problem.variants:
        if v.failure is not None:
            continue
        p = c_identifier(f"{spec.name}_{v.name}") if len(problem.variants) > 1 else c_identifier(spec.name)
        h, c = _variant_code(p, v, spec.simulation)
        headers.append(h)
        sources.append(c)
        prefixes.append((v.name, p))
    if problem.learning is not None:
        h, c = _network_code(c_identifier(spec.name), problem.learning.mlp)
        headers.append(h)
        sources.append(c)
    guard = base.upper() + "_H"
    header = (f"/* Generated by casroa from problem '{spec.name}' ({spec.path.name}). Needs only libm. */\n"
              f"#ifndef {guard}\n#define {guard}\n#ifdef __cplusplus\nextern \"C\" {{\n#endif\n"
              + _OUTCOMES + "".join(headers) + "\n#ifdef __cplusplus\n}\n#endif\n#endif\n")
    source = (f"/* Generated by casroa from problem '{spec.name}'. Do not edit; regenerate with casroa codegen. */\n"
              f"#include <math.h>\n#include \"{base}.h\"\n\n{C_HELPERS}\n" + "\n".join(sources))
    first_name, first = prefixes[0]
    U = first.upper()
    v0 = next(v for v in problem.variants if v.name == first_name)
    i, j = v0.slice.indices
    offset = [0.0] * v0.closed_loop.nx
    offset[i], offset[j] = 10.0, 5.0
    names = v0.closed_loop.state_names
    network = (f"\n`{c_identifier(spec.name)}_network` evaluates the learned network (the model the learned "
               "controllers were designed on; the closed loops above run the true plant)."
               if problem.learning is not None else "")
    controllers = ", ".join(f"`{n}` -> `{p}_*`" for n, p in prefixes)
    single = ("" if len(prefixes) > 1 else
              f" (`{first_name}` is the name casroa gives the single controller of a problem file)")
    readme = f"""# C export of `{spec.name}`

Generated by `casroa codegen {spec.path.name}`. Files: `{base}.h`, `{base}.c` (C99, libm only).

Functions per controller{single}: {controllers}.
`_rhs` (closed-loop right-hand side), `_rk4_step`, `_integrate` (RK4 with casroa's stopping rule:
target entry, bound, horizon) and `_status` (casroa's outcome code of a state, `CASROA_CONVERGED`,
`CASROA_DIVERGED` or `CASROA_UNDECIDED`). The header also holds each closed loop's `x*`
(`_X_STAR`), set point (`_X_DES`), converged set (`_TARGET_P`, `_TARGET_LEVEL`), divergence bound
and state names.{network}

States are absolute, not offsets from `x*`. The example starts {offset[i]:g} in `{names[i]}` and
{offset[j]:g} in `{names[j]}` away from `x*` and integrates to an outcome:

```c
#include <stdio.h>
#include "{base}.h"

int main(void) {{
    double x[{U}_NX];
    const double offset[{U}_NX] = {{{_c_doubles(offset)}}};
    for (int i = 0; i < {U}_NX; i++) x[i] = {U}_X_STAR[i] + offset[i];
    long steps;
    int outcome = {first}_integrate(x, {U}_MAX_STEPS, &steps);
    printf("%s after %ld steps; final %s = %g\\n",
           outcome == CASROA_CONVERGED ? "converged" : outcome == CASROA_DIVERGED ? "diverged" : "undecided",
           steps, {U}_STATE_NAMES[0], x[0]);
    return 0;
}}
```

Build: `gcc -std=c99 -O2 example.c {base}.c -lm`.  Without fast-math flags the results equal
casroa's `engine = "casadi"` and `fast_math = false` to rounding.
"""
    paths = [out_dir / f"{base}.h", out_dir / f"{base}.c", out_dir / "README.md"]
    for path, text in zip(paths, (header, source, readme)):
        write_text_atomic(path, text)
    return paths
