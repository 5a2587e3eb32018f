"""Small validated settings parts shared by the problems (SI units: metres, radians).

Every problem's settings are composed of these parts plus its own fields; every field is checked in
``__post_init__`` and a bad value raises :class:`~p2popt.errors.BadInputError` naming the field and
its valid range. The checks are plain functions so that problem settings use the same messages.

* :class:`SolverOptions`: the NLP solver and its tolerances (constraint tolerances in metres);
* :class:`TrustRegion`: per-round bounds of the wrist translation [m], the Cayley vector [-] and
  every joint [rad];
* :class:`Margins`: lower bounds of the linearised distances [m] and the witness activation distance;
* :class:`SurfaceModel`: the smooth signed-distance model of the object around the contacts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any

from p2popt.errors import BadInputError
from p2popt.surface import DEFAULT_SHARPNESS

__all__ = [
    "Margins",
    "SolverOptions",
    "SurfaceModel",
    "TrustRegion",
    "check_choice",
    "check_int",
    "check_number",
    "settings_from_dict",
    "with_options",
]

#: Solver names :class:`SolverOptions` accepts (each registered in :mod:`p2popt.problems.solver`).
SOLVER_NAMES = ("ipopt", "sqp")


def _where(owner: str, name: str) -> str:
    return f"{owner}.{name}" if owner else name


def check_number(
    owner: str,
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> None:
    """Raise :class:`BadInputError` unless ``value`` is a finite number in the given interval."""
    lo_b, hi_b = "(" if low_open else "[", ")" if high_open else "]"
    rng = f"{lo_b}{low:g}, {high:g}{hi_b}{' ' + unit if unit else ''}"
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        raise BadInputError(f"{_where(owner, name)} must be a finite number in {rng}, got {value!r}")


def check_int(owner: str, name: str, value: Any, low: int = 0, high: int | None = None) -> None:
    """Raise :class:`BadInputError` unless ``value`` is an integer in ``[low, high]``."""
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= low and (high is None or value <= high)
    if not ok:
        rng = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise BadInputError(f"{_where(owner, name)} must be an integer {rng}, got {value!r}")


def check_choice(owner: str, name: str, value: Any, choices: Iterable[Any]) -> None:
    """Raise :class:`BadInputError` unless ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise BadInputError(f"{_where(owner, name)} must be one of {', '.join(map(repr, choices))}, got {value!r}")


def check_bool(owner: str, name: str, value: Any) -> None:
    """Raise :class:`BadInputError` unless ``value`` is a bool."""
    if not isinstance(value, bool):
        raise BadInputError(f"{_where(owner, name)} must be true or false, got {value!r}")


@dataclass(frozen=True)
class SolverOptions:
    """The NLP solver of a problem and its options.

    Constraint tolerances are in metres whatever the rows' unit: the solver builder converts them
    with the NLP's row unit (the witness and contact rows are millimetres, see
    :mod:`p2popt.problems.witness`), so one value means the same length in every problem.

    Attributes:
        solver: backend name (``ipopt``; ``sqp`` once its module is installed).
        max_iter: iterations per call.
        tol: IPOPT ``tol`` (scaled NLP error).
        acceptable_tol: IPOPT ``acceptable_tol``.
        acceptable_iter: consecutive acceptable iterations that stop IPOPT (its early-stop rule).
        acceptable_obj_change_tol: relative objective change counted as stalled (``None``: IPOPT's 1e20).
        constr_viol_tol: largest constraint violation of a converged point [m].
        acceptable_constr_viol_tol: largest constraint violation of an acceptable point [m].
        hessian: ``exact`` or ``limited-memory`` (L-BFGS).
        mu_strategy: IPOPT barrier update, ``adaptive`` or ``monotone``.
        scaling: IPOPT ``nlp_scaling_method``: ``gradient-based`` or ``none``.
        linear_solver_scaling: MUMPS' own scalings (off saves a third of an iteration on small,
            well-scaled systems).
        warm_start: calls after the first start from the previous primal-dual point.
        warm_mu_init: initial barrier parameter of warm-started calls.
        warm_bound_push: IPOPT's warm-start bound / multiplier / slack pushes.
        stall_tol: SQP only: a call also ends (as converged) once the merit moved by less than this
            fraction of itself in ``stall_iter`` iterations in a row (0: never).
        stall_iter: SQP only: see ``stall_tol``.
        sqp_max_iter: SQP only: iterations per call (``None``: ``max_iter``, as IPOPT's).
        sqp_hessian: SQP only: ``exact`` (the Lagrangian's Hessian, eigenvalues clipped) or
            ``gauss-newton`` (``2 J_r^T J_r`` of the NLP's residuals ``f = ||r||^2``, the rows'
            curvature left out; needs an NLP that declares residuals).
        sqp_scale_variables: SQP only: the QP in variables scaled to half their box width (the
            round's trust region), so the Hessian's eigenvalue floor is relative to the box.
        sqp_projection: SQP only: how the QP Hessian is made positive definite, ``eigen``
            (eigenvalues clipped) or ``shift`` (plus the floor times the identity, no eigendecomposition;
            for the positive semi-definite Gauss-Newton model), see ``SqpSettings.projection``.
        sqp_compile: SQP only: evaluate the derivative function through a C-compiled copy cached
            on disk (:func:`p2popt.problems.sqp.compiled_function`; same outputs as CasADi's
            virtual machine): ``no``, ``cached`` (a copy already in the cache, else the virtual
            machine) or ``yes`` (compile when missing: seconds, once per expression).
        print_level: IPOPT verbosity (0 silent).
    """

    solver: str = "ipopt"
    max_iter: int = 100
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    acceptable_iter: int = 5
    acceptable_obj_change_tol: float | None = None
    constr_viol_tol: float = 1e-7
    acceptable_constr_viol_tol: float = 1e-5
    hessian: str = "exact"
    mu_strategy: str = "adaptive"
    scaling: str = "gradient-based"
    linear_solver_scaling: bool = True
    warm_start: bool = False
    warm_mu_init: float = 1e-4
    warm_bound_push: float = 1e-6
    stall_tol: float = 0.0
    stall_iter: int = 0
    sqp_max_iter: int | None = None
    sqp_hessian: str = "exact"
    sqp_scale_variables: bool = False
    sqp_projection: str = "eigen"
    sqp_compile: str = "no"
    print_level: int = 0

    def __post_init__(self) -> None:
        o = "SolverOptions"
        check_choice(o, "solver", self.solver, SOLVER_NAMES)
        check_int(o, "max_iter", self.max_iter, 1)
        check_number(o, "tol", self.tol, 0.0, 1.0, low_open=True)
        check_number(o, "acceptable_tol", self.acceptable_tol, 0.0, low_open=True)
        check_int(o, "acceptable_iter", self.acceptable_iter, 0)
        if self.acceptable_obj_change_tol is not None:
            check_number(o, "acceptable_obj_change_tol", self.acceptable_obj_change_tol, 0.0, low_open=True)
        check_number(o, "constr_viol_tol", self.constr_viol_tol, 0.0, 0.1, low_open=True, unit="m")
        check_number(
            o, "acceptable_constr_viol_tol", self.acceptable_constr_viol_tol, 0.0, 1.0, low_open=True, unit="m"
        )
        check_choice(o, "hessian", self.hessian, ("exact", "limited-memory"))
        check_choice(o, "mu_strategy", self.mu_strategy, ("adaptive", "monotone"))
        check_choice(o, "scaling", self.scaling, ("gradient-based", "none"))
        check_bool(o, "linear_solver_scaling", self.linear_solver_scaling)
        check_bool(o, "warm_start", self.warm_start)
        check_number(o, "warm_mu_init", self.warm_mu_init, 0.0, 1.0, low_open=True)
        check_number(o, "warm_bound_push", self.warm_bound_push, 0.0, 1.0, low_open=True)
        check_number(o, "stall_tol", self.stall_tol, 0.0, 1.0)
        check_int(o, "stall_iter", self.stall_iter, 0)
        if self.sqp_max_iter is not None:
            check_int(o, "sqp_max_iter", self.sqp_max_iter, 1)
        check_choice(o, "sqp_hessian", self.sqp_hessian, ("exact", "gauss-newton"))
        if not isinstance(self.sqp_scale_variables, bool):
            raise BadInputError(f"{o}.sqp_scale_variables must be true or false, got {self.sqp_scale_variables!r}")
        check_choice(o, "sqp_compile", self.sqp_compile, ("no", "cached", "yes"))
        check_choice(o, "sqp_projection", self.sqp_projection, ("eigen", "shift"))
        check_int(o, "print_level", self.print_level, 0, 12)


@dataclass(frozen=True)
class TrustRegion:
    """Per-round trust region of the wrist and joint variables (TrajOpt-style: the witness
    linearisation only holds near the round's start).

    Attributes:
        translation: bound on the wrist position change per round [m].
        rotation: bound on each Cayley-vector component per round (``tan`` of half the angle).
        joint: bound on each joint's change per round [rad].
    """

    translation: float = 5e-3
    rotation: float = 0.1
    joint: float = 0.3

    def __post_init__(self) -> None:
        check_number("TrustRegion", "translation", self.translation, 0.0, 1.0, low_open=True, unit="m")
        check_number("TrustRegion", "rotation", self.rotation, 0.0, 10.0, low_open=True)
        check_number("TrustRegion", "joint", self.joint, 0.0, 2 * math.pi, low_open=True, unit="rad")


@dataclass(frozen=True)
class Margins:
    """Lower bounds of the linearised signed distances of the witness rows [m].

    Negative values allow that much penetration inside the NLP (the validity checks have their own
    bounds).

    Attributes:
        object: hand-object bound [m].
        table: hand-table bound [m].
        self_collision: hand-hand bound [m].
        activation: pairs farther apart than this get no witness row in a round [m].
    """

    object: float = 0.0
    table: float = 0.0
    self_collision: float = 0.0
    activation: float = 0.02

    def __post_init__(self) -> None:
        for name in ("object", "table", "self_collision"):
            check_number("Margins", name, getattr(self, name), -0.01, 0.01, unit="m")
        check_number("Margins", "activation", self.activation, 0.0, 1.0, low_open=True, unit="m")


@dataclass(frozen=True)
class SurfaceModel:
    """The smooth polytope signed distance of the object at the contacts (:mod:`p2popt.surface`).

    Attributes:
        contact_band: ``(lower, upper)`` bounds of the contacts' smooth signed distance in the NLP [m].
        sharpness: smooth-SDF sharpness ``k`` [1/m].
        max_planes: object planes per contact (the nearest ones, re-selected every round).
    """

    contact_band: tuple[float, float] = (-0.1e-3, 0.3e-3)
    sharpness: float = DEFAULT_SHARPNESS
    max_planes: int = 48

    def __post_init__(self) -> None:
        band = self.contact_band
        if not (isinstance(band, (tuple, list)) and len(band) == 2):
            raise BadInputError(f"SurfaceModel.contact_band must be (lower, upper) in metres, got {band!r}")
        object.__setattr__(self, "contact_band", (band[0], band[1]))
        check_number("SurfaceModel", "contact_band[0]", band[0], -0.01, 0.0, unit="m")
        check_number("SurfaceModel", "contact_band[1]", band[1], band[0], 0.01, low_open=True, unit="m")
        check_number("SurfaceModel", "sharpness", self.sharpness, 0.0, 1e7, low_open=True, unit="1/m")
        check_int("SurfaceModel", "max_planes", self.max_planes, 1)


def settings_from_dict(cls: type, data: dict) -> Any:
    """A settings dataclass from its :func:`dataclasses.asdict` form (nested parts as dicts, tuples
    as lists); unknown keys raise :class:`BadInputError` naming the valid ones.
    """
    if not isinstance(data, dict):
        raise BadInputError(f"{cls.__name__} settings must be a mapping, got {type(data).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise BadInputError(f"unknown {cls.__name__} fields {', '.join(unknown)}; valid: {', '.join(known)}")
    defaults = cls()
    kwargs = {}
    for name, value in data.items():
        current = getattr(defaults, name)
        if is_dataclass(current) and isinstance(value, dict):
            value = settings_from_dict(type(current), value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def with_options(settings: Any, **changes: Any) -> Any:
    """``settings`` with fields replaced by name, looking into the parts for names they own.

    ``with_options(PreciseSettings(), max_iter=40, hessian="limited-memory", rounds=3)`` sets
    ``solver.max_iter``, ``solver.hessian`` and ``rounds``; ``with_options(s, solver="sqp")`` picks
    the NLP backend (``solver.solver``). A name that neither the settings nor a part has raises
    :class:`BadInputError`.
    """
    own = {f.name for f in fields(settings)}
    top, rest = {}, {}
    for k, v in changes.items():
        part = getattr(settings, k, None) if k in own else None
        # a part named like one of its own fields (``solver``): a plain value goes into the part
        if is_dataclass(part) and not isinstance(v, type(part)) and k in {g.name for g in fields(part)}:
            rest[k] = v
        elif k in own:
            top[k] = v
        else:
            rest[k] = v
    for f in fields(settings):
        part = getattr(settings, f.name)
        if not rest or not is_dataclass(part) or f.name in top:
            continue
        names = {g.name for g in fields(part)}
        mine = {k: rest.pop(k) for k in list(rest) if k in names}
        if mine:
            top[f.name] = replace(part, **mine)
    if rest:
        raise BadInputError(f"unknown {type(settings).__name__} options {', '.join(sorted(rest))}")
    return replace(settings, **top)
