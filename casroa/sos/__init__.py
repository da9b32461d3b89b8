"""Certified ROA by SOS programming (cvxpy + Clarabel), checked independently of the solver."""

from casroa.sos.certify import SosResult as SosResult
from casroa.sos.certify import SosSettings as SosSettings
from casroa.sos.certify import certify_roa as certify_roa
from casroa.sos.check import CertificateStatus as CertificateStatus
from casroa.sos.check import check_certificate as check_certificate
from casroa.sos.lyapunov import LyapunovSettings as LyapunovSettings
from casroa.sos.lyapunov import certify_lyapunov as certify_lyapunov
from casroa.sos.polynomial_v import prove_polynomial_level as prove_polynomial_level
from casroa.sos.positivity import prove_nonnegative as prove_nonnegative
from casroa.sos.program import build_program as build_program
from casroa.sos.robust import RobustSosSettings as RobustSosSettings
from casroa.sos.robust import certify_robust as certify_robust
from casroa.sos.robust import prove_robust_level as prove_robust_level
from casroa.sos.solve import solve_program as solve_program

__all__ = ["CertificateStatus", "LyapunovSettings", "RobustSosSettings", "SosResult", "SosSettings", "build_program",
           "certify_lyapunov", "certify_roa", "certify_robust", "check_certificate", "prove_nonnegative",
           "prove_polynomial_level", "prove_robust_level", "solve_program"]
