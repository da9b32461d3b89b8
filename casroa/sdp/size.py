"""What an SOS program needs, known before it is built: its Gram blocks, its equations, its memory.

An interior-point solver such as Clarabel keeps, for each PSD block of order ``k``, a dense
scaling block of order ``k (k+1) / 2`` in its KKT system, and the coefficient equations couple
every block, so the factor of that system fills in: the estimate is three dense matrices of
order (Gram unknowns + equations), ``24 (N + m)^2`` bytes (the system, its factor, workspace).
Calibrated on this machine: a 12-state robust shell program (19,668 unknowns, 7,315 equations;
estimate 16 GiB) and a 12-state level program (26,000 unknowns, 18,564 equations; 47 GiB) both
failed to allocate under a 14 GB limit; the 6-state programs casroa solves (a few thousand
unknowns) are estimated below 1 GiB.  A program above the limit is refused with these numbers
instead of being handed to a solver that exhausts the machine (the shell program took 18 GB
before it was killed).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from casroa.errors import CasroaError

__all__ = ["SdpSize", "SdpTooLarge", "machine_memory_bytes", "require_fits"]


class SdpTooLarge(CasroaError, RuntimeError):
    """The SOS program would need more memory than the limit; the message gives its size."""


@dataclass(frozen=True, kw_only=True)
class SdpSize:
    """``blocks``: the order of every PSD (Gram) block; ``n_equations``: coefficient equations;
    ``upper_bound``: both counted before the program is pruned (so at most these)."""

    n_vars: int
    degree: int
    blocks: tuple[int, ...]
    n_equations: int
    upper_bound: bool = False  # the blocks before pruning and every monomial as an equation: "at most"

    @property
    def n_unknowns(self) -> int:
        return sum(k * (k + 1) // 2 for k in self.blocks)

    @property
    def memory_bytes(self) -> int:
        return 24 * (self.n_unknowns + self.n_equations) ** 2

    def describe(self) -> str:
        big = sorted(self.blocks, reverse=True)
        shown = ", ".join(str(k) for k in big[:6]) + (f", ... ({len(big)} blocks)" if len(big) > 6 else "")
        most = "at most " if self.upper_bound else ""
        return (f"degree-{self.degree} identity in {self.n_vars} variables: Gram blocks of order {most}[{shown}], "
                f"{self.n_unknowns:,} Gram unknowns, {self.n_equations:,} coefficient equations; an interior-point "
                f"solve needs about {self.memory_bytes / 2**30:,.1f} GiB (dense KKT system and factor)")


def machine_memory_bytes() -> int:
    """This machine's physical memory (0 where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 0


def require_fits(size: SdpSize, max_memory_gb: float) -> None:
    """Raise :class:`SdpTooLarge` if ``size`` needs more than ``max_memory_gb`` (0: half this machine's
    memory) in its KKT blocks."""
    limit = max_memory_gb * 2**30 if max_memory_gb > 0 else machine_memory_bytes() / 2
    if limit and size.memory_bytes > limit:
        raise SdpTooLarge(f"SDP too large: {size.describe()}, over the limit of {limit / 2**30:,.1f} GiB "
                          f"(max_memory_gb{'' if max_memory_gb > 0 else ': half of this machine'})")
