"""The SQP loop's shortcuts give the plain formulation's values: the eigen-decomposition through its
gufunc, shortened steps tried with the compiled derivative function, and compiled copies of earlier
compiler flags still served from the cache."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from p2popt.problems import sqp as sqp_module
from p2popt.problems.solver import NLP
from p2popt.problems.sqp import SqpSettings, SqpSolver

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")


def test_eigh_is_numpys_eigh():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 12, 27):
        A = rng.normal(size=(n, n))
        H = A @ A.T - 0.3 * np.eye(n)
        ev, V = sqp_module._eigh(H)
        ref = np.linalg.eigh(H)
        assert np.array_equal(ev, ref.eigenvalues) and np.array_equal(V, ref.eigenvectors)
    # LAPACK trouble (here a NaN entry) gives numpy's own outcome
    H[0, 0] = np.nan
    try:
        ref = np.linalg.eigh(H)
    except np.linalg.LinAlgError:
        with pytest.raises(np.linalg.LinAlgError):
            sqp_module._eigh(H)
    else:
        ev, V = sqp_module._eigh(H)
        assert np.array_equal(ev, ref.eigenvalues, equal_nan=True)


def test_eigh_without_numpys_private_gufunc_is_the_public_call(monkeypatch):
    """A numpy without the private ``eigh_lo`` gufunc: the public ``np.linalg.eigh`` serves."""
    monkeypatch.setattr(sqp_module, "_EIGH_LO", None)
    H = np.array([[2.0, 1.0], [1.0, 3.0]])
    ev, V = sqp_module._eigh(H)
    ref = np.linalg.eigh(H)
    assert np.array_equal(ev, ref.eigenvalues) and np.array_equal(V, ref.eigenvectors)


def test_compiled_copies_never_fuse_multiply_adds():
    """The compile flags forbid contracting ``a * b + c`` (clang does it by default): the copies are the
    virtual machine's bit for bit with any compiler."""
    assert "-ffp-contract=off" in sqp_module.COMPILE_FLAGS
    assert not any("fast-math" in f or f.startswith("-Ofast") for f in sqp_module.COMPILE_FLAGS)


def _curved_least_squares() -> NLP:
    """A Gauss-Newton NLP whose full steps overshoot (the line search shortens them)."""
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 1)
    r = ca.vertcat(10.0 * (x[1] - x[0] ** 2), 1.0 - x[0], 5.0 * (x[2] - ca.sin(3.0 * x[1])), p[0] * x[2])
    g = ca.vertcat(ca.sumsqr(x) - 4.0, x[0] - x[2])
    return NLP("curved_ls", x, p, ca.sumsqr(r), g, residual=r)


@needs_cc
def test_shortened_steps_through_the_compiled_derivatives_are_the_values_functions(tmp_path, monkeypatch):
    """A compiled Gauss-Newton solver tries shortened steps with its derivative function (f and g are
    the same expressions as the values function's): every iterate, multiplier and count equals the
    virtual machine's, which tries them with the values function."""
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path))
    nlp = _curved_least_squares()
    settings = SqpSettings(max_iter=40, hessian="gauss-newton", acceptable_iter=0, tol=1e-9, constr_tol=1e-9)
    vm = SqpSolver(nlp, settings)
    built = SqpSolver(nlp, SqpSettings(**{**settings.__dict__, "compile": "yes"}))
    assert built.compiled and not vm.compiled and built.gauss_newton
    calls = {"values": 0}
    trigger = vm._eval_values.trigger

    def counted():
        calls["values"] += 1
        trigger()

    vm._eval_values.trigger = counted
    for x0 in ([-1.2, 1.0, 0.5], [2.0, -1.0, 0.0], [0.3, 0.3, -1.5]):
        kw = dict(x0=x0, p=[0.7], lbx=[-3.0] * 3, ubx=[3.0] * 3, lbg=[-np.inf, -0.5], ubg=[0.0, 0.5])
        a, b = vm.solve(**kw), built.solve(**kw)
        assert (a.status, a.iterations) == (b.status, b.iterations)
        for u, v in ((a.x, b.x), (a.lam_x, b.lam_x), (a.lam_g, b.lam_g)):
            assert np.array_equal(u, v)
        assert a.kkt == b.kkt
    assert calls["values"] > 0  # the virtual machine did shorten steps


@needs_cc
def test_a_copy_of_earlier_flags_serves_until_one_is_compiled(tmp_path, monkeypatch):
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path))
    nlp = _curved_least_squares()
    cache = tmp_path / "casadi"
    monkeypatch.setattr(sqp_module, "COMPILE_FLAGS", sqp_module.EARLIER_COMPILE_FLAGS[0])
    assert SqpSolver(nlp, SqpSettings(compile="yes")).compiled  # a copy made by an earlier version
    monkeypatch.undo()
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path))
    older = set(cache.glob("*.so"))
    assert len(older) == 1
    assert SqpSolver(nlp, SqpSettings(compile="cached")).compiled  # served, nothing compiled
    assert set(cache.glob("*.so")) == older
    assert SqpSolver(nlp, SqpSettings(compile="yes")).compiled  # compiling makes the current flags' copy
    assert len(set(cache.glob("*.so")) - older) == 1


def test_shift_projection_is_the_plain_formula():
    """The diagonal shift (a strided view of the diagonal) gives ``H_s + floor I`` of the plain formula
    bit for bit, scaled or not: ``H_s`` symmetrised (and scaled by ``D``), ``floor`` the relative floor
    of its largest diagonal magnitude (at least the absolute one)."""
    rng = np.random.default_rng(5)
    for n in (1, 4, 27):
        solver = SqpSolver(_shift_nlp(n), SqpSettings(projection="shift"))
        for scaled in (False, True):
            A = rng.normal(size=(n, n))
            H = A @ A.T + rng.normal(scale=1e-3, size=(n, n))  # not exactly symmetric
            D = rng.uniform(0.01, 1.0, n) if scaled else None
            ref = 0.5 * (H + H.T)
            if D is not None:
                ref = D[:, None] * ref * D[None, :]
            floor = max(solver.settings.hessian_min, solver.settings.hessian_floor * float(np.abs(np.diag(ref)).max()))
            ref[np.diag_indices_from(ref)] += floor
            assert np.array_equal(solver._convexified(H, D), ref)
            assert np.array_equal(solver._convexified(np.asfortranarray(H), D), ref)
            # an exactly symmetric matrix (the Gauss-Newton product) skips the symmetrisation: the same
            # values, the matrix itself left as it was
            S = 2.0 * (A.T @ A)
            assert np.array_equal(S, S.T)
            kept = S.copy()
            for projection in ("shift", "eigen"):
                other = SqpSolver(_shift_nlp(n), SqpSettings(projection=projection))
                assert np.array_equal(other._convexified(S, D, symmetric=True), other._convexified(S, D))
                assert np.array_equal(S, kept)


def _shift_nlp(n: int) -> NLP:
    x = ca.SX.sym("x", n)
    return NLP("shift", x, ca.SX(0, 1), ca.sumsqr(x), ca.SX(0, 1), residual=x)
