"""The one NLP-solve entry point of every problem: a solver protocol, its record and the backends.

A problem describes its NLP once as an :class:`NLP` (CasADi ``SX`` symbols ``x``, ``p`` and
expressions ``f``, ``g``, plus the unit of its constraint rows), and :func:`make_solver` turns it into
an :class:`NLPSolver` of the backend named in its :class:`~p2popt.problems.settings.SolverOptions`.
Each call ``solver.solve(x0, p, lbx, ubx, lbg, ubg[, lam_x0, lam_g0])`` returns a frozen
:class:`SolverCall`; a solve never raises for solver trouble (evaluation errors, non-finite iterates
and missing statistics become a status).

**The success rule** (the same for every problem and backend): ``SolverCall.success`` is the
backend's own converged flag; for IPOPT that is CasADi's ``stats()["success"]``, true for
``Solve_Succeeded`` and ``Solved_To_Acceptable_Level`` (the early-stop rule of
``acceptable_tol``/``acceptable_iter``), false for everything else (iteration limit, infeasibility,
errors). Validity of a grasp or design is a separate check of the problem (FCL, the mesh).

Backends: ``ipopt`` (:mod:`p2popt.problems.ipopt`); further ones register a factory
``factory(nlp, options) -> NLPSolver`` with :func:`register_solver` (or an entry in ``BACKENDS``,
imported on first use).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from p2popt.errors import BadInputError
from p2popt.problems.settings import SolverOptions

__all__ = ["BACKENDS", "NLP", "NLPSolver", "SolverCall", "make_solver", "register_solver"]


@dataclass(frozen=True, eq=False)
class NLP:
    """An NLP ``min_x f(x, p)  s.t.  lbg <= g(x, p) <= ubg,  lbx <= x <= ubx``, built once.

    Attributes:
        name: a short name (solver objects and messages).
        x: ``(n_x, 1)`` decision variables (CasADi ``SX``).
        p: ``(n_p, 1)`` parameters.
        f: scalar objective.
        g: ``(n_g, 1)`` constraint rows.
        row_unit: how many row units make a metre (``1000`` for rows in millimetres, ``1`` for
            metres); :class:`SolverOptions` tolerances in metres are multiplied by it.
        residual: optional ``(n_r, 1)`` residuals ``r(x, p)`` with ``f = ||r||^2`` (to round-off)
            plus terms affine in ``x``:
            the SQP backend's Gauss-Newton model ``2 J_r^T J_r`` of the Hessian uses them
            (``SolverOptions(sqp_hessian="gauss-newton")``); IPOPT ignores them.
        derivatives: optional first derivatives formed by the problem (for example by the chain rule
            through its kinematics, far smaller expressions than automatic differentiation over ``x``
            gives): ``{"grad_f": (n_x, 1), "jac_g": (n_g, n_x), "jac_residual": (n_r, n_x)}``, the exact
            derivatives of ``f``, ``g`` and ``residual`` (to round-off). The SQP backend uses them
            instead of its own; IPOPT ignores them.
        derivatives_form: a name and version of how ``derivatives`` are formed (part of the compiled
            copies' cache key: change it when that code changes).
    """

    name: str
    x: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    row_unit: float = 1.0
    residual: ca.SX | None = None
    derivatives: Mapping[str, ca.SX] | None = None
    derivatives_form: str = ""

    def as_dict(self) -> dict:
        """CasADi's ``{"x", "p", "f", "g"}`` dictionary."""
        return {"x": self.x, "p": self.p, "f": self.f, "g": self.g}

    @property
    def n_x(self) -> int:
        """Number of decision variables."""
        return int(self.x.shape[0])

    @property
    def n_g(self) -> int:
        """Number of constraint rows."""
        return int(self.g.shape[0])


@dataclass(frozen=True, eq=False)
class SolverCall:
    """Outcome of one solve.

    Attributes:
        success: the backend converged (module docstring: the success rule).
        status: the backend's status (IPOPT's ``return_status``), ``"error: <message>"`` when the
            call raised, or ``"non-finite iterate"``.
        iterations: iterations of the call (0 when it raised).
        x: ``(n_x,)`` final iterate; ``None`` when the call raised or the iterate is not finite.
        lam_x: ``(n_x,)`` bound multipliers (warm-starting solvers, ``x`` usable).
        lam_g: ``(n_g,)`` constraint multipliers (likewise).
    """

    success: bool
    status: str
    iterations: int
    x: np.ndarray | None
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None

    @property
    def usable(self) -> bool:
        """``True`` when there is a finite iterate to work with (whatever the status)."""
        return self.x is not None


@runtime_checkable
class NLPSolver(Protocol):
    """A built solver of one :class:`NLP`: any number of solves with new data, no rebuild."""

    nlp: NLP
    options: SolverOptions

    def solve(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lbg: np.ndarray,
        ubg: np.ndarray,
        lam_x0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> SolverCall:
        """Solve from ``x0`` with parameters ``p`` and bounds (``lbg``/``ubg`` in row units); with
        multipliers (and ``options.warm_start``) a warm start. Never raises for solver trouble.
        """
        ...


#: Backend name -> ``"module:factory"`` imported on first use, or the factory itself.
BACKENDS: dict[str, str | Callable[[NLP, SolverOptions], NLPSolver]] = {
    "ipopt": "p2popt.problems.ipopt:IpoptSolver",
    "sqp": "p2popt.problems.sqp:SqpSolver",
}


def register_solver(name: str, factory: Callable[[NLP, SolverOptions], NLPSolver]) -> None:
    """Make ``SolverOptions(solver=name)`` build solvers with ``factory(nlp, options)``."""
    BACKENDS[name] = factory


def make_solver(nlp: NLP, options: SolverOptions) -> NLPSolver:
    """The solver of ``nlp`` by the backend ``options.solver``.

    Raises:
        BadInputError: an unknown backend, or one whose module is not installed.
    """
    entry = BACKENDS.get(options.solver)
    if entry is None:
        raise BadInputError(f"unknown NLP solver {options.solver!r}; valid: {', '.join(BACKENDS)}")
    if isinstance(entry, str):
        module, _, attr = entry.partition(":")
        try:
            entry = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise BadInputError(f"NLP solver {options.solver!r} is not available here ({exc})") from exc
    return entry(nlp, options)
