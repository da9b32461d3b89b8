"""Control systems as CasADi symbolic expressions.

A :class:`ControlSystem` is ``xdot = f(x, u)`` with named states and inputs,
held as one CasADi SX expression.  Additive terms (a disturbance, a learned
correction) are :class:`AdditiveTerm` objects; ``system.add(term)`` returns the
plant ``f + pi`` as a new system, so the nominal model stays untouched.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import casadi as ca
import numpy as np

from casroa.errors import ModelDefinitionError, ModelError

__all__ = ["AdditiveTerm", "ControlSystem"]


@dataclass(frozen=True, kw_only=True, eq=False)
class ControlSystem:
    """``xdot = rhs(x, u)`` with named states and inputs.

    Parameters
    ----------
    name : str
        Human-readable name; composed systems read ``"model + term"``.
    state_names, input_names : tuple of str
        One name per state (``nx``) and input (``nu``, may be zero).
    x, u : casadi.SX
        Column symbols of shape ``(nx, 1)`` and ``(nu, 1)``.
    rhs : casadi.SX
        Expression of shape ``(nx, 1)`` in ``x`` and ``u`` only.
    parameters : mapping
        The numeric parameters the model was built with (reported, not used).
    state_units : tuple of str
        One unit per state (``"m"``, ``"rad/s"``, ``""`` for dimensionless), for axes and tables;
        empty if the model gives none.
    """

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    x: ca.SX
    u: ca.SX
    rhs: ca.SX
    parameters: Mapping[str, object] = field(default_factory=dict)
    terms: tuple[str, ...] = ()
    state_units: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "input_names", tuple(self.input_names))
        object.__setattr__(self, "state_units", tuple(self.state_units))
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        nx, nu = len(self.state_names), len(self.input_names)
        if self.state_units and len(self.state_units) != nx:
            raise ModelDefinitionError(f"system '{self.name}': state_units needs one unit per state ({nx}), got "
                                       f"{len(self.state_units)}")
        if len(set(self.state_names)) != nx or len(set(self.input_names)) != nu:
            raise ModelDefinitionError(f"system '{self.name}': state and input names must be unique")
        if self.x.shape != (nx, 1) or not self.x.is_valid_input():
            raise ModelDefinitionError(f"system '{self.name}': x must be a symbolic column of shape ({nx}, 1), got {self.x.shape}")
        if self.u.shape not in ((nu, 1), (0, 0), (0, 1)) or (nu and not self.u.is_valid_input()):
            raise ModelDefinitionError(f"system '{self.name}': u must be a symbolic column of shape ({nu}, 1), got {self.u.shape}")
        if self.rhs.shape != (nx, 1):
            raise ModelDefinitionError(f"system '{self.name}': rhs must have shape ({nx}, 1), got {self.rhs.shape}")
        allowed = {s.name() for s in ca.symvar(ca.vertcat(self.x, self.u))}
        stray = [s.name() for s in ca.symvar(self.rhs) if s.name() not in allowed]
        if stray:
            raise ModelDefinitionError(f"system '{self.name}': rhs depends on symbols {stray} that are neither states nor inputs")

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    def state_index(self, name: str) -> int:
        """Index of the state called ``name``; a clear error for a typo."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise ModelError(f"system '{self.name}' has no state '{name}'; its states are {list(self.state_names)}") from None

    def input_index(self, name: str) -> int:
        try:
            return self.input_names.index(name)
        except ValueError:
            raise ModelError(f"system '{self.name}' has no input '{name}'; its inputs are {list(self.input_names)}") from None

    def function(self) -> ca.Function:
        """The right-hand side as a named CasADi Function ``f(x, u) -> xdot``."""
        return ca.Function("f", [self.x, self.u], [self.rhs], ["x", "u"], ["xdot"])

    def evaluate(self, x, u=None) -> np.ndarray:
        """Numeric ``f(x, u)`` for one state (convenience for tests and checks)."""
        u = np.zeros(self.nu) if u is None else u
        return np.asarray(self.function()(x, u)).ravel()

    def add(self, term: "AdditiveTerm") -> "ControlSystem":
        """The plant ``f + term`` as a new system (``self`` is unchanged)."""
        extra = term.expression(self)
        if extra.shape != (self.nx, 1):
            raise ModelError(
                f"term '{term.name}' returned shape {extra.shape} for system '{self.name}', expected ({self.nx}, 1)"
            )
        params = dict(self.parameters)
        params.update({f"{term.name}.{k}": v for k, v in term.parameters().items()})
        return ControlSystem(
            name=f"{self.name} + {term.name}",
            state_names=self.state_names,
            input_names=self.input_names,
            x=self.x,
            u=self.u,
            rhs=self.rhs + extra,
            parameters=params,
            terms=self.terms + (term.name,),
            state_units=self.state_units,
        )

    def unit(self, state: str | int) -> str:
        """The unit of a state (by name or index), ``""`` if none is given."""
        i = state if isinstance(state, int) else self.state_index(state)
        return self.state_units[i] if self.state_units else ""


class AdditiveTerm(abc.ABC):
    """A term ``pi(x, u)`` added to a system's right-hand side.

    Subclasses build the expression from the system's own symbols, so the sum
    is one CasADi expression that CasADi differentiates and generates code for.
    """

    name: str = "term"

    @abc.abstractmethod
    def expression(self, system: ControlSystem) -> ca.SX:
        """Return ``pi(system.x, system.u)`` with shape ``(nx, 1)``."""

    def parameters(self) -> dict[str, object]:
        """Numeric parameters, for reports."""
        return {}
