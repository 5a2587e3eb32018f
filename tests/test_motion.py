"""First derivatives by the chain rule (p2popt.problems.motion, the smooth distance's closed-form
Jacobian) against CasADi's automatic differentiation of the same expressions."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.problems.power import PowerGraspProblem, PowerSettings
from p2popt.problems.rotation import cayley_np
from p2popt.surface import local_sdf_expr, local_sdf_jacobian_expr


def _relative_error(a, b) -> float:
    a, b = np.asarray(ca.densify(ca.DM(a))), np.asarray(ca.densify(ca.DM(b)))
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("K", [1, 6, 48])
def test_the_smooth_distances_closed_form_jacobian_is_automatic_differentiations(K: int) -> None:
    """``(phi, c)`` are :func:`local_sdf_expr`'s bit for bit and their Jacobian equals AD's to round-off,
    on faces, near edges (the blend) and outside, with the padding planes a metre away."""
    rng = np.random.default_rng(K)
    x, A, b = ca.SX.sym("x", 3), ca.SX.sym("A", K, 3), ca.SX.sym("b", K)
    k = 10000.0
    phi, c, J = local_sdf_jacobian_expr(x, A, b, k)
    phi0, c0 = local_sdf_expr(x, A, b, k)
    ad = ca.Function("ad", [x, A, b], [phi0, c0, ca.jacobian(ca.vertcat(phi0, c0), x)])
    mine = ca.Function("mine", [x, A, b], [phi, c, J])
    normals = rng.normal(size=(K, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.full(K, 0.02)
    offsets[K // 2 :] += 1.0 if K > 2 else 0.0  # padding rows: zero weight
    for scale in (0.005, 0.02, 0.03):
        for _ in range(20):
            x0 = rng.normal(size=3)
            x0 *= scale / np.linalg.norm(x0)
            got, ref = mine(x0, normals, offsets), ad(x0, normals, offsets)
            assert float(got[0]) == float(ref[0]) and np.array_equal(np.asarray(got[1]), np.asarray(ref[1]))
            # the Hessian's terms are k = 1e4 times the result near an edge: round-off ~1e4 eps there
            assert _relative_error(got[2], ref[2]) < 1e-10


@pytest.mark.parametrize(
    ("obj", "face_rows"),
    [("cube-40mm", 0), ("cube-40mm", 8), pytest.param("sphere-60mm", 0, marks=pytest.mark.slow)],
)
def test_the_power_nlps_derivatives_are_automatic_differentiations_with_fewer_operations(
    obj: str, face_rows: int
) -> None:
    """The power NLP's given ``grad_f``, ``jac_g`` and ``jac_residual`` (the chain rule through the frames'
    motion; with the palm's face rows too) equal CasADi's AD of its ``f``, ``g`` and ``residual`` to round-off
    at random configurations, wrist rotations and parameters, and the SQP's derivative function is less than
    half as large."""
    settings = PowerSettings(derivatives="chain", palm_face_rows=face_rows)
    problem = PowerGraspProblem(load_hand("allegro"), load_object(obj), settings)
    assert problem.witness_rows.n_face == face_rows
    nlp, solver = problem.nlp, problem.solver
    x, p = nlp.x, nlp.p
    given = nlp.derivatives
    assert given is not None and nlp.derivatives_form
    mine = ca.Function("mine", [x, p], [given["grad_f"], given["jac_g"], given["jac_residual"]])
    grad, jac, jac_r = ca.gradient(nlp.f, x), ca.jacobian(nlp.g, x), ca.jacobian(nlp.residual, x)
    ref = ca.Function("ref", [x, p], [grad, jac, jac_r])
    rng = np.random.default_rng(1)
    for _ in range(10):
        x0 = np.concatenate([problem.origin + rng.normal(scale=0.05, size=3), rng.normal(scale=0.5, size=3),
                             rng.uniform(problem.q_lower, problem.q_upper), rng.uniform(0, 1, problem.n_contacts)])
        p0 = rng.normal(size=p.numel())
        p0[:9] = cayley_np(rng.normal(size=3)).ravel(order="F")  # R0, a rotation
        for a, b in zip(mine(x0, p0), ref(x0, p0), strict=True):
            assert _relative_error(a, b) < 1e-10  # the smooth distance's k = 1e4 (see above)
    lam = ca.SX.sym("lam", nlp.n_g)
    ad = ca.Function("ad", [x, p, lam], [nlp.f, grad, nlp.g, ca.densify(jac), ca.densify(jac_r)])
    assert solver.derivatives.n_instructions() < 0.5 * ad.n_instructions()


def test_automatic_differentiation_is_the_default_and_a_bad_choice_is_refused() -> None:
    """The default builds no given derivatives (the SQP differentiates, as before); an unknown choice is
    a one-line error naming the valid ones."""
    from p2popt.errors import BadInputError

    assert PowerSettings().derivatives == "ad"
    problem = PowerGraspProblem(load_hand("allegro"), load_object("cube-40mm"))
    assert problem.nlp.derivatives is None
    with pytest.raises(BadInputError, match="'ad', 'chain'"):
        PowerSettings(derivatives="numeric")
