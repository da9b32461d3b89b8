"""Certified ROA by SOS programming (cvxpy + Clarabel), checked independently of the solver."""

from casroa.sos.certify import SosResult as SosResult
from casroa.sos.certify import SosSettings as SosSettings
from casroa.sos.certify import certify_roa as certify_roa
from casroa.sos.check import CertificateStatus as CertificateStatus
from casroa.sos.check import check_certificate as check_certificate
from casroa.sos.program import build_program as build_program
from casroa.sos.solve import solve_program as solve_program

__all__ = ["CertificateStatus", "SosResult", "SosSettings", "build_program", "certify_roa", "check_certificate", "solve_program"]
