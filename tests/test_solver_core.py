"""The shared solver core: settings parts, the options builder, the solver protocol, the round loop,
and the fixes found in a read-through (each with the case that showed it)."""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import casadi as ca
import numpy as np
import pytest
import trimesh

from p2popt.errors import BadInputError
from p2popt.problems.core import Evaluation
from p2popt.problems.ipopt import ipopt_options
from p2popt.problems.rounds import RoundInput, run_rounds
from p2popt.problems.settings import Margins, SolverOptions, SurfaceModel, TrustRegion, settings_from_dict, with_options
from p2popt.problems.solver import NLP, NLPSolver, SolverCall, make_solver


# ---------------------------------------------------------------------- settings
@pytest.mark.parametrize(
    ("cls", "field", "value", "text"),
    [
        (SolverOptions, "max_iter", 0, r"SolverOptions.max_iter must be an integer >= 1, got 0"),
        (SolverOptions, "hessian", "newton", r"SolverOptions.hessian must be one of 'exact', 'limited-memory'"),
        (SolverOptions, "constr_viol_tol", -1.0, r"SolverOptions.constr_viol_tol must be a finite number in \(0"),
        (SolverOptions, "solver", "snopt", r"SolverOptions.solver must be one of 'ipopt', 'sqp'"),
        (TrustRegion, "translation", float("nan"), r"TrustRegion.translation must be a finite number in \(0, 1\] m"),
        (TrustRegion, "joint", 0.0, r"TrustRegion.joint .* rad"),
        (Margins, "activation", 0.0, r"Margins.activation"),
        (Margins, "object", 0.5, r"Margins.object must be a finite number in \[-0.01, 0.01\] m"),
        (SurfaceModel, "max_planes", 0, r"SurfaceModel.max_planes"),
    ],
)
def test_every_part_checks_its_fields_naming_the_range(cls, field, value, text):
    with pytest.raises(BadInputError, match=text):
        cls(**{field: value})


def test_problem_settings_check_every_field():
    from p2popt.problems.approach_settings import ApproachSettings
    from p2popt.problems.plane_records import PlaneSettings
    from p2popt.problems.power import PowerSettings
    from p2popt.problems.precise import PreciseSettings

    for cls in (PreciseSettings, PowerSettings, ApproachSettings, PlaneSettings):
        default = cls()
        for f, value in asdict(default).items():
            if isinstance(value, dict):  # a part: checked by its own class
                continue
            bad = "not a value" if not isinstance(value, str) else 12345
            with pytest.raises(BadInputError, match=f"{cls.__name__}.{f}"):
                replace(default, **{f: bad})


def test_with_options_routes_names_into_parts_and_round_trips():
    from p2popt.problems.precise import PreciseSettings

    s = with_options(PreciseSettings(), max_iter=7, hessian="limited-memory", rounds=2, activation=0.01)
    assert (s.solver.max_iter, s.solver.hessian, s.rounds, s.margins.activation) == (7, "limited-memory", 2, 0.01)
    assert s.solver.acceptable_tol == PreciseSettings().solver.acceptable_tol  # the rest stays the problem's
    assert settings_from_dict(PreciseSettings, asdict(s)) == s
    with pytest.raises(BadInputError, match="unknown PreciseSettings options nope"):
        with_options(PreciseSettings(), nope=1)
    with pytest.raises(BadInputError, match="unknown PreciseSettings fields"):
        settings_from_dict(PreciseSettings, {"nope": 1})


def test_options_builder_converts_metre_tolerances_by_the_row_unit():
    o = SolverOptions(constr_viol_tol=1e-4, acceptable_constr_viol_tol=2e-4, warm_start=True)
    metres = ipopt_options(o, 1.0)
    millimetres = ipopt_options(o, 1000.0)
    assert metres["ipopt.constr_viol_tol"] == 1e-4 and millimetres["ipopt.constr_viol_tol"] == pytest.approx(0.1)
    assert millimetres["ipopt.acceptable_constr_viol_tol"] == pytest.approx(0.2)
    assert "ipopt.warm_start_init_point" not in metres
    assert ipopt_options(o, warm=True)["ipopt.warm_start_init_point"] == "yes"


@pytest.mark.slow
def test_every_problem_declares_its_row_unit_and_tolerances_mean_metres(hands):
    """One tolerance is one length: each NLP declares its rows' unit (precise metres, power millimetres,
    chosen for IPOPT's conditioning) and the options builder converts the metre tolerances with it."""
    from p2popt.objects import load_object
    from p2popt.problems.power import PowerGraspProblem
    from p2popt.problems.precise import PreciseGraspProblem

    hand, obj = hands("xhand"), load_object("sphere-30mm")
    units = {}
    for pb in (PreciseGraspProblem(hand, obj), PowerGraspProblem(hand, obj)):
        assert isinstance(pb.solver, NLPSolver)
        opts = ipopt_options(pb.settings.solver, pb.nlp.row_unit)
        assert opts["ipopt.constr_viol_tol"] / pb.nlp.row_unit == pytest.approx(pb.settings.solver.constr_viol_tol)
        units[pb.name] = pb.nlp.row_unit
    assert units == {"precise": 1.0, "power": 1000.0}


# ---------------------------------------------------------------------- solver and rounds
def _quadratic():
    """``min (x - p)^2`` s.t. ``x >= 0`` (one row)."""
    x, p = ca.SX.sym("x"), ca.SX.sym("p")
    return NLP("q", x, p, (x - p) ** 2, x)


def test_solver_protocol_and_success_rule():
    solver = make_solver(_quadratic(), SolverOptions())
    call = solver.solve(np.array([1.0]), np.array([3.0]), [-10.0], [10.0], [0.0], [np.inf])
    assert isinstance(call, SolverCall) and call.success and call.status == "Solve_Succeeded"
    assert call.x == pytest.approx([3.0], abs=1e-6)
    capped = make_solver(_quadratic(), SolverOptions(max_iter=1, tol=1e-12, acceptable_iter=0))
    call = capped.solve(np.array([1.0]), np.array([3.0]), [-10.0], [10.0], [0.0], [np.inf])
    assert not call.success and call.usable and call.status == "Maximum_Iterations_Exceeded"
    # the SQP backend answers the same protocol with the same minimiser, and a bound that binds
    sqp = make_solver(_quadratic(), SolverOptions(solver="sqp"))
    call = sqp.solve(np.array([1.0]), np.array([3.0]), [-10.0], [10.0], [0.0], [np.inf])
    assert call.success and call.status == "Solve_Succeeded" and call.x == pytest.approx([3.0], abs=1e-6)
    call = sqp.solve(np.array([1.0]), np.array([-2.0]), [-10.0], [10.0], [0.0], [np.inf])
    assert call.success and call.x == pytest.approx([0.0], abs=1e-6)


class _Walk:
    """A 1-D round problem on the real solver: each round moves x toward p inside the trust region."""

    def __init__(self, target: float, reject: set[int]):
        self.target, self.reject, self.linearised = target, reject, []

    def linearise(self, x):
        self.linearised.append(x)
        return RoundInput(np.array([x]), np.array([self.target]), np.array([-10.0]), np.array([10.0]),
                          np.array([-np.inf]), np.array([np.inf]), np.array([1.0]))

    def advance(self, x, new):
        return float(new[0])

    def evaluate(self, x):
        return Evaluation(abs(x - self.target) < 1e-6, metrics=x)

    def stop(self, index, ev, call, at_trust):
        return ev.valid


def test_round_loop_rejection_halves_the_trust_region_and_keeps_the_accepted_status():
    """A rejected round (power's rule) never overwrites the record's status, and the trust region
    halves for the next round and doubles again after an accepted one; the retry starts from the
    same state with the input linearised there once."""
    solver = make_solver(_quadratic(), SolverOptions())
    hooks = _Walk(5.0, reject={1})
    seen = []

    def accept(current, candidate, call):
        seen.append(candidate.metrics)
        return len(seen) - 1 not in hooks.reject

    out = run_rounds(solver, hooks, 0.0, 10, accept=accept)
    assert [r.accepted for r in out.log][:3] == [True, False, True]
    # round 0 moved 1 (trust radius 1), round 1 (rejected) 1 from there, round 2 only 0.5
    assert seen[0] == pytest.approx(1.0, abs=1e-6) and seen[1] == pytest.approx(2.0, abs=1e-6)
    assert seen[2] == pytest.approx(1.5, abs=1e-6)
    assert hooks.linearised[:3] == pytest.approx([0.0, 1.0, 1.5], abs=1e-6)  # once per state
    assert out.evaluation.valid and out.state == pytest.approx(5.0, abs=1e-6)
    assert out.status == out.log[-1].status and out.rounds == len(out.log)
    # nothing accepted: the start is kept and the status says the last round was rejected
    none = run_rounds(solver, _Walk(5.0, set()), 0.0, 2, accept=lambda c, n, call: False)
    assert none.state == 0.0 and none.status.startswith("rejected: ") and not none.success


def test_round_loop_refuted_round_is_rejected_without_advance_or_check():
    """A round the refute hook rejects is logged as rejected, skips advance and evaluate, halves the trust
    region like a rejection by accept and retries from the same state."""
    solver = make_solver(_quadratic(), SolverOptions())
    hooks = _Walk(5.0, reject=set())
    advanced, refuted = [], []
    advance = hooks.advance
    hooks.advance = lambda x, new: advanced.append(float(new[0])) or advance(x, new)

    def refute(current, state, x):
        refuted.append(float(x[0]))
        return len(refuted) == 2  # the second round's candidate

    out = run_rounds(solver, hooks, 0.0, 10, accept=lambda c, n, call: True, refute=refute)
    assert [r.accepted for r in out.log][:3] == [True, False, True]
    assert refuted[1] == pytest.approx(2.0, abs=1e-6) and refuted[2] == pytest.approx(1.5, abs=1e-6)
    assert 2.0 not in [pytest.approx(a, abs=1e-6) for a in advanced]  # never advanced to the refuted point
    assert hooks.linearised[:3] == pytest.approx([0.0, 1.0, 1.5], abs=1e-6)
    assert out.evaluation.valid and out.state == pytest.approx(5.0, abs=1e-6)
    # without accept there is nothing to refute: the hook is not asked
    asked = []
    run_rounds(solver, _Walk(5.0, set()), 0.0, 3, refute=lambda c, s, x: asked.append(x) or True)
    assert asked == []


def test_round_loop_keeps_the_best_ranked_state():
    solver = make_solver(_quadratic(), SolverOptions())
    out = run_rounds(solver, _Walk(3.0, set()), 0.0, 2, rank=lambda ev: -ev.metrics)  # prefers large x
    assert out.rounds == 2 and out.state == pytest.approx(2.0, abs=1e-6)


# ---------------------------------------------------------------------- read-through fixes
def test_touching_contact_normal_is_the_face_normal_not_the_centre_line(hands):
    """At zero distance FCL's witness points coincide; the normal used for Q1 and the witness rows must be
    the object's face normal at the contact, not the line between bounding-sphere centres."""
    from p2popt.collision import CollisionWorld

    hand = hands("xhand")
    q = hand.posture("open")
    frames = hand.frame_poses(np.eye(4), q)
    sh = hand.shapes[0]
    T = frames[sh.frame_id] @ sh.link_T_shape
    V = sh.vertices @ T[:3, :3].T + T[:3, 3]
    low = V[np.argmin(V[:, 2])]
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.apply_translation([low[0] + 0.03, low[1], V[:, 2].min() - 0.05])  # top face touches, centres offset
    world = CollisionWorld(hand, [(np.asarray(box.vertices), np.asarray(box.faces))])
    world.set_configuration(np.eye(4), q)
    (w,) = world.witnesses(shapes=[0], table=False, self_collision=False)
    assert abs(w.distance) <= 1e-6
    np.testing.assert_allclose(w.normal, [0.0, 0.0, 1.0], atol=1e-9)


def test_power_ranking_puts_records_without_an_energy_last():
    from p2popt.problems.power import _rank
    from p2popt.results import Grasp, GraspMetrics

    def grasp(start, e):
        m = GraspMetrics(e, 0.0, 0.0, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.1, 0.1)
        return Grasp(start, True, "", True, "ok", (0, 0, 0), (1, 0, 0, 0), (), (), m, 0.0, 1, 1)

    ordered = sorted([grasp(0, math.nan), grasp(1, 2.0), grasp(2, 1.0)], key=_rank)
    assert [g.start for g in ordered] == [2, 1, 0]


def test_nan_metrics_survive_a_save_and_load(tmp_path):
    """NaN is written as JSON null and must come back as NaN in float fields, not None."""
    from p2popt.results import Contact, Grasp, GraspMetrics, SolveResult

    m = GraspMetrics(math.nan, 0.1, 0.0, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.2, None)
    c = Contact("thumb", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.nan)
    g = Grasp(0, False, "x", False, "s", (0, 0, 0), (1, 0, 0, 0), (0.0,), (c,), m, 0.1, 1, 1)
    res = SolveResult("power", "xhand", "xhand", ("j",), {"name": "o"}, 0, {}, (g,), "0")
    back = SolveResult.load(res.save(tmp_path / "r.json")).grasps[0]
    for name in ("e_precise", "antipodal_angle_thumb", "antipodal_angle_index", "normals_angle"):
        value = getattr(back.metrics, name)
        assert isinstance(value, float) and math.isnan(value), name
    assert back.metrics.q1 == 0.2 and back.metrics.sigma_min is None
    assert math.isnan(back.contacts[0].distance)


@pytest.mark.slow
def test_batch_jobs_keep_the_warnings_of_their_inputs(tmp_path):
    """A non-watertight mesh warns once in check_inputs and in the job's result and manifest line."""
    from p2popt.batch import check_inputs, plan, run_batch
    from p2popt.objects import make_builtin

    box = make_builtin("cube-20mm")
    path = tmp_path / "open_box.obj"
    trimesh.Trimesh(box.vertices, box.faces[:-1], process=False).export(path)
    jobs = plan("precise", ["xhand"], [str(path)], [0], starts=1, trajectories=False, settings={"rounds": 1})
    notes = check_inputs(jobs)
    assert len(notes) == 1 and "not watertight" in notes[0] and str(path) in notes[0]
    (outcome,) = run_batch(jobs, tmp_path / "out").outcomes
    assert outcome.status in ("solved", "no-solution"), outcome.message
    assert any("not watertight" in w for w in outcome.warnings)
    from p2popt.results import SolveResult

    assert any("not watertight" in w for w in SolveResult.load(outcome.path).extra["warnings"])


def test_cover_boolean_failure_is_reported_with_its_reason():
    from p2popt.cli.design import cover_line
    from p2popt.design.covers import _printable

    small = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    big = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    part, why = _printable(small, big, 0.0)  # the fingertip swallows the cover: nothing to print
    assert part is None and why
    line = cover_line("thumb", {"stl_mm": "a.stl", "stl_m": "b.stl", "stl_print_mm": None, "print_error": why})
    assert "None" not in line and why in line


@pytest.mark.slow
def test_fork_workers_run_native_thread_pools_single_threaded():
    from p2popt.parallel import fork_map

    out = dict(fork_map(_blas_threads, None, [0, 1], workers=2))
    assert out == {0: 1, 1: 1}


def test_fork_each_returns_every_result_and_reports_failures():
    """`parallel.fork_each`: every item's result (unordered) from children that inherit the state, one
    BLAS thread each, `meanwhile` run here while they work; a task that raises, or a child that dies,
    raises here instead of losing results."""
    import os
    import signal

    from p2popt.parallel import fork_each

    seen = []
    out = dict(fork_each(_scaled, 3, range(40), workers=2, meanwhile=lambda: seen.append(os.getpid())))
    assert out == {i: 3 * i for i in range(40)} and seen == [os.getpid()]
    assert dict(fork_each(_blas_threads, None, [0, 1], workers=2)) == {0: 1, 1: 1}
    with pytest.raises(RuntimeError, match="ValueError: item 5"):
        list(fork_each(_scaled, "raise", range(8), workers=2))
    with pytest.raises(RuntimeError, match="died"):
        list(fork_each(_scaled, signal.SIGKILL, range(8), workers=2))


def _scaled(state, item):
    import os

    if state == "raise" and item == 5:
        raise ValueError("item 5")
    if not isinstance(state, str) and state > 3 and item == 2:  # a signal number: the child kills itself
        os.kill(os.getpid(), state)
    return state * item


def _blas_threads(_state, _item) -> int:
    from threadpoolctl import threadpool_info

    pools = [p for p in threadpool_info() if p.get("user_api") == "blas"]
    return max((p["num_threads"] for p in pools), default=1)


def test_power_starts_are_the_same_in_the_cli_and_the_api():
    import inspect

    from p2popt.cli.solve import solve_power_cmd, solve_precise_cmd
    from p2popt.problems import get_problem
    from p2popt.problems.power import PowerGraspProblem
    from p2popt.problems.precise import PreciseGraspProblem

    cases = ((solve_power_cmd, PowerGraspProblem, "power"), (solve_precise_cmd, PreciseGraspProblem, "precise"))
    for cmd, cls, name in cases:
        default = next(p.default for p in cmd.params if p.name == "starts")
        assert default == get_problem(name).default_starts == inspect.signature(cls.solve).parameters["starts"].default


@pytest.mark.slow
def test_every_registered_problem_implements_the_protocol(hands):
    """Build once; ``solve_start`` gives a frozen record; ``evaluate`` a frozen ``Evaluation``."""
    import dataclasses

    from p2popt.objects import load_object
    from p2popt.problems import REGISTRY
    from p2popt.problems.core import Problem
    from p2popt.problems.trajectories import approach_problem_for
    from p2popt.results import pose_matrix

    hand, obj = hands("xhand"), load_object("cylinder-10x60mm")
    checked = {}
    for name in ("precise", "power", "plane", "approach"):
        spec = REGISTRY[name]
        settings = spec.settings_class()()
        if name == "precise":
            pb = spec.build(hand, obj, settings=with_options(settings, rounds=1))
            grasp = record = pb.solve_start(0, 0)
            ev = pb.evaluate(record.world_T_wrist, np.asarray(record.q), pb.initial_guess(0, 0))
        elif name == "power":
            pb = spec.build(hand, obj, settings=with_options(settings, rounds=1))
            record = pb.solve_start(0, 0)
            ev = pb.evaluate(record.world_T_wrist, np.asarray(record.q))
        elif name == "plane":
            pb = spec.build(hand, settings=with_options(settings, max_iter=30))
            record = pb.solve_start(0, 0)
            ev = pb.evaluate(pb.core_of(record.normal, record.point, record.q))
        else:
            pb = approach_problem_for("precise", hand, obj, with_options(settings, rounds=1))
            record = pb.solve_start(grasp)
            traj = record.trajectory
            poses = [pose_matrix(p, w) for p, w in zip(traj.wrist_position, traj.wrist_quaternion_wxyz, strict=True)]
            ev = pb.evaluate(poses, np.array(traj.q), np.array(traj.t), record.tracked)
        assert isinstance(pb, Problem) and pb.name == name and pb.settings is not None
        assert dataclasses.is_dataclass(record) and type(record).__dataclass_params__.frozen
        assert isinstance(ev, Evaluation) and type(ev).__dataclass_params__.frozen
        checked[name] = ev.valid
    assert set(checked) == {"precise", "power", "plane", "approach"}


def test_workers_are_forked_on_linux_only(monkeypatch):
    """Forked workers inherit the parent's builds on Linux; macOS (fork offered, not fork-safe) and
    Windows keep their default start method."""
    from p2popt import parallel

    monkeypatch.setattr(parallel.sys, "platform", "linux")
    assert parallel.can_fork() == ("fork" in parallel.mp.get_all_start_methods())
    for platform in ("darwin", "win32"):
        monkeypatch.setattr(parallel.sys, "platform", platform)
        assert not parallel.can_fork()
