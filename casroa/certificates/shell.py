"""``Vdot <= -delta`` on a shell ``{inner <= V <= outer}`` of the closed loop itself, proven exactly.

On a box, the loop is a set of Taylor models (:mod:`casroa.poly.taylor_model`): ``f = p + e`` with
``p`` polynomial and each ``e_i`` in a proven interval, one model per region where a kink has a
sign.  For every region, :func:`casroa.sdp.positivity.prove_nonnegative` proves
``-grad V . (p + e) - delta >= 0`` on the shell intersected with the region's constraints and
``e`` in its intervals (S-procedure multipliers; the remainder enters as new variables
``eta_i in [-1, 1]``, except in rows where it cannot matter, which are bounded into ``delta``).
The shell must lie in the box; the caller proves that.  Shared by the quadratic ``V`` of
:mod:`casroa.certificates.robust` and the polynomial ``V`` of :mod:`casroa.certificates.polynomial_level`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from casroa.exact import Rational, rational
from casroa.poly.polynomial import Polynomial
from casroa.poly.taylor_model import TaylorRegion
from casroa.sdp.positivity import prove_nonnegative

__all__ = ["ShellProof", "embed", "prove_shell", "substitute_scale"]


def embed(p: Polynomial, nv: int) -> Polynomial:
    """``p`` in the first ``p.nvars`` of ``nv`` variables."""
    pad = (0,) * (nv - p.nvars)
    return Polynomial(nv, {e + pad: c for e, c in p.terms.items()})


def substitute_scale(p: Polynomial, s: Rational) -> Polynomial:
    """``p(s v)``."""
    return Polynomial(p.nvars, {e: c * s ** sum(e) for e, c in p.terms.items()})


@dataclass(frozen=True, kw_only=True)
class ShellProof:
    """``proven``, or ``reason`` says which region failed and why; the largest remainder radius per
    state row (its units per second), the SDP sizes."""

    proven: bool
    reason: str
    regions: int
    remainder: dict
    basis_size: int
    multiplier_sizes: list
    time_s: float


def prove_shell(regions: list[TaylorRegion], V: Polynomial, grad: list[Polynomial], inner: Rational, outer: Rational,
                *, s: Rational, delta: Rational, grad_bound: list[Rational], degree: int, names, solver: str,
                bits: int, constraints: list[Polynomial] = (), max_memory_gb: float = 0.0,
                cone: str = "sos") -> ShellProof:
    """The proof of the module docstring.  The regions' models are in ``w``; ``V`` and ``grad`` (the
    gradient of ``V`` with respect to the states, so that ``Vdot = sum_i grad_i f_i``) are in
    ``v = w / s`` (the shell is then O(1)), in ``n`` variables.  ``grad_bound[i]`` bounds
    ``|grad_i|`` on the box: a row whose remainder times it is below a millionth of ``delta`` is
    bounded into ``delta``.  ``degree``: the identity's (even) degree; ``constraints``: more
    ``g >= 0`` (in ``v``) that hold on the part of the shell the regions' box covers (a piece of a
    larger box); ``cone``: the Gram matrices' cone (:func:`~casroa.sdp.positivity.prove_nonnegative`)."""
    t0 = time.perf_counter()
    n = V.nvars
    remainders: dict = {}
    sizes = (0, [])
    for reg in regions:
        eta_rows, lumped = [], rational(0)
        for i, tm in enumerate(reg.outputs):
            r = (tm.hi - tm.lo) / 2
            if r == 0:
                continue
            if r * grad_bound[i] <= rational(1, 10 ** 6) * delta:
                lumped += r * grad_bound[i]
            else:
                eta_rows.append(i)
            remainders[names[i]] = max(remainders.get(names[i], 0.0), float(r))
        nv = n + len(eta_rows)
        Vn = embed(V, nv)
        Vdot = Polynomial(nv, {})
        for i, tm in enumerate(reg.outputs):
            mid = (tm.hi + tm.lo) / 2
            f_i = embed(substitute_scale(tm.poly, s), nv) + Polynomial(nv, {(0,) * nv: mid} if mid else {})
            if i in eta_rows:
                e = [0] * nv
                e[n + eta_rows.index(i)] = 1
                f_i = f_i + Polynomial(nv, {tuple(e): (tm.hi - tm.lo) / 2})
            Vdot = Vdot + embed(grad[i], nv) * f_i
        one = Polynomial(nv, {(0,) * nv: 1})
        h = -Vdot - one.scale(delta + lumped)
        cons = [(one.scale(outer) - Vn).scale(1 / outer), (Vn - one.scale(inner)).scale(1 / outer)]
        for k in range(len(eta_rows)):
            e = [0] * nv
            e[n + k] = 2
            cons.append(one - Polynomial(nv, {tuple(e): 1}))
        for c in [*reg.constraints, *constraints]:
            c = embed(substitute_scale(c, s), nv)
            big = max((abs(v) for v in c.terms.values()), default=rational(1))
            cons.append(c.scale(1 / rational(big)))
        cert = prove_nonnegative(h, cons, degree=degree, solver=solver, bits=bits, max_memory_gb=max_memory_gb,
                                 cone=cone)
        sizes = (max(sizes[0], cert.basis_size), list(cert.multiplier_sizes))
        if not cert.proven:
            return ShellProof(proven=False, reason=f"shell [{float(inner):.6g}, {float(outer):.6g}], region "
                              f"{reg.choices}: {cert.reason}", regions=len(regions), remainder=remainders,
                              basis_size=sizes[0], multiplier_sizes=sizes[1], time_s=time.perf_counter() - t0)
    return ShellProof(proven=True, reason="", regions=len(regions), remainder=remainders, basis_size=sizes[0],
                      multiplier_sizes=sizes[1], time_s=time.perf_counter() - t0)
