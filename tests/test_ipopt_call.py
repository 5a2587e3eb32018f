"""The shared IPOPT call of the problem modules."""

from __future__ import annotations

import casadi as ca
import numpy as np

from p2popt.problems.ipopt import call_ipopt, solver_stats


def _rosenbrock():
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (1 - x[0]) ** 2 + p * (x[1] - x[0] ** 2) ** 2, "g": x[0] + x[1]}
    return ca.nlpsol("s", "ipopt", nlp, {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})


def test_successful_call_returns_the_iterate_and_multipliers():
    solver = _rosenbrock()
    call = call_ipopt(solver, True, x0=[-1.0, 1.0], p=100.0, lbg=-np.inf, ubg=1.5)
    assert call.success and call.usable and call.status == "Solve_Succeeded" and call.iterations > 5
    assert call.x.shape == (2,) and abs(call.x.sum() - 1.5) < 1e-6  # on the constraint
    # x0 + x1 <= 1.5 is active at the constrained optimum, so its multiplier is non-zero
    assert call.lam_g.shape == (1,) and call.lam_x.shape == (2,) and abs(call.lam_g[0]) > 1e-6
    assert solver_stats(solver)["success"]


def test_bad_input_becomes_a_status_not_an_exception():
    call = call_ipopt(_rosenbrock(), x0=[0.0, 0.0, 0.0], p=1.0)  # wrong size
    assert not call.success and not call.usable and call.status.startswith("error: ") and call.iterations == 0


def test_iteration_cap_is_reported_with_the_iterate():
    x = ca.SX.sym("x", 2)
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2},
                       {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": 2})
    call = call_ipopt(solver, x0=[-1.2, 1.0])
    assert not call.success and call.usable and call.status == "Maximum_Iterations_Exceeded" and call.iterations == 2
