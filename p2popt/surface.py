"""A smooth signed distance of an object made of convex pieces, for the NLPs (CasADi and NumPy).

Each convex piece ``j`` is the polytope ``{x | A_j x <= b_j}`` with unit outward face normals in
the rows of ``A_j``; its exact signed distance near a face is the largest plane distance
``max_i d_i``, ``d_i = a_i^T x - b_i``. The NLPs use the Boltzmann smooth maximum::

    phi(x) = sum_i d_i s_i,   s_i = exp(k (d_i - m)) / sum_l exp(k (d_l - m)),   m = max_i d_i

which is exact on a face away from its edges, lies between the mean and the max of near-tied
planes (so it does not carry the ``log(n)/k`` bias of a log-sum-exp, which on a finely tessellated
sphere reaches 0.6 mm at ``k = 4000``), and is C-inf smooth, giving IPOPT exact first and second
derivatives. The inward contact normal is ``c(x) = -grad phi / ||grad phi||``, with
``grad phi = sum_i s_i a_i (1 + k (d_i - phi))``: a smooth blend of face normals across edges over
a length ``~1/k``. Measured against trimesh's exact distance to the mesh: 0.09 mm (median) on a
30 mm icosphere of 1280 faces and 0.05 mm on a 64-sided cylinder at ``k = 10000``.
Pieces (several convex parts) are joined with the same operator as a smooth minimum.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

#: Default sharpness of the smooth maximum [1/m]: edges are blended over ~0.1 mm.
DEFAULT_SHARPNESS = 10000.0


class SmoothPolytopeSDF:
    """Smooth signed distance of a union of convex polytopes.

    Args:
        planes: per piece, ``(A (m, 3), b (m,))`` with ``A`` unit outward normals (inside ``A x <= b``).
        sharpness: ``k`` [1/m].
    """

    def __init__(self, planes: Sequence[tuple[np.ndarray, np.ndarray]], sharpness: float = DEFAULT_SHARPNESS):
        if not planes:
            raise ValueError("SmoothPolytopeSDF needs at least one convex piece")
        self.planes = [
            (np.asarray(A, dtype=float), np.asarray(b, dtype=float).reshape(-1)) for A, b in planes
        ]
        self.k = float(sharpness)
        self._function: ca.Function | None = None

    # ------------------------------------------------------------------ numeric
    def value(self, x: np.ndarray) -> np.ndarray:
        """Smooth signed distance ``(n,)`` [m] at points ``x`` ``(n, 3)`` (positive outside)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        P = np.stack([_boltzmann(x @ A.T - b, self.k) for A, b in self.planes], axis=1)
        return P[:, 0] if P.shape[1] == 1 else -_boltzmann(-P, self.k)

    def gradient(self, x: np.ndarray, h: float = 1e-7) -> np.ndarray:
        """Gradient ``(n, 3)`` of :meth:`value` (central differences; for checks and fall-backs)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        g = np.zeros_like(x)
        for a in range(3):
            e = np.zeros(3)
            e[a] = h
            g[:, a] = (self.value(x + e) - self.value(x - e)) / (2 * h)
        return g

    # ------------------------------------------------------------------ symbolic
    def expr(self, x: ca.SX) -> ca.SX:
        """Symbolic smooth signed distance of a ``(3, 1)`` point (SX or MX)."""
        phis = [_boltzmann_expr(ca.mtimes(ca.DM(A), x) - ca.DM(b), self.k)[0] for A, b in self.planes]
        if len(phis) == 1:
            return phis[0]
        return -_boltzmann_expr(-ca.vertcat(*phis), self.k)[0]

    def function(self) -> ca.Function:
        """``ca.Function`` ``x (3,) -> (phi, c (3,))``: distance and inward unit normal.

        ``c = -grad phi / ||grad phi||``. Calling it on SX expressions inlines it.
        """
        if self._function is None:
            xs = ca.SX.sym("x", 3)
            phi = self.expr(xs)
            g = ca.gradient(phi, xs)
            self._function = ca.Function("sdf", [xs], [phi, -g / ca.sqrt(ca.sumsqr(g) + 1e-12)])
        return self._function

    def inward_normal_expr(self, x: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Symbolic ``(phi, c)`` at an expression ``x`` ``(3, 1)`` (see :meth:`function`)."""
        phi, c = self.function()(x)
        return phi, c


def local_sdf_expr(x: ca.SX, A: ca.SX, b: ca.SX, sharpness: float) -> tuple[ca.SX, ca.SX]:
    """Smooth signed distance and inward normal of the polytope ``{y | A y <= b}`` at ``x``.

    Used with a *local* subset of an object's planes passed as NLP parameters (``A`` ``(K, 3)``,
    ``b`` ``(K,)``), re-selected around each contact between rounds, so the expression size does
    not grow with the mesh resolution. Unused rows are padded with planes pushed 1 m away, whose
    weight ``exp(-k)`` vanishes.

    Returns:
        ``(phi, c)``: the Boltzmann smooth maximum of ``A x - b`` and the inward unit normal
        ``c = -grad phi / ||grad phi||`` (module docstring).
    """
    phi, c, _ = _local_sdf_parts(x, A, b, sharpness)
    return phi, c


def _local_sdf_parts(x: ca.SX, A: ca.SX, b: ca.SX, k: float) -> tuple[ca.SX, ca.SX, tuple]:
    d = ca.mtimes(A, x) - b
    phi, w = _boltzmann_expr(d, k)
    u = w * (1.0 + k * (d - phi))
    grad = ca.mtimes(A.T, u)
    norm = ca.sqrt(ca.sumsqr(grad) + 1e-12)
    return phi, -grad / norm, (d, phi, w, u, grad, norm)


def local_sdf_jacobian_expr(x: ca.SX, A: ca.SX, b: ca.SX, sharpness: float) -> tuple[ca.SX, ca.SX, ca.SX]:
    """:func:`local_sdf_expr` (the same expressions) and the Jacobian ``(4, 3)`` of ``(phi, c)``
    with respect to ``x``, in closed form (exact; a third of the operations automatic
    differentiation gives for 48 planes).

    With ``d_i = a_i^T x - b_i``, the weights ``s_i``, ``g = grad phi = sum_i s_i (1 + k (d_i - phi)) a_i``
    and ``abar = sum_i s_i a_i``: ``d phi/dx = g^T``, the Hessian
    ``H = k (sum_i s_i (2 + k (d_i - phi)) a_i a_i^T - g abar^T - abar g^T)`` (the shift ``m`` cancels)
    and, with ``n = sqrt(||g||^2 + 1e-12)``, ``dc/dx = -(I - g g^T / n^2) H / n``.
    """
    k = sharpness
    phi, c, (d, _, w, u, grad, norm) = _local_sdf_parts(x, A, b, k)
    beta = u + w  # s_i (2 + k (d_i - phi))
    abar = ca.mtimes(A.T, w)
    H = k * (ca.mtimes(A.T, ca.mtimes(ca.diag(beta), A)) - ca.mtimes(grad, abar.T) - ca.mtimes(abar, grad.T))
    P = (ca.SX.eye(3) - ca.mtimes(grad, grad.T) / (norm * norm)) / norm
    return phi, c, ca.vertcat(grad.T, -ca.mtimes(P, H))


#: :func:`_boltzmann` takes the weights ``exp(z)`` of exponents ``z`` below this as ``exp`` of it.
EXP_FLOOR = -700.0


def _boltzmann(d: np.ndarray, k: float) -> np.ndarray:
    """Boltzmann smooth max of each row of ``d`` ``(n, m)``, ``(n,)``. Every weight ``exp(k (d_i - max d))``
    below ``exp(EXP_FLOOR) ~ 1e-304`` is raised to it: such a term is absorbed without a trace in sums whose
    largest term is ``exp(0) = 1`` (and ``d_max``), so the values are the plain formula's, but ``exp`` skips
    its slow path for results below the normal range (a 1280-face sphere: ~15 % of the weights of the power
    starts' pad candidates; ``exp`` there ~1.5x faster).
    """
    m = d.max(axis=1, keepdims=True)
    e = np.exp(np.maximum(k * (d - m), EXP_FLOOR))
    return (d * e).sum(axis=1) / e.sum(axis=1)


def _boltzmann_expr(d: ca.SX, k: float) -> tuple[ca.SX, ca.SX]:
    """Boltzmann smooth max of a column ``d`` and its softmax weights."""
    m = d[0]
    for i in range(1, d.shape[0]):
        m = ca.fmax(m, d[i])
    e = ca.exp(k * (d - m))
    w = e / ca.sum1(e)
    return ca.dot(w, d), w


def select_planes(
    planes: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` planes most relevant at ``x`` ``(3,)``: of the piece nearest ``x`` (largest
    smooth-max value is smallest), the rows with the largest ``a^T x - b``; padded to ``count`` rows
    with copies of the first plane pushed 1 m outward (zero weight).

    Returns:
        ``A (count, 3)``, ``b (count,)``.
    """
    best, best_val = 0, np.inf
    if len(planes) > 1:  # one piece (a convex object): it is the nearest
        for j, (A, b) in enumerate(planes):
            v = float(np.max(A @ x - b))
            if v < best_val:
                best, best_val = j, v
    A, b = planes[best]
    d = A @ x - b
    order = np.argsort(-d)[:count]
    A_sel, b_sel = A[order], b[order]
    if len(order) < count:
        pad = count - len(order)
        A_sel = np.vstack([A_sel, np.repeat(A_sel[:1], pad, axis=0)])
        b_sel = np.concatenate([b_sel, np.repeat(b_sel[:1] + 1.0, pad)])
    return A_sel, b_sel
