"""Certified sets: the one :class:`Certificate` type and every producer of it.

The converged set (:mod:`.converged_set`), the SOS certificate of a quadratic ``V`` for polynomial
loops (:mod:`.quadratic_sos`), the interval certificate (:mod:`.interval`), the SOS certificate
robust to a proven Taylor-model remainder (:mod:`.robust`), and polynomial ``V`` searched with
simulations and proven (:mod:`.lyapunov`).
"""

from casroa.certificates.certificate import MARGIN as MARGIN
from casroa.certificates.certificate import Certificate as Certificate
from casroa.certificates.certificate import CertificateStatus as CertificateStatus
from casroa.certificates.certificate import Certifies as Certifies
from casroa.certificates.certificate import PolynomialV as PolynomialV
from casroa.certificates.certificate import QuadraticV as QuadraticV
from casroa.certificates.converged_set import (
           ConvergedSetSettings as ConvergedSetSettings,
)
from casroa.certificates.converged_set import prove_converged_set as prove_converged_set
from casroa.certificates.interval import (
           IntervalCertificateSettings as IntervalCertificateSettings,
)
from casroa.certificates.interval import prove_certificate as prove_certificate
from casroa.certificates.lyapunov.estimator import LyapunovSettings as LyapunovSettings
from casroa.certificates.lyapunov.estimator import certify_lyapunov as certify_lyapunov
from casroa.certificates.quadratic_sos.estimator import SosSettings as SosSettings
from casroa.certificates.quadratic_sos.estimator import certify_roa as certify_roa
from casroa.certificates.robust import RobustSosSettings as RobustSosSettings
from casroa.certificates.robust import certify_robust as certify_robust
from casroa.certificates.robust import prove_robust_level as prove_robust_level

__all__ = ["MARGIN", "Certificate", "CertificateStatus", "Certifies", "ConvergedSetSettings",
           "IntervalCertificateSettings", "LyapunovSettings", "PolynomialV", "QuadraticV", "RobustSosSettings",
           "SosSettings", "certify_lyapunov", "certify_roa", "certify_robust", "prove_certificate",
           "prove_converged_set", "prove_robust_level"]
