"""SOS programming: sizes before building, sign symmetries, Gram matrices, one cvxpy solve,
positivity certificates proven in exact rational arithmetic."""

from casroa.sdp.positivity import prove_nonnegative as prove_nonnegative
from casroa.sdp.size import SdpTooLarge as SdpTooLarge

__all__ = ["SdpTooLarge", "prove_nonnegative"]
