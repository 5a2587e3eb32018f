r"""A dense SQP solver for small CasADi NLPs, with DAQP (or proxsuite) QP subproblems.

Solves ``min_x f(x, p)  s.t.  lbg <= g(x, p) <= ubg,  lbx <= x <= ubx`` for the few-dozen-variable
NLPs of the grasp problems (precise: 6 + thumb/index joints, power: 6 + all joints + slacks), where
IPOPT's per-iteration bookkeeping and its interior-point warm-start trouble dominate. Each
iteration linearises the constraints at ``x_k`` and solves the dense convex QP::

    min_d  1/2 d^T H_k d + grad f(x_k)^T d
    s.t.   lbg - g(x_k) <= J_g(x_k) d <= ubg - g(x_k)
           lbx - x_k <= d <= ubx - x_k

with ``H_k`` the exact Hessian of the Lagrangian ``f + lam_g^T g`` (CasADi's sign convention),
projected onto the positive-definite cone (eigenvalues clipped to ``hessian_floor`` times the
largest magnitude, at least ``hessian_min``). A QP with inconsistent linearised constraints is
solved again with each violated row relaxed to the range between ``d = 0`` and its bound and the
L1 penalty of its violation as a linear cost (an exact elastic step). The step is globalised with
backtracking on the exact L1 merit ``f + nu * sum(violation)`` (``nu`` above the largest
multiplier). Rows whose bounds are both infinite are left out of the QP (the grasp problems switch
witness rows off this way).

Stopping: ``success`` when the scaled KKT residual (stationarity, primal violation, complementarity)
is below ``tol``; ``acceptable`` (also a success) when the violation is below
``acceptable_constr_viol_tol`` and the KKT residual below
``acceptable_tol`` and the merit's relative change below ``acceptable_obj_change_tol`` for
``acceptable_iter`` iterations (the rule the IPOPT path uses), or optionally when the merit has
moved by less than ``stall_tol`` of itself for ``stall_iter`` iterations;
otherwise ``max_iter`` ends it. The record's fields mirror :class:`p2popt.problems.ipopt.IpoptCall`.
"""

from __future__ import annotations

import hashlib
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import daqp
import numpy as np
import proxsuite

try:  # numpy's eigh gufunc (private): np.linalg.eigh without its wrapper; absent, the public call serves
    from numpy.linalg import _umath_linalg

    _EIGH_LO = getattr(_umath_linalg, "eigh_lo", None)
except ImportError:
    _EIGH_LO = None

try:
    from numpy._core import umath as _umath
except ImportError:  # numpy < 2
    from numpy.core import umath as _umath

from p2popt.errors import BadInputError

__all__ = [
    "SOLVERS", "Buffered", "CompileWarning", "SqpCall", "SqpSettings", "SqpSolver", "compiled_function",
    "function_cache_dir", "library_paths", "sqp_settings",
]

#: NLP solvers the grasp problems offer: IPOPT (the reference path) and this SQP.
SOLVERS = ("ipopt", "sqp")

_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
#: ``np.clip``'s ufunc itself: ``np.clip`` checks its arguments in Python first (~3x the ufunc's
#: time on the solver's small arrays); the same values.
_clip = _umath.clip
#: ``ndarray.max`` and ``ndarray.sum`` without their Python-level wrappers (the same reductions).
_max = np.maximum.reduce
_sum = np.add.reduce


def _eigh(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.linalg.eigh(a)`` of a real symmetric ``(n, n)`` matrix (its lower triangle) through its
    gufunc, without the wrapper's argument checks and error-state context: the same eigenvalues
    (ascending) and vectors. LAPACK trouble leaves NaNs (the gufunc clears every floating-point flag
    but ``invalid``): then ``np.linalg.eigh`` runs again for its own outcome (its ``LinAlgError``).
    """
    if _EIGH_LO is None:
        return np.linalg.eigh(a)
    ev, V = _EIGH_LO(a, signature="d->dd")
    if len(ev) and ev[0] != ev[0]:
        return np.linalg.eigh(a)
    return ev, V


_DAQP_INF = 1e30  # DAQP's infinite bound
#: QP solvers of the subproblems.
QP_SOLVERS = ("daqp", "proxsuite")


@dataclass(frozen=True)
class SqpSettings:
    """Settings of :class:`SqpSolver`.

    Attributes:
        max_iter: SQP iterations per call.
        tol: scaled KKT residual of a converged point.
        constr_tol: largest constraint violation (in the rows' units) of a converged point.
        acceptable_tol: largest scaled KKT residual of an ``acceptable`` stop.
        acceptable_constr_viol_tol: largest violation of an ``acceptable`` stop.
        acceptable_obj_change_tol: relative merit change counted as stalled.
        acceptable_iter: stalled iterations in a row before an ``acceptable`` stop (0: never).
        hessian_floor: relative eigenvalue floor of the projected Hessian.
        hessian_min: absolute eigenvalue floor of the projected Hessian.
        qp_eps: proxsuite's absolute tolerance.
        armijo: sufficient-decrease fraction of the line search.
        scale_variables: solve the QP in variables scaled to half their box width.
        stall_tol: relative change of the merit (relative to the merit itself, unlike
            ``acceptable_obj_change_tol``) counted as crawling.
        stall_iter: crawling iterations in a row that end the call as acceptable (with the
            violation below ``acceptable_constr_viol_tol``); 0 never.
        qp_solver: ``daqp`` (dual active set; for these small dense QPs ~15x faster than proxsuite's
            augmented Lagrangian, which needs 50-300 iterations on the ill-conditioned subproblems
            of the grasp NLPs) or ``proxsuite`` (dense proxqp).
        backtracks: halvings of the step before a line search gives up (then the shortest
            step is taken if it decreases the merit at all, else the call stops).
        hessian: ``exact`` (the Lagrangian's Hessian, projected as above) or ``gauss-newton``
            (``2 J_r^T J_r`` of the NLP's residuals ``f = ||r||^2``: positive semi-definite by
            construction, no Hessian expression, the rows' curvature left out; the trust region of
            the rounds and the line search globalise it). An NLP without residuals uses ``exact``.
        projection: how the QP Hessian is made positive definite: ``eigen`` (eigenvalues clipped
            as above) or ``shift`` (``+ floor I`` with ``floor`` = ``hessian_floor`` times the largest
            diagonal entry, at least ``hessian_min``: no eigendecomposition; meant for the
            positive semi-definite Gauss-Newton model, on an indefinite Hessian it is not convex).
        eliminate_fixed: leave the variables with ``lbx == ubx`` out of the QP (``d = 0`` for them;
            their bound multipliers from stationarity): a smaller QP when knots are pinned.
        warm_qp: start each DAQP solve from the previous QP's active set of the same kind (plain or
            elastic) within one call (DAQP's ``dual_start``).
        elastic_limit: end the call (status ``Inconsistent_Linearization``, not a success) after this
            many iterations in a row whose linearised rows were inconsistent (elastic steps, taken), at
            the next iterate once its tests have run: for a caller that linearises some rows itself
            between calls (witness rows) and would rather do so again than crawl on stale ones (0: never).
        compile: the derivative function through a C-compiled copy (:func:`compiled_function`):
            ``no`` (CasADi's virtual machine), ``cached`` (a copy already in the disk cache, else
            the virtual machine) or ``yes`` (compile it when the cache has none; seconds, once
            per expression). :meth:`SqpSolver.compile` does it later.
    """

    max_iter: int = 50
    tol: float = 1e-6
    constr_tol: float = 1e-6
    acceptable_tol: float = 1e-2
    acceptable_constr_viol_tol: float = 1e-4
    acceptable_obj_change_tol: float = 1e-4
    acceptable_iter: int = 2
    hessian_floor: float = 1e-6
    hessian_min: float = 1e-10
    qp_eps: float = 1e-9
    armijo: float = 1e-4
    backtracks: int = 10
    scale_variables: bool = False
    qp_solver: str = "daqp"
    stall_tol: float = 0.0
    stall_iter: int = 0
    hessian: str = "exact"
    projection: str = "eigen"
    eliminate_fixed: bool = False
    warm_qp: bool = False
    elastic_limit: int = 0
    compile: str = "no"

    def __post_init__(self) -> None:
        if self.compile not in ("no", "cached", "yes"):
            raise BadInputError(f"compile must be 'no', 'cached' or 'yes', not {self.compile!r}")
        if self.hessian not in ("exact", "gauss-newton"):
            raise BadInputError(f"hessian must be 'exact' or 'gauss-newton', not {self.hessian!r}")
        if self.projection not in ("eigen", "shift"):
            raise BadInputError(f"projection must be 'eigen' or 'shift', not {self.projection!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise BadInputError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, not {self.qp_solver!r}")
        if self.max_iter < 1:
            raise BadInputError(f"max_iter must be >= 1, got {self.max_iter}")


@dataclass(frozen=True, eq=False)
class SqpCall:
    """Outcome of one :meth:`SqpSolver.solve` call.

    Attributes:
        success: converged (``Solve_Succeeded``) or stopped at an acceptable point
            (``Solved_To_Acceptable_Level``).
        status: ``Solve_Succeeded``, ``Solved_To_Acceptable_Level``, ``Maximum_Iterations_Exceeded``,
            ``Search_Direction_Becomes_Too_Small`` (no step decreases the merit),
            ``error: <message>`` or ``non-finite iterate``.
        iterations: SQP iterations (QPs solved).
        x: ``(n_x,)`` final iterate, ``None`` when unusable.
        lam_x: ``(n_x,)`` bound multipliers (``None`` with ``x``).
        lam_g: ``(n_g,)`` constraint multipliers (``None`` with ``x``).
        kkt: scaled KKT residual at ``x``.
    """

    success: bool
    status: str
    iterations: int
    x: np.ndarray | None
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    kkt: float = float("nan")

    @property
    def usable(self) -> bool:
        """``True`` when there is a finite iterate to work with (whatever the status)."""
        return self.x is not None


def sqp_settings(options=None, row_unit: float = 1.0) -> SqpSettings:
    """:class:`SqpSettings` from ``None``, an :class:`SqpSettings` or a problem's solver options.

    Solver options (any object with IPOPT-style fields ``max_iter``, ``tol``, ``acceptable_tol``,
    ``acceptable_iter``, ``acceptable_obj_change_tol``, ``constr_viol_tol`` and
    ``acceptable_constr_viol_tol``, the last two in metres) map field by field, the violation
    tolerances multiplied by ``row_unit`` (row units per metre), so one options record drives
    either backend with the same stopping rule.
    """
    if options is None:
        return SqpSettings()
    if isinstance(options, SqpSettings):
        return options
    base = SqpSettings()
    change = getattr(options, "acceptable_obj_change_tol", None)
    return SqpSettings(
        max_iter=int(getattr(options, "sqp_max_iter", None) or getattr(options, "max_iter", base.max_iter)),
        tol=float(getattr(options, "tol", base.tol)),
        constr_tol=float(getattr(options, "constr_viol_tol", base.constr_tol / row_unit)) * row_unit,
        acceptable_tol=float(getattr(options, "acceptable_tol", base.acceptable_tol)),
        acceptable_constr_viol_tol=float(
            getattr(options, "acceptable_constr_viol_tol", base.acceptable_constr_viol_tol / row_unit)
        )
        * row_unit,
        acceptable_obj_change_tol=base.acceptable_obj_change_tol if change is None else float(change),
        acceptable_iter=int(getattr(options, "acceptable_iter", base.acceptable_iter)),
        stall_tol=float(getattr(options, "stall_tol", base.stall_tol)),
        stall_iter=int(getattr(options, "stall_iter", base.stall_iter)),
        hessian=str(getattr(options, "sqp_hessian", base.hessian)),
        scale_variables=bool(getattr(options, "sqp_scale_variables", base.scale_variables)),
        projection=str(getattr(options, "sqp_projection", base.projection)),
        compile=str(getattr(options, "sqp_compile", base.compile)),
    )


#: Flags of the compiled CasADi functions. ``-O1`` compiles the ~19,000-instruction derivative
#: function of the precision grasp in ~4 s of compiler CPU (``-O0``: ~1.4 s) and, inside the SQP
#: loop, evaluates it in ~22 us instead of ~80 us (``-O0``'s long code leaves the CPU caches between
#: two calls; ~7 us against ~23 us in a tight loop); ``-O2`` is no faster at 2.4x the compile time.
#: IEEE arithmetic is kept: no fast-math, and ``-ffp-contract=off`` forbids fusing ``a * b + c`` into
#: one multiply-add (clang does it at any ``-O`` by default, GCC from ``-O2`` on targets with FMA), so
#: the outputs are the virtual machine's bit for bit with any C compiler.
COMPILE_FLAGS = ("-O1", "-ffp-contract=off", "-shared", "-fPIC")
#: :data:`COMPILE_FLAGS` without GCC's dominator optimizations, for the NLPs that ask for them
#: (``NLP.compile_flags``): on the precise NLP's and the chain-rule power derivatives those spend a third
#: or more of a compile updating SSA form (the precise 58,000-instruction copy 22.6 -> 5.8 CPU-s, the
#: chain-rule power copies 28.1 -> 13.0) for the same speed and outputs; on the AD-built power copies
#: they do not (sphere 27.8 -> 30.8 CPU-s), so those keep :data:`COMPILE_FLAGS`.
DOMINATOR_FREE_FLAGS = ("-O1", "-fno-tree-dominator-opts", "-ffp-contract=off", "-shared", "-fPIC")
#: Flags of copies made by earlier versions: loaded from the cache when it has no copy with
#: the solver's flags and nothing is to be compiled (the same outputs with GCC, which does not
#: contract at these levels; slower at ``-O0``).
EARLIER_COMPILE_FLAGS = (("-O1", "-shared", "-fPIC"), ("-O0", "-shared", "-fPIC"))


#: Version of the way :class:`SqpSolver` forms its derivative function (part of the compiled
#: copies' cache key: change it when that code changes).
_DERIVATIVES_FORM = "sqp-derivatives-1"


def function_cache_dir() -> Path:
    """Folder of the compiled-function cache: ``$P2POPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/p2popt``
    (``~/.cache/p2popt``), with a ``casadi`` subfolder.
    """
    root = os.environ.get("P2POPT_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "p2popt"
    )
    return Path(root) / "casadi"


def _compiler() -> str | None:
    """Path of the system C compiler (``cc``, else ``gcc`` on ``PATH``), or ``None``."""
    return shutil.which("cc") or shutil.which("gcc")


def _platform_tag(compiler: str | None) -> str:
    """The platform a compiled copy is built for and by, part of its cache key: the machine
    architecture, the operating system and its C library, and the compiler's identity (its resolved
    path, size and modification time, so that another compiler, or an upgraded one, builds its own
    copy). A pure function of the environment (a few system calls, no subprocess): a cache folder
    shared between machines (an NFS home, a Dask cluster) never serves a library built elsewhere.
    """
    libc = "-".join(platform.libc_ver()) or "unknown-libc"
    if compiler is None:
        identity = "no-compiler"
    else:
        real = os.path.realpath(compiler)
        try:
            st = os.stat(real)
            identity = f"{real} {st.st_size} {st.st_mtime_ns}"
        except OSError:
            identity = real
    return " | ".join([platform.machine() or "unknown-machine", sys.platform, libc, identity])


class CompileWarning(UserWarning):
    """A C-compiled copy of a CasADi function could not be made or loaded (the virtual machine serves)."""


def library_paths(
    function: ca.Function, key: str | None = None, cache_dir: Path | None = None, flags: tuple[str, ...] | None = None
) -> list[Path]:
    """Where :func:`compiled_function` keeps the compiled copies of ``function`` (same ``key``,
    ``cache_dir`` and ``flags``, default :data:`COMPILE_FLAGS`): the copy with ``flags`` first, then
    those with the other of :data:`COMPILE_FLAGS` and :data:`EARLIER_COMPILE_FLAGS` in their order. A pure
    function of the expression (or ``key``), the CasADi version, the flags and the platform; nothing is
    read or written.
    """
    cache = Path(cache_dir) if cache_dir is not None else function_cache_dir()
    tag = _platform_tag(_compiler())
    text = function.serialize() if key is None else key
    name = function.name()

    def lib_for(flags: tuple[str, ...]) -> Path:
        digest = hashlib.sha256("\n".join([ca.__version__, " ".join(flags), tag, text]).encode()).hexdigest()[:20]
        return cache / f"{name}_{digest}.so"

    flags = tuple(flags or COMPILE_FLAGS)
    others = [f for f in (COMPILE_FLAGS, *EARLIER_COMPILE_FLAGS) if f != flags]
    return [lib_for(flags), *(lib_for(f) for f in others)]


def compiled_function(
    function: ca.Function,
    build: bool = True,
    cache_dir: Path | None = None,
    key: str | None = None,
    flags: tuple[str, ...] | None = None,
) -> ca.Function | None:
    """A C-compiled copy of a CasADi function, cached on disk by the hash of its serialised
    expression (with the CasADi version, the compiler flags and the platform, :func:`_platform_tag`),
    or ``None``.

    ``key`` replaces the serialised expression in the hash by a text that determines it (cheaper
    for large functions derived from a small one, see :meth:`SqpSolver.compile`); ``flags`` are the
    compiler's (default :data:`COMPILE_FLAGS`).

    The copy is generated by CasADi's code generator and compiled with the system C compiler
    (``cc``/``gcc``, :data:`COMPILE_FLAGS`) into ``cache_dir`` (:func:`function_cache_dir`); the
    library is written to a temporary name and renamed into place, so concurrent processes never
    load a partial file. ``build=False`` only loads a copy already in the cache. ``None`` when
    there is no copy and ``build`` is off, or (with a one-line :class:`CompileWarning` naming the
    cause) when there is no compiler, the cache folder is not writable, compiling fails or the
    cached copy cannot be loaded (with ``build``, a copy that does not load is compiled again): the
    caller keeps CasADi's virtual machine (same outputs, slower). With ``build`` off and no copy
    with :data:`COMPILE_FLAGS`, a copy with one of :data:`EARLIER_COMPILE_FLAGS` serves.
    """
    import warnings

    cache = Path(cache_dir) if cache_dir is not None else function_cache_dir()
    compiler = _compiler()
    flags = tuple(flags or COMPILE_FLAGS)
    lib, *earlier = library_paths(function, key, cache, flags)
    name = function.name()

    def load(path: Path = lib) -> tuple[ca.Function | None, str]:
        try:
            return ca.external(name, str(path)), ""
        except RuntimeError as exc:
            # CasADi lists every folder it tried; the loader's message for the path itself says why
            said = [ln.split(f"{path}:", 1)[1].strip() for ln in str(exc).splitlines() if f"Error code: {path}:" in ln]
            return None, said[0] if said else "the loader refused it"

    def fail(why: str) -> None:
        warnings.warn(
            f"no compiled copy of {name} ({why}); CasADi's virtual machine evaluates it (same outputs, slower)",
            CompileWarning, stacklevel=3,
        )  # fmt: skip

    if lib.is_file():
        fn, why = load()
        if fn is not None:
            return fn
        if not build:
            fail(f"the cached copy {lib} does not load: {why}; delete it or compile again")
            return None
    elif not build:
        for older in earlier:
            if older.is_file():
                fn, _ = load(older)
                if fn is not None:
                    return fn
        return None
    if compiler is None:
        fail("no C compiler: neither cc nor gcc is on PATH")
        return None
    try:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            source = f"{lib.stem}.c"
            gen = ca.CodeGenerator(source, {"with_header": False})
            gen.add(function)
            gen.generate(tmp + os.sep)
            part = Path(tmp) / "lib.so"
            subprocess.run(
                [compiler, *flags, str(Path(tmp) / source), "-o", str(part), "-lm"],
                check=True, capture_output=True, timeout=900,
            )  # fmt: skip
            os.replace(part, lib)
    except subprocess.CalledProcessError as exc:
        err = (exc.stderr or b"").decode(errors="replace").strip().splitlines()
        fail(f"{compiler} failed: {err[0] if err else f'exit code {exc.returncode}'}")
        return None
    except subprocess.TimeoutExpired:
        fail(f"{compiler} took more than 900 s")
        return None
    except OSError as exc:
        fail(f"cannot compile into {cache} (set P2POPT_CACHE_DIR to a writable folder): {exc}")
        return None
    except RuntimeError as exc:  # CasADi's code generator
        fail(f"CasADi cannot generate its C code: {(str(exc).strip().splitlines() or ['error'])[-1]}")
        return None
    fn, why = load()
    if fn is None:
        fail(f"the compiled copy {lib} does not load: {why}")
    return fn


class Buffered:
    """A CasADi function evaluated through its zero-copy buffer (``Function.buffer``): the inputs
    are copied into fixed float arrays and the dense outputs read back as arrays, skipping the
    ``DM`` conversions of a Python call (~150 us of a ~170 us call of the grasp NLPs' values).
    """

    def __init__(self, function: ca.Function) -> None:
        self.buffer, self.trigger = function.buffer()
        self.inputs = [np.zeros(function.sparsity_in(i).nnz()) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.sparsity_out(i).nnz()) for i in range(function.n_out())]
        self.shapes = [function.sparsity_out(i).shape for i in range(function.n_out())]
        for i, a in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self.outputs):
            self.buffer.set_res(i, memoryview(r))
        #: the outputs as column-major views of the buffer (no copy; overwritten by the next evaluation)
        self.views = [r.reshape(shape, order="F") for r, shape in zip(self.outputs, self.shapes, strict=True)]

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """Outputs (copies, column-major reshaped to the output shapes) at the inputs."""
        for a, v in zip(self.inputs, args, strict=True):
            a[:] = v if getattr(v, "ndim", 0) == 1 else np.ravel(v)
        self.trigger()
        return [r.reshape(shape, order="F").copy() for r, shape in zip(self.outputs, self.shapes, strict=True)]


class SqpSolver:
    """SQP for the NLP ``{"x": x, "p": p, "f": f, "g": g}`` (CasADi SX or MX), built once.

    Args:
        nlp: the NLP as CasADi's dictionary, or a record with ``as_dict()`` (and optionally
            ``name`` and ``row_unit``, row units per metre); ``x`` ``(n_x, 1)``, ``p`` ``(n_p, 1)``
            (may be empty), ``f`` scalar, ``g`` ``(n_g, 1)``.
        settings: :class:`SqpSettings`, or a problem's solver options (:func:`sqp_settings`).
        name: name of the generated CasADi functions.
        function_options: options of the generated ``ca.Function`` objects (e.g. CasADi's
            ``jit`` options).
    """

    def __init__(
        self,
        nlp,
        settings=None,
        name: str = "sqp",
        function_options: dict | None = None,
    ) -> None:
        self.nlp = nlp
        self.options = settings
        row_unit = float(getattr(nlp, "row_unit", 1.0))
        self.settings = sqp_settings(settings, row_unit)
        if hasattr(nlp, "as_dict"):
            name = getattr(nlp, "name", name) or name
            nlp = nlp.as_dict()
        x, f = nlp["x"], nlp["f"]
        p = nlp.get("p", ca.SX(0, 1) if isinstance(x, ca.SX) else ca.MX(0, 1))
        g = nlp.get("g", ca.SX(0, 1) if isinstance(x, ca.SX) else ca.MX(0, 1))
        self.nx, self.ng, self.np = int(x.numel()), int(g.numel()), int(p.numel())
        lam = type(x).sym("lam_g", self.ng)
        residual = getattr(self.nlp, "residual", None)
        # first derivatives the problem formed itself (the chain rule through its kinematics), else AD
        given = getattr(self.nlp, "derivatives", None) or {}
        self.gauss_newton = self.settings.hessian == "gauss-newton" and residual is not None
        if self.gauss_newton:
            # the model 2 J^T J is formed in numpy (_hessian)
            hess = given["jac_residual"] if "jac_residual" in given else ca.jacobian(residual, x)
        else:
            lagrangian = f + ca.dot(lam, g) if self.ng else f
            hess = ca.hessian(lagrangian, x)[0]
        grad_f = given["grad_f"] if "grad_f" in given else ca.gradient(f, x)
        jac_g = given["jac_g"] if "jac_g" in given else ca.jacobian(g, x)
        self._form = getattr(self.nlp, "derivatives_form", "") if given else ""
        self._flags = tuple(getattr(self.nlp, "compile_flags", None) or COMPILE_FLAGS)
        opts = dict(function_options or {})
        self.derivatives = ca.Function(
            f"{name}_derivatives",
            [x, p, lam],
            [f, grad_f, g, ca.densify(jac_g), ca.densify(hess)],
            ["x", "p", "lam_g"],
            ["f", "grad_f", "g", "jac_g", "hess_l"],
            opts,
        )
        self.values = ca.Function(f"{name}_values", [x, p], [f, g], ["x", "p"], ["f", "g"], opts)
        self._source = (x, p, f, g, residual)
        self._eval_derivatives = Buffered(self.derivatives)
        self._eval_values = Buffered(self.values)
        self._qps: dict[tuple[int, int], proxsuite.proxqp.dense.QP] = {}
        self.compiled = False
        self._key: str | None = None
        self._paths: dict[tuple[Path, str | None], list[Path]] = {}
        if self.settings.compile != "no":
            self.compile(build=self.settings.compile == "yes")

    def compile(self, build: bool = True) -> bool:
        """Evaluate the derivative function (every iteration's) through a C-compiled copy
        (:func:`compiled_function`; ``build=False``: only a copy already in the disk cache). The
        outputs are the same as the virtual machine's, so the copy may be taken up between any two
        solves (a batch's workers do when a copy compiled in the background appears); returns whether
        the copy is in use. Once asked, ``build=False`` is a few ``stat`` calls while the cache has no
        copy (the hash key is kept).
        """
        if not self.compiled:
            key = self._compile_key()
            if not build and not any(path.is_file() for path in self.library_paths()):
                return False
            fn = compiled_function(self.derivatives, build=build, key=key, flags=self._flags)
            if fn is not None:
                self._eval_derivatives = Buffered(fn)
                self.compiled = True
        return self.compiled

    def _compile_key(self) -> str:
        """The hash key of the derivative function's compiled copies (computed once)."""
        if self._key is None:
            x, p, f, g, residual = self._source
            # the derivative function is made from (f, g, residual) by the code above: its hash key
            # is theirs (a tenth of the derivatives' size), the Hessian model, a version of that
            # code and the derivatives' signature
            source = ca.Function("key", [x, p], [f, g, residual if residual is not None else ca.DM(0, 1)])
            d = self.derivatives
            self._key = "\n".join([
                _DERIVATIVES_FORM, *([self._form] if self._form else []), d.name(),
                "gauss-newton" if self.gauss_newton else "exact",
                str(d.n_instructions()), *(d.sparsity_out(i).serialize() for i in range(d.n_out())),
                source.serialize(),
            ])  # fmt: skip
        return self._key

    def library_paths(self) -> list[Path]:
        """Where the derivative function's compiled copies are kept in the cache folder now in use
        (:func:`library_paths`: the current flags' copy first; kept per folder and compiler).
        """
        where = (function_cache_dir(), _compiler())
        paths = self._paths.get(where)
        if paths is None:
            paths = self._paths[where] = library_paths(self.derivatives, self._compile_key(), where[0], self._flags)
        return paths

    @staticmethod
    def _kkt(x, lbx, ubx, lo, hi, grad, C, lam, lam_x) -> float:
        """Scaled KKT residual: stationarity and complementarity, divided by the mean multiplier
        magnitude (at least 1), as IPOPT scales its error. ``lo = lbg - g``, ``hi = ubg - g`` and ``C``
        (the Jacobian) are of the QP's rows, ``lam`` their multipliers.
        """
        stat = grad + C.T @ lam + lam_x
        abs_lam, abs_lam_x = np.abs(lam), np.abs(lam_x)
        scale = max(1.0, float(_sum(abs_lam) + _sum(abs_lam_x)) / max(len(lam) + len(x), 1))
        # |g - lbg| = |lo| and |g - ubg| = |hi| bit for bit (a - b = -(b - a) in IEEE arithmetic)
        comp_g = np.minimum(abs_lam, np.minimum(np.abs(lo), np.abs(hi)))
        comp_x = np.minimum(abs_lam_x, np.minimum(np.abs(x - lbx), np.abs(x - ubx)))
        worst = max(
            float(_max(np.abs(stat), initial=0.0)), float(_max(comp_g, initial=0.0)), float(_max(comp_x, initial=0.0))
        )
        return worst / scale

    def _convexified(self, hess: np.ndarray, D: np.ndarray | None, symmetric: bool = False) -> np.ndarray:
        """The QP Hessian in the variables ``y = d / D`` (``D`` ``None``: unscaled): ``hess``
        symmetrised (``symmetric``: it is already, bit for bit), scaled and projected onto the
        positive-definite cone (eigenvalues clipped, module docstring).
        """
        s = self.settings
        # 0.5 (H + H^T) is H itself, bit for bit, when H is symmetric (the Gauss-Newton product J^T J,
        # which numpy forms by a symmetric rank-k update and mirrors)
        Hs = hess if symmetric else 0.5 * (hess + hess.T)
        if D is not None:
            Hs = D[:, None] * Hs * D[None, :]
        if s.projection == "shift":
            if Hs is hess or not Hs.flags.c_contiguous:
                Hs = np.array(Hs, order="C")  # a new C-ordered array
            diag = Hs.reshape(-1)[:: len(Hs) + 1]  # a view of its diagonal
            floor = max(s.hessian_min, s.hessian_floor * float(_max(np.abs(diag), initial=0.0)))
            diag += floor
            return Hs
        ev, V = _eigh(Hs)
        # eigenvalues ascend: the largest magnitude is -ev[0] or ev[-1]
        floor = max(s.hessian_min, s.hessian_floor * float(max(-ev[0], ev[-1]))) if len(ev) else s.hessian_min
        return (V * np.maximum(ev, floor)) @ V.T

    def _step(
        self, qp, Hs, g, Cs, r, lo, hi, blo, bhi, D, bounds, warm: dict | None = None, kind: str = ""
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Solve the QP with the convexified Hessian ``Hs`` (:meth:`_convexified`), the linear term
        ``g`` and the rows ``Cs`` (in the variables ``y = d / D``, ``D`` ``None``: unscaled; rows
        scaled by ``r`` to unit largest coefficient), row bounds ``lo <= C d <= hi``; returns ``(d,
        row multipliers, bound multipliers, solved)`` in the original units.

        DAQP: ``bounds = (upper, lower)``, the solver's bound vectors (variables then rows) whose
        variable part the caller has filled (in ``y``); ``blo``, ``bhi`` are unused. proxsuite:
        ``blo <= d <= bhi`` (original units). ``warm``: DAQP's last dual solution per ``kind`` (read
        and updated).
        """
        if qp is None:  # DAQP
            upper, lower = bounds
            n = len(Hs)
            np.multiply(hi, r, out=upper[n:])
            np.multiply(lo, r, out=lower[n:])
            _clip(upper, -_DAQP_INF, _DAQP_INF, out=upper)
            _clip(lower, -_DAQP_INF, _DAQP_INF, out=lower)
            sense = np.multiply(upper == lower, 5, dtype=np.intc)  # 5: an equality row
            start = warm.get(kind) if warm is not None else None
            if start is not None:
                y, _, flag, info = daqp.solve(Hs, g, Cs, upper, lower, sense, dual_start=start)
            else:
                y, _, flag, info = daqp.solve(Hs, g, Cs, upper, lower, sense)
            lam = np.asarray(info["lam"], dtype=float)
            if warm is not None and flag > 0:
                warm[kind] = lam.copy()
            y = np.asarray(y, dtype=float)
            if D is not None:
                return y * D, lam[n:] * r, lam[:n] / D, flag > 0
            return y, lam[n:] * r, lam[:n], flag > 0
        m = len(lo)
        if D is None:
            qp.init(Hs, g, None, None, Cs, lo * r, hi * r, blo, bhi)
        else:
            qp.init(Hs, g * D, None, None, Cs, lo * r, hi * r, blo / D, bhi / D)
        qp.solve()
        y = np.array(qp.results.x, dtype=float)
        z = np.array(qp.results.z, dtype=float)
        if D is None:
            return y, z[:m] * r, z[m:], qp.results.info.status == _SOLVED
        return y * D, z[:m] * r, z[m:] / D, qp.results.info.status == _SOLVED

    def _qp_for(self, n: int, n_in: int) -> proxsuite.proxqp.dense.QP | None:
        """The persistent proxsuite QP of ``n`` variables and ``n_in`` rows (``None`` with DAQP)."""
        if self.settings.qp_solver != "proxsuite":
            return None
        qp = self._qps.get((n, n_in))
        if qp is None:
            qp = proxsuite.proxqp.dense.QP(n, 0, n_in, True)
            qp.settings.eps_abs = self.settings.qp_eps
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = 1000
            qp.settings.verbose = False
            self._qps[(n, n_in)] = qp
        return qp

    def solve(
        self,
        x0: np.ndarray,
        p: np.ndarray | None = None,
        lbx: np.ndarray | None = None,
        ubx: np.ndarray | None = None,
        lbg: np.ndarray | None = None,
        ubg: np.ndarray | None = None,
        lam_x0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> SqpCall:
        """Run SQP from ``x0`` (clipped into the bounds); never raises for solver trouble.

        Args:
            x0: ``(n_x,)`` initial point.
            p: ``(n_p,)`` parameters.
            lbx: ``(n_x,)`` variable lower bounds (default unbounded).
            ubx: ``(n_x,)`` variable upper bounds (default unbounded).
            lbg: ``(n_g,)`` constraint lower bounds (default unbounded).
            ubg: ``(n_g,)`` constraint upper bounds (default unbounded; a row unbounded on both
                sides is left out).
            lam_x0: ``(n_x,)`` initial bound multipliers (the first KKT test uses them).
            lam_g0: ``(n_g,)`` initial constraint multipliers (the first Hessian uses them).
        """
        # The loop is written for few numpy calls per iteration (each costs about a microsecond on
        # these ~12-variable, ~25-row problems, more than its arithmetic): the derivative and value
        # functions are read through their buffers' views, p is copied into them once per call,
        # the KKT residual is only formed when a test or the record needs it, the QP's bound
        # vectors are filled in place. Every float operation is the one of the plain formulation
        # (module docstring), in the same order, so the iterates are the same bit for bit.
        s = self.settings
        nx, ng = self.nx, self.ng
        lbx = np.full(nx, -np.inf) if lbx is None else np.asarray(lbx, dtype=float).ravel()
        ubx = np.full(nx, np.inf) if ubx is None else np.asarray(ubx, dtype=float).ravel()
        lbg = np.full(ng, -np.inf) if lbg is None else np.asarray(lbg, dtype=float).ravel()
        ubg = np.full(ng, np.inf) if ubg is None else np.asarray(ubg, dtype=float).ravel()
        p = np.zeros(self.np) if p is None else np.asarray(p, dtype=float).ravel()
        x = _clip(np.asarray(x0, dtype=float).ravel(), lbx, ubx)
        rows = np.nonzero(np.isfinite(lbg) | np.isfinite(ubg))[0]
        lg, ug = lbg[rows], ubg[rows]
        lam = np.zeros(ng) if lam_g0 is None else np.asarray(lam_g0, dtype=float).ravel().copy()
        lam_rows = lam[rows]  # the QP rows' multipliers (the other rows keep theirs)
        lam_x = np.zeros(nx) if lam_x0 is None else np.asarray(lam_x0, dtype=float).ravel().copy()
        free = ~(lbx == ubx) if s.eliminate_fixed else None
        if free is not None and free.all():
            free = None  # nothing pinned: the full QP
        fixed = None if free is None else ~free
        n_free = nx if free is None else int(free.sum())
        # the pinned variables' indices: Hessian blocks gathered by two takes (copies of the same entries;
        # a boolean np.ix_ gather of the 144 x 144 approach Hessian cost ~4x more)
        i_free = None if free is None else np.flatnonzero(free)
        i_fixed = None if free is None else np.flatnonzero(fixed)
        qp = self._qp_for(n_free, len(rows))  # proxsuite's persistent QP; None with DAQP
        warm: dict | None = {} if s.warm_qp else None
        # variables scaled to their box (the trust region): a well-conditioned QP for proxsuite
        D = None
        if s.scale_variables:
            width = 0.5 * (ubx - lbx)
            D = np.where(np.isfinite(width) & (width > 0), width, 1.0)
            D = D if free is None else D[free]
        bounds = None
        if qp is None:  # DAQP's bound vectors: variables then rows
            bounds = (np.empty(n_free + len(rows)), np.empty(n_free + len(rows)))
            bx_up, bx_lo = bounds[0][:n_free], bounds[1][:n_free]
        # the functions' buffers: p once per call, x (and the multipliers when the Hessian uses
        # them) per evaluation; outputs read in place
        deriv, values = self._eval_derivatives, self._eval_values
        deriv.inputs[1][:] = p
        values.inputs[1][:] = p
        x_in, lam_in, xv_in = deriv.inputs[0], deriv.inputs[2], values.inputs[0]
        f_out, grad_out, g_out = deriv.outputs[0], deriv.outputs[1], deriv.outputs[2]
        jac_out, hess_out = deriv.views[3], deriv.views[4]
        fv_out, gv_out = values.outputs
        uses_lam = not self.gauss_newton and ng > 0  # the Gauss-Newton model has no multipliers
        if uses_lam:
            lam_in[:] = lam
        # a shortened step is tried with the values function, unless the derivatives are compiled
        # (then as cheap) and do not depend on the multipliers: its derivatives are then at hand
        # if it is taken (f and g are the same expressions, so the same values bit for bit)
        trial_derivatives = self.compiled and not uses_lam
        zero_x, zero_g = np.zeros(nx), np.zeros(len(rows))  # v @ 0 is finite iff every entry of v is
        if not (lg > ug).any():

            def violation(v: np.ndarray) -> np.ndarray:
                """Each row's violation ``max(lbg - v, 0) + max(v - ubg, 0)`` (the same value)."""
                return np.abs(v - _clip(v, lg, ug))

        else:  # crossed bounds: the sum itself

            def violation(v: np.ndarray) -> np.ndarray:
                return np.maximum(lg - v, 0.0) + np.maximum(v - ug, 0.0)

        nu = 1.0
        stalled, crawling, it, status, kkt = 0, 0, 0, "Maximum_Iterations_Exceeded", None
        elastic_run = 0  # iterations in a row with an elastic step
        try:
            merit, fresh = None, False  # fresh: the derivative buffers hold the values at x
            ft, gtr, viol_rows_t, viol_t = 0.0, zero_g, zero_g, 0.0  # a trial's f, g and violation
            while True:
                if fresh:  # the accepted trial evaluated f and g here (finite: its merit was)
                    fx, grad, gr, viol_rows, viol_sum = float(ft), grad_out.copy(), gtr, viol_rows_t, viol_t
                    if not math.isfinite(grad @ zero_x):
                        return SqpCall(False, "non-finite iterate", it, None)
                else:
                    x_in[:] = x
                    if uses_lam:
                        lam_in[rows] = lam_rows
                    deriv.trigger()
                    fx, grad, gr = float(f_out[0]), grad_out.copy(), g_out[rows]
                    if not (math.isfinite(fx) and math.isfinite(grad @ zero_x) and math.isfinite(gr @ zero_g)):
                        return SqpCall(False, "non-finite iterate", it, None)
                    viol_rows = violation(gr)
                    viol_sum = float(_sum(viol_rows))
                fresh = False
                C = jac_out[rows]
                lo, hi = lg - gr, ug - gr
                viol = float(_max(viol_rows, initial=0.0))
                kkt = None  # formed below only when a test needs it (after the loop: for the record)
                if it > 0 and viol <= s.constr_tol:
                    kkt = self._kkt(x, lbx, ubx, lo, hi, grad, C, lam_rows, lam_x)
                    if kkt <= s.tol:
                        status = "Solve_Succeeded"
                        break
                merit_now = fx + nu * viol_sum
                ref = abs(merit) if merit is not None else 0.0
                change = abs(merit_now - merit) if merit is not None else np.inf
                stalled = stalled + 1 if change <= s.acceptable_obj_change_tol * max(1.0, ref) else 0
                crawling = crawling + 1 if change <= s.stall_tol * ref else 0
                merit = merit_now
                if s.stall_iter and crawling >= s.stall_iter and viol <= s.acceptable_constr_viol_tol:
                    status = "Solved_To_Acceptable_Level"  # the merit no longer moves (relative to itself)
                    break
                if s.acceptable_iter and stalled >= s.acceptable_iter and viol <= s.acceptable_constr_viol_tol:
                    if kkt is None:
                        kkt = self._kkt(x, lbx, ubx, lo, hi, grad, C, lam_rows, lam_x)
                    if kkt <= s.acceptable_tol:
                        status = "Solved_To_Acceptable_Level"
                        break
                if it >= s.max_iter:
                    break
                if s.elastic_limit and elastic_run >= s.elastic_limit:  # the last steps were elastic
                    status = "Inconsistent_Linearization"
                    break
                # ---- QP subproblem with the convexified Lagrangian Hessian
                if self.gauss_newton:
                    J = hess_out.copy()  # C-ordered, as the product below has always been formed
                    hess = 2.0 * (J.T @ J)
                else:
                    hess = hess_out.copy()
                if free is None:
                    Hf, Cf, grad_f = hess, C, grad
                else:
                    Hf, Cf, grad_f = hess.take(i_free, 0).take(i_free, 1), C[:, free], grad[free]
                Hs = self._convexified(Hf, D, self.gauss_newton)  # once: the elastic re-solve uses it too
                blo = bhi = None
                if qp is None:  # DAQP: the variables' part of its bounds, shared by both QPs below
                    if free is None:
                        np.subtract(ubx, x, out=bx_up)
                        np.subtract(lbx, x, out=bx_lo)
                    else:
                        bx_up[:] = (ubx - x)[free]
                        bx_lo[:] = (lbx - x)[free]
                    if D is not None:
                        bx_up /= D
                        bx_lo /= D
                elif free is None:
                    blo, bhi = lbx - x, ubx - x
                else:
                    blo, bhi = (lbx - x)[free], (ubx - x)[free]
                Cs = Cf * D[None, :] if D is not None else Cf
                r = _max(np.abs(Cs), axis=1, initial=0.0)  # each row scaled to unit largest coefficient
                r = 1.0 / np.where(r > 0.0, r, 1.0)
                Cs = Cs * r[:, None]
                cost = grad  # the QP's linear term (the elastic step below adds its penalty)
                d_f, lam_qp, lamx_f, solved = self._step(
                    qp, Hs, grad_f if D is None or qp is not None else grad_f * D, Cs, r, lo, hi, blo, bhi, D,
                    bounds, warm, "plain",
                )  # fmt: skip
                elastic_run = 0 if solved else elastic_run + 1
                if not solved:
                    # inconsistent linearisation: a row that d = 0 violates is relaxed to the part
                    # between d = 0 and its bound, with the L1 penalty of its violation as a linear
                    # cost (an exact elastic step)
                    below, above = lo > 0.0, hi < 0.0
                    lo_r = np.where(below, 0.0, np.where(above, hi, lo))
                    hi_r = np.where(above, 0.0, np.where(below, lo, hi))
                    cost = grad + nu * (C.T @ (above.astype(float) - below.astype(float)))
                    cost_f = cost if free is None else cost[free]
                    d_f, lam_qp, lamx_f, _ = self._step(
                        qp, Hs, cost_f if D is None or qp is not None else cost_f * D, Cs, r, lo_r, hi_r, blo, bhi,
                        D, bounds, warm, "elastic",
                    )  # fmt: skip
                if free is None:
                    d, lamx_qp = d_f, lamx_f
                else:  # pinned variables: their bound multipliers close stationarity
                    d, lamx_qp = np.zeros(nx), np.zeros(nx)
                    d[free], lamx_qp[free] = d_f, lamx_f
                    lamx_qp[fixed] = -(hess.take(i_fixed, 0).take(i_free, 1) @ d_f + cost[fixed]
                                       + C[:, fixed].T @ lam_qp)
                it += 1
                if not math.isfinite(d @ zero_x):
                    if kkt is None:
                        kkt = self._kkt(x, lbx, ubx, lo, hi, grad, C, lam_rows, lam_x)
                    lam[rows] = lam_rows
                    return SqpCall(False, "error: QP subproblem failed", it, x, lam_x, lam, kkt)
                # ---- backtracking on the L1 merit
                nu = max(nu, 1.1 * float(_max(np.abs(lam_qp), initial=0.0)))
                phi0 = fx + nu * viol_sum
                lin_viol = float(_sum(violation(gr + C @ d)))
                slope = min(float(grad @ d) - nu * (viol_sum - lin_viol), 0.0)
                alpha, accepted, phit, xt = 1.0, False, np.inf, x
                roundoff = 1e-13 * max(1.0, abs(phi0))  # near a solution the merit is flat to round-off
                for _ in range(s.backtracks + 1):
                    xt = _clip(x + d if alpha == 1.0 else x + alpha * d, lbx, ubx)  # (1.0 * d is d)
                    if alpha == 1.0 or trial_derivatives:  # the derivatives the next iteration needs
                        x_in[:] = xt
                        if uses_lam:
                            lam_in[rows] = lam_qp
                        deriv.trigger()
                        fresh, ft, gtr = True, f_out[0], g_out[rows]
                    else:
                        xv_in[:] = xt
                        values.trigger()
                        fresh, ft, gtr = False, fv_out[0], gv_out[rows]
                    viol_rows_t = violation(gtr)
                    viol_t = float(_sum(viol_rows_t))
                    phit = float(ft) + nu * viol_t
                    if math.isfinite(phit) and phit <= phi0 + s.armijo * alpha * slope + roundoff:
                        accepted = True
                        break
                    alpha *= 0.5
                if not accepted and not (math.isfinite(phit) and phit < phi0):
                    status = "Search_Direction_Becomes_Too_Small"
                    break
                x = xt
                if alpha == 1.0:
                    lam_rows = lam_rows + (lam_qp - lam_rows)
                    lam_x = lam_x + (lamx_qp - lam_x)
                else:
                    lam_rows = lam_rows + alpha * (lam_qp - lam_rows)
                    lam_x = lam_x + alpha * (lamx_qp - lam_x)
        except RuntimeError as exc:  # CasADi evaluation errors
            return SqpCall(False, f"error: {exc}", it, None)
        if not math.isfinite(x @ zero_x):
            return SqpCall(False, "non-finite iterate", it, None)
        if kkt is None:  # the record's residual at the final iterate (the loop's last top)
            kkt = self._kkt(x, lbx, ubx, lo, hi, grad, C, lam_rows, lam_x)
        lam[rows] = lam_rows
        success = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return SqpCall(success, status, it, x, lam_x, lam, kkt)
