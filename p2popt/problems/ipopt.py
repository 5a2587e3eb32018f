"""One IPOPT call of a built CasADi ``nlpsol``, as every problem module makes it.

The problems (precise, power, pregrasp, plane) build their solver once and call it with new
parameters, bounds and initial points many times. :func:`call_ipopt` makes one such call and turns
its outcome into a small record: IPOPT's return status and iteration count, and the iterate only when
it is usable. A call never raises for solver trouble: an IPOPT evaluation error, a plugin that fails
to report statistics or a non-finite iterate become a status the caller can put into its result.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["IpoptCall", "call_ipopt", "solver_stats"]


@dataclass(frozen=True, eq=False)
class IpoptCall:
    """Outcome of one solver call.

    Attributes:
        success: IPOPT reported success (``stats()["success"]``).
        status: IPOPT's ``return_status``, ``"error: <message>"`` when the call raised, or
            ``"non-finite iterate"``.
        iterations: IPOPT iterations of the call (0 when it raised).
        x: ``(n_x,)`` final iterate; ``None`` when the call raised or the iterate is not finite.
        lam_x: ``(n_x,)`` bound multipliers (only when asked for and ``x`` is usable).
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
        """``True`` when there is a finite iterate to work with (whatever IPOPT's status)."""
        return self.x is not None


def solver_stats(solver: ca.Function) -> dict:
    """Solver statistics; some CasADi plugins fail to report them, which must not end a start."""
    try:
        return dict(solver.stats())
    except RuntimeError:
        return {"return_status": "unknown (no stats)", "success": False, "iter_count": 0}


def call_ipopt(solver: ca.Function, multipliers: bool = False, **arguments) -> IpoptCall:
    """Call ``solver(**arguments)`` (``x0``, ``p``, ``lbx``, ``ubx``, ``lbg``, ``ubg``, optionally
    ``lam_x0``/``lam_g0``) and describe the outcome.

    Args:
        solver: a CasADi ``nlpsol`` function.
        multipliers: also return the final multipliers (for warm-starting the next call).
        **arguments: the solver's inputs.
    """
    try:
        sol = solver(**arguments)
    except RuntimeError as exc:  # IPOPT evaluation errors and the like
        return IpoptCall(False, f"error: {exc}", 0, None)
    stats = solver_stats(solver)
    status = str(stats.get("return_status", "unknown"))
    success = bool(stats.get("success", False))
    iterations = int(stats.get("iter_count", 0))
    x = np.asarray(sol["x"], dtype=float).ravel()
    if not np.all(np.isfinite(x)):
        return IpoptCall(False, "non-finite iterate", iterations, None)
    if not multipliers:
        return IpoptCall(success, status, iterations, x)
    lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
    lam_g = np.asarray(sol["lam_g"], dtype=float).ravel()
    return IpoptCall(success, status, iterations, x, lam_x, lam_g)
