"""The dense SQP solver against IPOPT on small analytic NLPs (same KKT point)."""

import casadi as ca
import numpy as np
import pytest

from p2popt.problems.settings import with_options
from p2popt.problems.sqp import SqpSettings, SqpSolver


def _ipopt(nlp, **kw):
    solver = ca.nlpsol("ref", "ipopt", nlp, {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                                             "ipopt.tol": 1e-10})
    sol = solver(**kw)
    assert solver.stats()["success"]
    return {k: np.asarray(v, dtype=float).ravel() for k, v in sol.items()}


def _tight():
    return SqpSettings(max_iter=100, tol=1e-7, constr_tol=1e-8, acceptable_iter=0)


def test_hs071_matches_ipopt():
    """Hock-Schittkowski 71: inequality + equality rows and box bounds, known optimum f* = 17.014."""
    x = ca.SX.sym("x", 4)
    f = x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]
    g = ca.vertcat(x[0] * x[1] * x[2] * x[3], ca.sumsqr(x))
    nlp = {"x": x, "f": f, "g": g}
    kw = dict(x0=[1, 5, 5, 1], lbx=[1] * 4, ubx=[5] * 4, lbg=[25, 40], ubg=[np.inf, 40])
    ref = _ipopt(nlp, **kw)
    out = SqpSolver(nlp, _tight()).solve(**kw)
    assert out.success and out.status == "Solve_Succeeded"
    np.testing.assert_allclose(out.x, ref["x"], atol=1e-6)
    np.testing.assert_allclose(out.lam_g, ref["lam_g"], atol=1e-5)
    np.testing.assert_allclose(out.lam_x, ref["lam_x"], atol=1e-5)
    assert float(ca.Function("f", [x], [f])(out.x)) == pytest.approx(17.0140173, abs=1e-6)


def test_parametric_rosenbrock_on_a_disc_matches_ipopt():
    """Rosenbrock inside a disc of parametric radius: the optimum is on the circle, multiplier > 0."""
    x, r = ca.SX.sym("x", 2), ca.SX.sym("r")
    nlp = {"x": x, "p": r, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2, "g": ca.sumsqr(x) - r**2}
    solver = SqpSolver(nlp, _tight())
    for radius in (0.5, 0.8, 2.0):
        kw = dict(x0=[0.0, 0.0], p=[radius], lbg=[-np.inf], ubg=[0.0])
        ref = _ipopt(nlp, **kw)
        out = solver.solve(**kw)
        assert out.success
        np.testing.assert_allclose(out.x, ref["x"], atol=1e-6)
        np.testing.assert_allclose(out.lam_g, ref["lam_g"], atol=1e-5)
    # radius 2 leaves the constraint inactive: the unconstrained minimum (1, 1)
    np.testing.assert_allclose(out.x, [1.0, 1.0], atol=1e-6)


def test_unbounded_rows_are_ignored_and_bounds_hold():
    """A row with both bounds infinite plays no part; an active box bound gets its multiplier."""
    x = ca.SX.sym("x", 3)
    nlp = {"x": x, "f": ca.sumsqr(x - ca.DM([1.0, -2.0, 3.0])), "g": ca.vertcat(x[0] + x[1], 1e3 * x[2] ** 3)}
    kw = dict(x0=[0, 0, 0], lbx=[-10, -1, -10], ubx=[10, 10, 2], lbg=[0.5, -np.inf], ubg=[np.inf, np.inf])
    ref = _ipopt(nlp, **kw)
    out = SqpSolver(nlp, _tight()).solve(**kw)
    assert out.success
    np.testing.assert_allclose(out.x, ref["x"], atol=1e-7)
    np.testing.assert_allclose(out.lam_x, ref["lam_x"], atol=1e-6)
    assert out.x[2] == pytest.approx(2.0) and out.lam_x[2] > 0  # upper bound active: positive multiplier (CasADi sign)
    assert np.all(out.x >= np.array(kw["lbx"]) - 1e-12) and np.all(out.x <= np.array(kw["ubx"]) + 1e-12)


def test_nonconvex_objective_reaches_a_local_minimum():
    """An indefinite Hessian at the start is convexified; the result is a KKT point as IPOPT's."""
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": x[0] ** 4 - 2 * x[0] ** 2 + x[1] ** 2 + 0.3 * x[0], "g": x[0] - x[1]}
    kw = dict(x0=[0.1, 0.0], lbg=[-1.0], ubg=[1.0])
    ref = _ipopt(nlp, **kw)
    out = SqpSolver(nlp, _tight()).solve(**kw)
    assert out.success and out.kkt < 1e-8
    np.testing.assert_allclose(out.x, ref["x"], atol=1e-6)


def test_same_input_same_output_and_iteration_cap():
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2}
    solver = SqpSolver(nlp, SqpSettings(max_iter=3, acceptable_iter=0))
    a = solver.solve(x0=[-1.2, 1.0])
    b = solver.solve(x0=[-1.2, 1.0])
    assert a.iterations == 3 and a.status == "Maximum_Iterations_Exceeded" and not a.success
    np.testing.assert_array_equal(a.x, b.x)


def test_evaluation_error_is_a_status_not_an_exception():
    x = ca.SX.sym("x")
    nlp = {"x": x, "f": ca.log(x)}  # log of a negative number: NaN objective
    out = SqpSolver(nlp).solve(x0=[-1.0])
    assert not out.success and not out.usable and out.status == "non-finite iterate"


# ---------------------------------------------------------------------- the grasp problems on the SQP path
@pytest.fixture(scope="module")
def xhand():
    from p2popt.hands import load_hand

    return load_hand("xhand")


@pytest.mark.slow
def test_precise_sqp_grasps_pass_the_same_check_and_repeat(xhand):
    """SQP grasps are judged by the unchanged FCL + real-mesh check (re-run on an IPOPT-built problem)
    and the same seed gives bit-identical grasps.
    """
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings, evaluate_grasp

    obj = load_object("m4-nut")
    sqp = PreciseGraspProblem(xhand, obj, with_options(PreciseSettings(), solver="sqp"))
    ref = PreciseGraspProblem(xhand, obj, with_options(PreciseSettings(), solver="ipopt"))  # the reference check
    assert isinstance(sqp.solver, SqpSolver) and not isinstance(ref.solver, SqpSolver)
    first = [sqp.solve_start(k, 0) for k in range(3)]
    again = [sqp.solve_start(k, 0) for k in range(3)]
    assert any(g.valid for g in first)
    for a, b in zip(first, again, strict=True):
        assert a.q == b.q and a.wrist_position == b.wrist_position and a.valid == b.valid
        T = a.world_T_wrist
        guess = ref.initial_guess(a.start, 0)
        ev = evaluate_grasp(ref, T, np.array(a.q), guess)
        assert ev.valid == a.valid and ev.reason == a.reason
        assert ev.metrics.e_precise == pytest.approx(a.metrics.e_precise, rel=1e-6, abs=1e-9)


def test_solver_choice_is_checked():
    from p2popt.errors import BadInputError
    from p2popt.problems.power import PowerSettings
    from p2popt.problems.precise import PreciseSettings

    with pytest.raises(BadInputError, match="SolverOptions.solver must be one of 'ipopt', 'sqp'"):
        with_options(PreciseSettings(), solver="snopt")
    with pytest.raises(BadInputError, match="SolverOptions.solver must be one of 'ipopt', 'sqp'"):
        with_options(PowerSettings(), solver="snopt")
    with pytest.raises(BadInputError, match="qp_solver"):
        SqpSettings(qp_solver="cplex")


@pytest.mark.slow
def test_both_paths_find_precise_grasps_on_the_same_builtins(xhand):
    """On a fixed seeded set (8 starts, seed 0) each path finds a valid precision grasp on every
    built-in small object where the other does, and the valid-start rates differ by at most 3 of 8.
    """
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings

    for name in ("m4-nut", "pen", "aa-battery", "toast", "asparagus"):
        obj = load_object(name)
        n = {}
        for solver in ("ipopt", "sqp"):
            pb = PreciseGraspProblem(xhand, obj, with_options(PreciseSettings(), solver=solver))
            n[solver] = sum(pb.solve_start(k, 0).valid for k in range(8))
        assert (n["ipopt"] > 0) == (n["sqp"] > 0), (name, n)
        assert abs(n["ipopt"] - n["sqp"]) <= 3, (name, n)


def test_gauss_newton_sqp_matches_ipopt_on_a_constrained_least_squares():
    """f = ||r||^2 with a curved residual and a disc constraint: the Gauss-Newton model reaches IPOPT's
    KKT point (a nonzero-residual problem, so the model is not the exact Hessian)."""
    from p2popt.problems.solver import NLP

    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    r = ca.vertcat(x[0] - 1.0, 10.0 * (x[1] - x[0] ** 2), 0.3 * ca.sin(3.0 * x[0]))
    nlp = NLP("ls", x, p, ca.sumsqr(r), ca.sumsqr(x) - p**2, residual=r)
    kw = dict(x0=[0.0, 0.0], p=[0.8], lbg=[-np.inf], ubg=[0.0])
    ref = _ipopt(nlp.as_dict(), **kw)
    settings = SqpSettings(max_iter=200, tol=1e-7, constr_tol=1e-8, acceptable_iter=0, hessian="gauss-newton")
    solver = SqpSolver(nlp, settings)
    assert solver.gauss_newton
    out = solver.solve(**kw)
    assert out.success
    np.testing.assert_allclose(out.x, ref["x"], atol=1e-6)
    np.testing.assert_allclose(out.lam_g, ref["lam_g"], atol=1e-5)
    # without declared residuals the option falls back to the exact Hessian
    assert not SqpSolver(nlp.as_dict(), settings).gauss_newton


def test_buffered_evaluation_equals_a_plain_call():
    from p2popt.problems.sqp import Buffered

    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    F = ca.Function("F", [x, p], [ca.sumsqr(x) * p[0], ca.densify(ca.jacobian(ca.sin(x * p[1]), x))])
    xv, pv = np.array([0.1, -0.4, 2.0]), np.array([1.5, 0.7])
    got = Buffered(F)(xv, pv)
    want = [np.asarray(v, dtype=float) for v in F(xv, pv)]
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape and np.array_equal(g, w)


def test_shift_projection_pinned_variables_and_warm_qps_reach_the_same_point():
    """The approach NLP's SQP options: the diagonal shift of the Gauss-Newton model (no eigh), variables
    with ``lbx == ubx`` left out of the QPs and DAQP warm-started from the previous active set reach
    IPOPT's KKT point of a constrained least-squares problem with a pinned variable; the pinned
    variable's bound multiplier closes stationarity."""
    from p2popt.problems.solver import NLP

    x, p = ca.SX.sym("x", 3), ca.SX.sym("p")
    r = ca.vertcat(x[0] - 1.0, 10.0 * (x[1] - x[0] ** 2), 0.3 * ca.sin(3.0 * x[0]), x[2] - 0.5 * x[1], x[2] - 2.0)
    g = ca.vertcat(ca.sumsqr(x[:2]) - p**2, x[0] + x[1] + x[2])
    nlp = NLP("ls3", x, p, ca.sumsqr(r), g, residual=r)
    kw = dict(x0=[0.0, 0.0, 0.3], p=[0.8], lbx=[-np.inf, -np.inf, 0.3], ubx=[np.inf, np.inf, 0.3],
              lbg=[-np.inf, -np.inf], ubg=[0.0, 1.0])
    ref = _ipopt(nlp.as_dict(), **kw)
    base = SqpSettings(max_iter=200, tol=1e-7, constr_tol=1e-8, acceptable_iter=0, hessian="gauss-newton")
    plain = SqpSolver(nlp, base).solve(**kw)
    fast = SqpSolver(nlp, SqpSettings(**{**base.__dict__, "projection": "shift", "eliminate_fixed": True,
                                         "warm_qp": True})).solve(**kw)
    for out in (plain, fast):
        assert out.success, out.status
        np.testing.assert_allclose(out.x, ref["x"], atol=1e-6)
        np.testing.assert_allclose(out.lam_g, ref["lam_g"], atol=1e-5)
    assert fast.x[2] == 0.3
    np.testing.assert_allclose(fast.lam_x, ref["lam_x"], atol=1e-5)
    with pytest.raises(Exception, match="projection"):
        SqpSettings(projection="cholesky")


def _hs071():
    from p2popt.problems.solver import NLP

    x, p = ca.SX.sym("x", 4), ca.SX.sym("p")
    f = x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2] * p
    g = ca.vertcat(x[0] * x[1] * x[2] * x[3], ca.sumsqr(x))
    return NLP("hs071", x, p, f, g)


def test_compiled_derivatives_equal_the_virtual_machine(tmp_path, monkeypatch):
    """The C-compiled derivative function (disk-cached by expression hash) gives the virtual machine's
    outputs bit for bit, so an SQP solve is identical; a second solver loads the cached copy without
    compiling; with no compiler the solver keeps the virtual machine.
    """
    import shutil

    from p2popt.errors import BadInputError
    from p2popt.problems import sqp as sqp_module

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path / "cache"))
    nlp = _hs071()
    kw = dict(x0=[1.0, 5.0, 5.0, 1.0], p=[1.0], lbx=[1.0] * 4, ubx=[5.0] * 4, lbg=[25.0, 40.0], ubg=[np.inf, 40.0])
    vm = SqpSolver(nlp, SqpSettings(max_iter=100))
    built = SqpSolver(nlp, SqpSettings(max_iter=100, compile="yes"))
    assert built.compiled and not vm.compiled
    libs = sorted((tmp_path / "cache" / "casadi").glob("*.so"))
    assert len(libs) == 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        args = (rng.normal(size=4), rng.normal(size=1), rng.normal(size=2))
        for a, b in zip(vm._eval_derivatives(*args), built._eval_derivatives(*args), strict=True):
            assert np.array_equal(a, b)
    a, b = vm.solve(**kw), built.solve(**kw)
    assert a.success and np.array_equal(a.x, b.x) and a.iterations == b.iterations
    mtime = libs[0].stat().st_mtime_ns
    cached = SqpSolver(nlp, SqpSettings(max_iter=100, compile="cached"))
    assert cached.compiled and libs[0].stat().st_mtime_ns == mtime
    # nothing cached and no compiler: the virtual machine
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path / "empty"))
    assert not SqpSolver(nlp, SqpSettings(compile="cached")).compiled
    monkeypatch.setattr(sqp_module.shutil, "which", lambda name: None)
    with pytest.warns(sqp_module.CompileWarning, match="no C compiler"):
        fallback = SqpSolver(nlp, SqpSettings(max_iter=100, compile="yes"))
    assert not fallback.compiled and np.array_equal(fallback.solve(**kw).x, a.x)
    with pytest.raises(BadInputError, match="compile"):
        SqpSettings(compile="always")


def test_pinned_variable_multiplier_after_an_elastic_step():
    """An inconsistent linearisation (a row only a pinned variable moves) takes the elastic step; the
    pinned variable's bound multiplier then closes the elastic QP's stationarity (its penalised cost),
    as the QP with that variable kept in (bounds ``lbx == ubx``) reports it."""
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2 + x[0] * x[1], "g": ca.sumsqr(x)}
    kw = dict(x0=[0.0, 0.5], lbx=[-3.0, 0.5], ubx=[3.0, 0.5], lbg=[1.25], ubg=[1.25])
    outs = [
        SqpSolver(nlp, SqpSettings(max_iter=1, projection="shift", eliminate_fixed=e)).solve(**kw)
        for e in (False, True)
    ]
    np.testing.assert_allclose(outs[1].x, outs[0].x, atol=1e-9)
    np.testing.assert_allclose(outs[1].lam_x, outs[0].lam_x, atol=1e-6)
    assert abs(outs[0].lam_x[1]) > 0.1


def test_elastic_limit_ends_a_call_whose_linearisations_stay_inconsistent():
    """``elastic_limit``: rows ``x0 >= 1`` and ``x0 <= -1`` are inconsistent at every iterate, so every step is
    elastic; the call ends after that many iterations as ``Inconsistent_Linearization`` (not a success),
    without the limit at ``max_iter``; a consistent problem is not affected (the same iterates)."""
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": ca.sumsqr(x - ca.DM([0.3, -0.2])), "g": ca.vertcat(x[0], x[0])}
    bad = dict(x0=[0.0, 0.0], lbg=[1.0, -np.inf], ubg=[np.inf, -1.0])
    limited = SqpSolver(nlp, SqpSettings(max_iter=20, elastic_limit=2)).solve(**bad)
    free = SqpSolver(nlp, SqpSettings(max_iter=20)).solve(**bad)
    assert (limited.status, limited.iterations, limited.success) == ("Inconsistent_Linearization", 2, False)
    assert free.status == "Maximum_Iterations_Exceeded" and free.iterations == 20
    good = dict(x0=[0.0, 0.0], lbg=[0.5, -np.inf], ubg=[np.inf, 1.0])
    a = SqpSolver(nlp, SqpSettings(max_iter=20, elastic_limit=2)).solve(**good)
    b = SqpSolver(nlp, SqpSettings(max_iter=20)).solve(**good)
    assert a.success and a.status == b.status and a.iterations == b.iterations and np.array_equal(a.x, b.x)


def test_compiled_function_bad_cache_warns_and_a_broken_copy_is_rebuilt(tmp_path):
    """A cache folder that cannot be made, and a cached library that does not load (a truncated
    write), give one-line warnings and the virtual machine (``None``); with ``build`` the broken copy
    is compiled again and then serves the same outputs."""
    import shutil

    from p2popt.problems.sqp import CompileWarning, compiled_function

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    x = ca.SX.sym("x", 2)
    F = ca.Function("tiny", [x], [ca.sin(x[0]) * x[1]])
    (tmp_path / "file").write_text("not a folder")
    with pytest.warns(CompileWarning, match="P2POPT_CACHE_DIR") as caught:
        assert compiled_function(F, cache_dir=tmp_path / "file" / "cache") is None
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    cache, other = tmp_path / "cache", tmp_path / "other"
    assert compiled_function(F, build=False, cache_dir=cache) is None  # nothing cached: quietly none
    good = compiled_function(F, cache_dir=cache)
    (built,) = cache.glob("*.so")
    other.mkdir()
    lib = other / built.name  # a broken copy (a truncated write) in a cache this process has not loaded from
    lib.write_bytes(built.read_bytes()[:100])
    with pytest.warns(CompileWarning, match="does not load"):
        assert compiled_function(F, build=False, cache_dir=other) is None
    rebuilt = compiled_function(F, cache_dir=other)
    assert rebuilt is not None and lib.stat().st_size > 100
    v = np.array([0.3, -2.0])
    assert float(rebuilt(v)) == float(good(v)) == float(F(v))


def test_compiled_function_code_generator_failure_warns(tmp_path, monkeypatch):
    """CasADi's code generator failing (e.g. a function it cannot generate) is a warning and the virtual
    machine, not an exception out of a batch's build."""
    import shutil

    from p2popt.problems import sqp as sqp_module

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")

    class Refusing:
        def __init__(self, *args, **kwargs):
            raise RuntimeError("Error in CodeGenerator: not supported")

    x = ca.SX.sym("x")
    monkeypatch.setattr(sqp_module.ca, "CodeGenerator", Refusing)
    with pytest.warns(sqp_module.CompileWarning, match="cannot generate its C code: Error in CodeGenerator"):
        assert sqp_module.compiled_function(ca.Function("f1", [x], [x**2]), cache_dir=tmp_path) is None
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.iterdir())  # no partial file, no temporary folder


def test_compiled_copies_are_keyed_on_what_changes_the_code(tmp_path, monkeypatch):
    """A constant of the expression or the Hessian model changes the derivative function: each gets its
    own cached copy, and each copy gives its own virtual machine's outputs; the same NLP built again
    loads its copy (no new file)."""
    import shutil

    from p2popt.problems.solver import NLP

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path))

    def nlp(shift: float):
        x = ca.SX.sym("x", 2)
        r = ca.vertcat(x[0] - shift, 10.0 * (x[1] - x[0] ** 2))
        return NLP("ls2", x, ca.SX(0, 1), ca.sumsqr(r), ca.vertcat(x[0] * x[1]), residual=r)

    variants = [(nlp(1.0), "exact"), (nlp(1.0), "gauss-newton"), (nlp(2.0), "exact")]
    rng = np.random.default_rng(1)
    for problem, hessian in variants:
        built = SqpSolver(problem, SqpSettings(hessian=hessian, compile="yes"))
        vm = SqpSolver(problem, SqpSettings(hessian=hessian))
        assert built.compiled
        for _ in range(5):
            args = (rng.normal(size=2), np.zeros(0), rng.normal(size=1))
            for a, b in zip(built._eval_derivatives(*args), vm._eval_derivatives(*args), strict=True):
                assert np.array_equal(a, b)
    libs = set((tmp_path / "casadi").glob("*.so"))
    assert len(libs) == 3
    again = SqpSolver(nlp(1.0), SqpSettings(hessian="gauss-newton", compile="cached"))
    assert again.compiled and set((tmp_path / "casadi").glob("*.so")) == libs


def test_compiled_copies_are_keyed_on_the_platform(tmp_path, monkeypatch):
    """A cache folder shared between machines (an NFS home, a Dask cluster) never serves a library
    built for another machine architecture or by another compiler: each gets its own copy, and the
    copy built here still loads here."""
    import os
    import platform
    import shutil

    from p2popt.problems.sqp import compiled_function

    real = shutil.which("cc") or shutil.which("gcc")
    if real is None:
        pytest.skip("no C compiler")
    x = ca.SX.sym("x", 2)
    F = ca.Function("plat", [x], [ca.cos(x[0]) + x[1] ** 3])
    cache = tmp_path / "cache"
    assert compiled_function(F, cache_dir=cache) is not None
    (here,) = cache.glob("*.so")
    assert compiled_function(F, build=False, cache_dir=cache) is not None  # same platform: the copy serves

    machine = platform.machine()
    monkeypatch.setattr(platform, "machine", lambda: "aarch64" if machine != "aarch64" else "x86_64")
    assert compiled_function(F, build=False, cache_dir=cache) is None  # another architecture: no copy
    monkeypatch.undo()

    # another compiler (a wrapper of this one, first on PATH): its own copy, built beside the first
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "cc"
    wrapper.write_text(f'#!/bin/sh\nexec "{real}" "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    assert compiled_function(F, build=False, cache_dir=cache) is None
    other = compiled_function(F, cache_dir=cache)
    assert other is not None and set(cache.glob("*.so")) - {here}
    v = np.array([0.4, -1.5])
    assert float(other(v)) == float(F(v))
