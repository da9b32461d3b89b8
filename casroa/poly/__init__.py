"""Polynomials from CasADi expressions (for SOS programming)."""

from casroa.poly.extract import check_polynomials as check_polynomials
from casroa.poly.extract import taylor_polynomials as taylor_polynomials
from casroa.poly.extract import to_polynomials as to_polynomials
from casroa.poly.polynomial import Polynomial as Polynomial

__all__ = ["Polynomial", "check_polynomials", "taylor_polynomials", "to_polynomials"]
