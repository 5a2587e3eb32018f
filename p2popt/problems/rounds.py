r"""The one round loop of the sequentially linearised problems (precise, power, approach).

A *round* linearises the problem at the current state (FCL witnesses, planes near the contacts),
solves the NLP inside a trust region around it, and checks the result. The loop is the same for every
problem; a problem supplies hooks (:class:`RoundHooks`):

* ``linearise(state) -> RoundInput``: ``x0``, parameters, problem bounds, row bounds and the trust
  radius per variable (``inf``: unbounded); a function of the state alone (of what the problem
  holds fixed during a start), called once per state: the retry after a rejected round starts
  from the same state and reuses its input;
* ``advance(state, x) -> state``: the state the solver's iterate stands for (re-centred rotation...);
* ``evaluate(state) -> Evaluation``: the independent check;
* ``accept(current, candidate, call) -> bool``: keep the round, or reject it (the trust region
  halves and the next round starts from the same state, or the start ends with ``stop_on_reject``; an
  accepted round doubles the region again, up to 1);
* ``refute(current, state, x) -> bool`` (optional): ``True`` only when ``accept`` is certain to reject the
  candidate of the solver's iterate ``x`` (a bound on what ``accept`` tests, found without ``advance`` and
  ``evaluate``): the round is then rejected without them (the same outcome, less work);
* ``stop(round, evaluation, call, at_trust) -> bool``: the start is done;
* ``between(state) -> state``: runs after an accepted round that did not stop (re-aim targets...);
* ``rank(evaluation) -> key`` (optional): keep the best-ranked accepted state instead of the last.

Trust region: ``lbx = max(lbx_problem, x0 - shrink r)``, ``ubx = min(ubx_problem, x0 + shrink r)``;
a round "stopped at the trust region" when some variable sits within ``1e-7`` of a trust bound that
is tighter than the problem bound (the round was cut short and the next one should go on).

The record's status is the one of the solver call that produced the kept state (a rejected round
never overwrites it); when no round was accepted it is the last call's status, prefixed
``"rejected: "`` if that call was rejected. Multipliers of the last accepted call warm-start the next
call when the solver's options ask for it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from p2popt.problems.core import Evaluation
from p2popt.problems.solver import NLPSolver, SolverCall

__all__ = ["RoundHooks", "RoundInput", "RoundLog", "RoundsOutcome", "at_trust_bound", "run_rounds", "trust_box"]

S = TypeVar("S")

#: Distance [variable units] from a trust bound counted as "on it".
ON_BOUND = 1e-7


@dataclass(frozen=True, eq=False)
class RoundInput:
    """What one round hands the solver.

    Attributes:
        x0: ``(n_x,)`` initial point (the current state).
        p: ``(n_p,)`` parameters.
        lbx: ``(n_x,)`` problem lower bounds (joint limits, workspace), before the trust region.
        ubx: ``(n_x,)`` problem upper bounds.
        lbg: ``(n_g,)`` row lower bounds (row units).
        ubg: ``(n_g,)`` row upper bounds.
        radius: ``(n_x,)`` trust radius per variable (``inf``: not in the trust region).
    """

    x0: np.ndarray
    p: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    radius: np.ndarray


@dataclass(frozen=True)
class RoundLog:
    """One round: the solver's status and iterations, whether it was accepted and cut short."""

    index: int
    status: str
    success: bool
    iterations: int
    accepted: bool
    at_trust: bool


@dataclass(frozen=True, eq=False)
class RoundsOutcome(Generic[S]):
    """Result of :func:`run_rounds`.

    Attributes:
        state: the kept state (the best-ranked or last accepted; the start state when none was).
        evaluation: its evaluation.
        status: status of the call that produced it (see the module docstring).
        success: that call converged.
        iterations: solver iterations over all rounds.
        rounds: rounds run.
        log: every round.
    """

    state: S
    evaluation: Evaluation
    status: str
    success: bool
    iterations: int
    rounds: int
    log: tuple[RoundLog, ...]


class RoundHooks(Protocol[S]):
    """The problem's side of the round loop (module docstring)."""

    def linearise(self, state: S) -> RoundInput:
        """The round's solver input at ``state`` (witnesses, planes, bounds, trust radius); the same
        for the same state (the loop calls it once per state and reuses it after a rejection).
        """
        ...

    def advance(self, state: S, x: np.ndarray) -> S:
        """The state the solver's iterate ``x`` stands for."""
        ...

    def evaluate(self, state: S) -> Evaluation:
        """The independent check of a state."""
        ...

    def stop(self, index: int, evaluation: Evaluation, call: SolverCall, at_trust: bool) -> bool:
        """Whether the start is done after accepted round ``index``."""
        ...


def trust_box(inp: RoundInput, shrink: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lbx, ubx)`` of a round: the problem bounds intersected with the trust region."""
    radius = np.where(np.isfinite(inp.radius), inp.radius * shrink, np.inf)
    return np.maximum(inp.lbx, inp.x0 - radius), np.minimum(inp.ubx, inp.x0 + radius)


def at_trust_bound(x: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, inp: RoundInput) -> bool:
    """``True`` when ``x`` sits on a trust bound tighter than the problem bound."""
    low = (np.abs(x - lbx) < ON_BOUND) & (lbx > inp.lbx)
    high = (np.abs(x - ubx) < ON_BOUND) & (ubx < inp.ubx)
    return bool(np.any(low | high))


def run_rounds(
    solver: NLPSolver,
    hooks: RoundHooks[S],
    state: S,
    rounds: int,
    accept: Callable[[Evaluation | None, Evaluation, SolverCall], bool] | None = None,
    rank: Callable[[Evaluation], Any] | None = None,
    between: Callable[[S], S] | None = None,
    evaluate_start: bool = False,
    stop_on_reject: bool = False,
    refute: Callable[[Evaluation | None, S, np.ndarray], bool] | None = None,
) -> RoundsOutcome[S]:
    """Run up to ``rounds`` rounds from ``state`` (module docstring).

    Args:
        solver: the problem's built solver.
        hooks: ``linearise``, ``advance``, ``evaluate``, ``stop``.
        state: the start state.
        rounds: maximum rounds.
        accept: round acceptance (default: every usable round is accepted); gets the current
            evaluation (``None`` unless ``evaluate_start`` or a round was accepted), the candidate's,
            and the solver call.
        rank: keep the accepted state with the smallest ``rank(evaluation)`` (default: the last).
        between: applied to the state after an accepted round that did not stop.
        evaluate_start: evaluate the start state first (``accept`` compares against it).
        stop_on_reject: a rejected round ends the start (instead of a retry in a smaller region).
        refute: with ``accept``, ``refute(current evaluation, current state, x)`` is asked before the
            candidate is made and checked; ``True`` rejects the round as ``accept`` would (it must
            only say so when ``accept`` would reject that candidate).
    """
    current, current_ev = state, (hooks.evaluate(state) if evaluate_start else None)
    kept: tuple[S, Evaluation, SolverCall] | None = None
    best_key = None
    shrink, iterations, lam = 1.0, 0, None
    last: SolverCall | None = None
    last_rejected = False
    log: list[RoundLog] = []
    inp: RoundInput | None = None  # the current state's input: a rejected round's retry reuses it
    for r in range(rounds):
        if inp is None:
            inp = hooks.linearise(current)
        lbx, ubx = trust_box(inp, shrink)
        lam_x, lam_g = lam if lam is not None else (None, None)
        call = solver.solve(inp.x0, inp.p, lbx, ubx, inp.lbg, inp.ubg, lam_x, lam_g)
        iterations += call.iterations
        last = call
        if not call.usable:
            log.append(RoundLog(r, call.status, call.success, call.iterations, False, False))
            last_rejected = False
            break
        at_trust = at_trust_bound(call.x, lbx, ubx, inp)
        refuted = accept is not None and refute is not None and refute(current_ev, current, call.x)
        if not refuted:
            candidate = hooks.advance(current, call.x)
            ev = hooks.evaluate(candidate)
        if refuted or (accept is not None and not accept(current_ev, ev, call)):
            log.append(RoundLog(r, call.status, call.success, call.iterations, False, at_trust))
            last_rejected = True
            if stop_on_reject:
                break
            shrink *= 0.5
            continue
        log.append(RoundLog(r, call.status, call.success, call.iterations, True, at_trust))
        last_rejected = False
        inp = None  # a new state
        shrink = min(1.0, 2.0 * shrink)
        current, current_ev = candidate, ev
        if call.lam_x is not None and call.lam_g is not None:
            lam = (call.lam_x, call.lam_g)
        if rank is None:
            kept = (candidate, ev, call)
        else:
            key = rank(ev)
            if best_key is None or key < best_key:
                kept, best_key = (candidate, ev, call), key
        if hooks.stop(r, ev, call, at_trust):
            break
        if between is not None:
            current = between(current)
    n_rounds = len(log)
    if kept is not None:
        st, ev, call = kept
        return RoundsOutcome(st, ev, call.status, call.success, iterations, n_rounds, tuple(log))
    ev = current_ev if current_ev is not None else hooks.evaluate(current)
    if last is None:
        status = "not run"
    else:
        status = f"rejected: {last.status}" if last_rejected else last.status
    return RoundsOutcome(current, ev, status, False, iterations, n_rounds, tuple(log))
