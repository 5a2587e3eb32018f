"""A fixed-size, box-constrained dense QP: a compiled exact active-set solver, proxsuite behind it.

``min_x 1/2 x^T H x + g^T x  s.t.  lb <= x <= ub`` with ``x`` of a size fixed at construction.
By default every solve runs :func:`p2popt.control.kernels.box_qp` (a primal active-set method: a few
Cholesky solves of at most ``n x n``, exact to rounding); if it does not finish (iteration cap, a
matrix that is not positive definite) the persistent proxsuite solvers take the same QP. With
``method="proxsuite"`` proxsuite solves every QP: the proxsuite solver objects are built once and
every call only updates ``H``, ``g`` and the bounds.

Measured on the controller's QPs (XHand, 12 variables, this 2-core machine): the active-set kernel
takes ~5 µs per QP including the call, proxsuite ~15 µs (pinch, 0.3 iterations on average) to ~100
µs (retarget, 7-11 iterations) from Python (``benchmarks/controller.py --qp-solver proxsuite``).
"""

from __future__ import annotations

import numpy as np
from proxsuite import proxqp

from p2popt.control.kernels import box_qp

try:  # the clip *ufunc* (np.clip is a Python wrapper costing several times more per call)
    from numpy._core.umath import clip as clip_ufunc
except ImportError:  # NumPy < 2
    from numpy.core.umath import clip as clip_ufunc

__all__ = ["ACTIVE_SET_SOLVED", "QP_METHODS", "BoxQP", "clip_ufunc"]

_SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
#: :attr:`BoxQP.status` after a solve by the active-set kernel
ACTIVE_SET_SOLVED = "ACTIVE_SET_SOLVED"
#: QP methods of :class:`BoxQP`
QP_METHODS = ("active_set", "proxsuite")


class BoxQP:
    """Persistent proxsuite dense QP with box constraints only.

    Args:
        n: number of variables.
        eps_abs: absolute primal/dual (and duality-gap) tolerance of proxsuite. The solution is clipped
            into the bounds afterwards, so the box holds exactly whatever the tolerance.
        max_iter: iteration cap; reaching it counts as a failure.
        warm_start: start each solve from the previous primal/dual solution
            (``WARM_START_WITH_PREVIOUS_RESULT``); ``False`` starts from the unconstrained minimiser
            (``EQUALITY_CONSTRAINED_INITIAL_GUESS``).
        duality_gap: also require a small duality gap before reporting success.
        rho: proximal parameter of proxsuite (``default_rho``) for the solver started from the
            unconstrained minimiser (and the fallback); ``None`` keeps proxsuite's 1e-6. A
            warm-started solver always keeps the default (see below).
        method: ``active_set`` (the compiled exact solver first, proxsuite when it does not finish)
            or ``proxsuite`` (proxsuite only).

    Measured on the controller's QPs (XHand, shipped sequence) against an exact bounded least-squares
    solution: warm-started, ``eps_abs = 1e-8`` without the gap check gave points up to 6e-3 rad off
    (a stale box multiplier kept a bound "active" that was not); with the check 7e-4 rad; at
    ``1e-10`` with the check 3e-7 rad, for about the same time (1-3 iterations in pinch mode).

    The proximal parameter matters more than the start for these strongly convex QPs: started from
    the unconstrained minimiser with ``rho = 1e-12``, the Allegro pinch QPs of the shipped sequence take
    0.2 iterations on average (18 µs median, 4e-9 rad from the exact solution) instead of 3.6 warm
    started with the default ``rho`` (49 µs). Warm started with ``rho = 1e-12`` proxsuite reported
    points up to 1e-3 rad off (the retarget QP: 0.14 rad), hence the rule above.
    """

    def __init__(
        self,
        n: int,
        eps_abs: float = 1e-10,
        max_iter: int = 200,
        warm_start: bool = True,
        duality_gap: bool = True,
        rho: float | None = None,
        method: str = "active_set",
    ) -> None:
        if method not in QP_METHODS:
            from p2popt.errors import BadInputError

            raise BadInputError(f"QP method must be one of {', '.join(QP_METHODS)}, got {method!r}")
        self.method = method
        self._active = method == "active_set"
        self._as_iter = 4 * int(n) + 20
        self._xa = np.zeros(n)
        self._xn = np.zeros(n)
        self._state = np.zeros(n, dtype=np.int64)  # the fused ticks' dtype: one compiled box_qp
        self._L = np.zeros((n, n))
        self._free = np.zeros(n, dtype=np.int64)
        #: solves the active-set kernel handed to proxsuite
        self.active_set_misses = 0
        self.n = int(n)
        self.eps_abs = float(eps_abs)
        self.warm_start = bool(warm_start)
        self.rho = None if rho is None else float(rho)
        guess = proxqp.InitialGuess
        first = guess.WARM_START_WITH_PREVIOUS_RESULT if warm_start else guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        self._qp = self._make(first, eps_abs, max_iter, duality_gap, None if warm_start else self.rho)
        # A second solver started from the unconstrained minimiser, used only when the first fails
        # (a warm start from a far-away previous tick can stall at eps 1e-10; ~1 tick in 4000 of random
        # jumps between frames).
        eqc = guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        self._fallback = self._make(eqc, eps_abs, 4 * max_iter, duality_gap, self.rho)
        # persistent views of the solvers' results (proxsuite keeps them in place; checked in _live)
        self._x, self._info = self._live(self._qp)
        self._x_fb, self._info_fb = self._live(self._fallback)
        self.status = self._info.status
        self.iterations = 0
        #: solves the fallback solver rescued; ``failures``: solves neither could do
        self.fallbacks = 0
        self.failures = 0

    def _make(self, initial_guess, eps_abs: float, max_iter: int, duality_gap: bool, rho: float | None):
        qp = proxqp.dense.QP(self.n, 0, 0, True)
        s = qp.settings
        # proxsuite 0.8.0 crashes or hangs if the initial-guess mode changes after init(): set it first.
        s.initial_guess = initial_guess
        s.eps_abs = float(eps_abs)
        s.eps_rel = 0.0
        s.max_iter = int(max_iter)
        s.verbose = False
        # Without the duality-gap check a warm start can keep a stale box multiplier and report
        # PROXQP_SOLVED for a point that violates complementarity.
        s.check_duality_gap = bool(duality_gap)
        s.eps_duality_gap_abs = float(eps_abs)
        s.eps_duality_gap_rel = 0.0
        s.compute_timings = False
        if rho is not None:
            s.default_rho = rho
        one = np.ones(self.n)
        qp.init(np.eye(self.n), np.zeros(self.n), None, None, None, None, None, -one, one)
        qp.solve()
        return qp

    @staticmethod
    def _live(qp):
        """``(x view, info)`` of a solver's results if they update in place, else ``(None, None)``."""
        x, info = qp.results.x, qp.results.info
        if x.flags.owndata:
            return None, None
        before = x.copy()
        n = x.shape[0]
        qp.update(g=np.full(n, 0.25))
        qp.solve()
        ok = not np.array_equal(x, before) and np.array_equal(x, qp.results.x) and info.iter == qp.results.info.iter
        return (x, info) if ok else (None, None)

    def solve(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, out: np.ndarray) -> bool:
        """Solve with new data; write the box-clipped solution into ``out``.

        Args:
            H: ``(n, n)`` symmetric positive-definite Hessian.
            g: ``(n,)`` linear term.
            lb: ``(n,)`` lower bounds (``lb <= ub``).
            ub: ``(n,)`` upper bounds.
            out: ``(n,)`` array receiving the solution; left untouched on failure.

        Returns:
            ``True`` when the active-set kernel finished or proxsuite reports ``PROXQP_SOLVED`` (from
            the first proxsuite solver or, failing that, from the fallback solver).
        """
        if self._active:
            it = box_qp(H, g, lb, ub, self._xa, self._xn, self._state, self._L, self._free, self._as_iter)
            if it > 0:
                self.status = ACTIVE_SET_SOLVED
                self.iterations = it
                clip_ufunc(self._xa, lb, ub, out=out)
                return True
            self.active_set_misses += 1
        qp = self._qp
        qp.update(H=H, g=g, l_box=lb, u_box=ub)
        qp.solve()
        info, x = self._info, self._x
        if info is None:
            info, x = qp.results.info, qp.results.x
        self.status = info.status
        self.iterations = info.iter
        if self.status != _SOLVED:
            fb = self._fallback
            fb.update(H=H, g=g, l_box=lb, u_box=ub)
            fb.solve()
            info, x = self._info_fb, self._x_fb
            if info is None:
                info, x = fb.results.info, fb.results.x
            self.status = info.status
            self.iterations += info.iter
            if self.status != _SOLVED:
                self.failures += 1
                return False
            self.fallbacks += 1
        clip_ufunc(x, lb, ub, out=out)  # into the box exactly (NaN passes through; the caller checks)
        return True
