"""Concurrent learning (Chowdhary & Johnson): the history stack and the law's settings.

Concurrent-learning MRAC adds to the adaptive law a term driven by recorded data,

    dTheta/dt = (usual MRAC term) - Gamma_c sum_j (Theta xi_j - y_j) xi_j^T,

where ``xi_j`` are recorded regressors and ``y_j`` the recorded estimates of ``Theta* xi_j`` (the
model error at the recorded points). When the recorded regressors span the regressor space
(rank q) the term drives ``Theta`` to ``Theta*`` at a rate set by the smallest eigenvalue of
``sum_j xi_j xi_j^T``, without persistent excitation (Chowdhary & Johnson, CDC 2010). Points are
recorded when new enough and, once the stack is full, swapped in only where that raises the
stack's minimum singular value (Chowdhary & Johnson, "A singular value maximizing data recording
algorithm for concurrent learning", ACC 2011).

Orientation: ``Theta`` is ``(m, q)`` as in :mod:`adaptive_ies.control.mrac` (``u = Theta xi``).
For a law written as ``nu_ad = W^T Phi(x)`` (Chowdhary's wing rock), ``Theta = W^T`` and
``y_j = Delta(x_j)``.

The functions whose names do not start with a capital are "kernel style": plain loops over
float64 1-D arrays with ``math`` only, results written into ``out``/work arrays, no allocation,
so that ``numba.njit`` compiles them unchanged (the tests check both), and the loop calls them.
Matrices are passed flattened row-major. :class:`HistoryStack` is a thin Python holder of those
arrays that calls the same kernels.

The rest of the law is written once, in the loop: the concurrent term ``-Gamma_c (Theta_a G - H)``
from the stack's moments (:func:`adaptive_ies.laws.concurrent.concurrent_rhs_at`), the nominal
model's integral ``s`` whose smoothed derivative is the model error
(:func:`adaptive_ies.laws.concurrent.nominal_integral_rhs_at`), and, at each sample, the
Savitzky-Golay derivative, the target ``y ~ Theta* xi`` and the stack's update
(:func:`adaptive_ies.laws.concurrent.cl_sample_at`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..validation import as_scalar, as_vector
from ._jit import kernel

__all__ = [
    "APPENDED",
    "NOT_RECORDED",
    "REPLACED",
    "ConcurrentLaw",
    "ConcurrentSettings",
    "HistoryStack",
    "gram_matrix",
    "resolve_concurrent",
    "stack_min_singular_value",
    "stack_moments",
    "stack_rank",
    "stack_update",
    "sym_eigenvalues",
    "sym_eigh",
]

#: Return codes of :func:`stack_update`.
NOT_RECORDED = 0
APPENDED = 1
REPLACED = 2


# --------------------------------------------------------------------------------------------
# Small linear algebra, written out (numba-compilable, no allocation)
# --------------------------------------------------------------------------------------------

@kernel
def _jacobi(M: np.ndarray, q: int, work: np.ndarray, eig: np.ndarray, V: np.ndarray, vectors: bool) -> None:
    """Cyclic Jacobi on the symmetric ``q x q`` matrix ``M`` (see :func:`sym_eigenvalues`).

    With ``vectors`` the rotations are accumulated in ``V`` (q*q, row-major): column k of ``V`` is
    the eigenvector of ``eig[k]``.
    """
    for i in range(q * q):
        work[i] = M[i]
    if vectors:
        for i in range(q * q):
            V[i] = 0.0
        for i in range(q):
            V[i * q + i] = 1.0
    scale = 0.0
    for i in range(q * q):
        scale += work[i] * work[i]
    for _sweep in range(100):
        off = 0.0
        for p in range(q):
            for r in range(p + 1, q):
                off += work[p * q + r] * work[p * q + r]
        if off <= 1e-30 * scale or off == 0.0:
            break
        for p in range(q):
            for r in range(p + 1, q):
                apr = work[p * q + r]
                if apr == 0.0:
                    continue
                theta = (work[r * q + r] - work[p * q + p]) / (2.0 * apr)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                # A <- J^T A J with J the (p, r) rotation that zeroes A[p, r]
                for k in range(q):
                    akp = work[k * q + p]
                    akr = work[k * q + r]
                    work[k * q + p] = c * akp - s * akr
                    work[k * q + r] = s * akp + c * akr
                for k in range(q):
                    apk = work[p * q + k]
                    ark = work[r * q + k]
                    work[p * q + k] = c * apk - s * ark
                    work[r * q + k] = s * apk + c * ark
                if vectors:
                    for k in range(q):
                        vkp = V[k * q + p]
                        vkr = V[k * q + r]
                        V[k * q + p] = c * vkp - s * vkr
                        V[k * q + r] = s * vkp + c * vkr
    for i in range(q):
        eig[i] = work[i * q + i]


@kernel
def sym_eigenvalues(M: np.ndarray, q: int, work: np.ndarray, eig: np.ndarray) -> None:
    """Eigenvalues of a symmetric ``q x q`` matrix by cyclic Jacobi rotations.

    Parameters
    ----------
    M : ndarray, shape (q*q,)
        The matrix, row-major; not modified.
    q : int
        Its size.
    work : ndarray, shape (>= q*q,)
        Scratch space (overwritten).
    eig : ndarray, shape (>= q,)
        Receives the eigenvalues (unsorted).

    Notes
    -----
    Jacobi is used rather than LAPACK so the function compiles under numba without allocating;
    for the small Gram matrices of a history stack (q up to a few tens) it converges in a few
    sweeps to machine precision.
    """
    _jacobi(M, q, work, eig, work, False)


@kernel
def sym_eigh(M: np.ndarray, q: int, work: np.ndarray, eig: np.ndarray, V: np.ndarray) -> None:
    """Eigenvalues and eigenvectors (columns of ``V``, q*q row-major) of a symmetric matrix."""
    _jacobi(M, q, work, eig, V, True)


@kernel
def _min_eig_downdate(d: np.ndarray, c: np.ndarray, q: int) -> float:
    """Smallest eigenvalue of ``diag(d) - c c^T`` from its secular equation.

    The eigenvalues below ``d_min`` solve ``sum_k c_k^2 / (d_k - lam) = 1``, whose left side
    increases on ``(-inf, d_min)``; the smallest lies in ``[d_min - ||c||^2, d_min]`` (it is
    ``d_min`` itself when the equation has no root there). Safeguarded Newton: a few iterations.
    """
    d1 = d[0]
    cc = 0.0
    for k in range(q):
        d1 = min(d1, d[k])
        cc += c[k] * c[k]
    lo = d1 - cc
    hi = d1
    if cc == 0.0:
        return d1
    # Newton from the right of the root converges monotonically (the function is convex and
    # increasing there); bisection whenever a point falls left of it or Newton leaves the bracket
    x = 0.5 * (lo + hi)
    tol = 1e-15 * (abs(d1) + cc)
    for _ in range(200):
        if x >= d1:  # the bracket has shrunk to d_min (c almost orthogonal to its eigenvector)
            return d1
        g = -1.0
        dg = 0.0
        for k in range(q):
            den = d[k] - x
            w = c[k] * c[k] / den
            g += w
            dg += w / den
        if g > 0.0:
            hi = x
            step = g / dg
            if step <= tol:
                return x - step
            xn = x - step
            x = xn if xn > lo else 0.5 * (lo + hi)
        else:
            lo = x
            if hi - lo <= tol:
                return 0.5 * (lo + hi)
            x = 0.5 * (lo + hi)
    return 0.5 * (lo + hi)


@kernel
def gram_matrix(Z: np.ndarray, count: int, q: int, G: np.ndarray) -> None:
    """``G = sum_{j < count} xi_j xi_j^T`` for the stack rows ``Z[j*q:(j+1)*q]`` (into ``G``, q*q)."""
    for i in range(q * q):
        G[i] = 0.0
    for j in range(count):
        base = j * q
        for a in range(q):
            za = Z[base + a]
            for b in range(q):
                G[a * q + b] += za * Z[base + b]


@kernel
def stack_min_singular_value(Z: np.ndarray, count: int, q: int, G: np.ndarray, work: np.ndarray,
                             eig: np.ndarray) -> float:
    """Minimum singular value of the stack (``sqrt`` of the least eigenvalue of ``Z^T Z``).

    It is 0 while fewer than ``q`` points are recorded: the stack does not yet span the
    regressor space, and this is the number that sets the concurrent term's convergence rate.
    ``G``, ``work`` (>= q^2) and ``eig`` (>= q) are scratch.
    """
    if count < q:
        return 0.0
    gram_matrix(Z, count, q, G)
    sym_eigenvalues(G, q, work, eig)
    lo = eig[0]
    for i in range(1, q):
        lo = min(lo, eig[i])
    return math.sqrt(lo) if lo > 0.0 else 0.0


@kernel
def stack_rank(Z: np.ndarray, count: int, q: int, rtol: float, G: np.ndarray, work: np.ndarray,
               eig: np.ndarray) -> int:
    """Numerical rank of the stack: eigenvalues of ``Z^T Z`` above ``rtol`` times the largest."""
    if count == 0:
        return 0
    gram_matrix(Z, count, q, G)
    sym_eigenvalues(G, q, work, eig)
    hi = 0.0
    for i in range(q):
        hi = max(hi, eig[i])
    if hi <= 0.0:
        return 0
    rank = 0
    for i in range(q):
        if eig[i] > rtol * hi:
            rank += 1
    return rank


# --------------------------------------------------------------------------------------------
# The history stack update (singular-value maximising recording)
# --------------------------------------------------------------------------------------------

@kernel
def stack_update(Z: np.ndarray, Y: np.ndarray, state: np.ndarray, last: np.ndarray, xi: np.ndarray,
                 y: np.ndarray, eps_record: float, rank_rtol: float, G: np.ndarray, work: np.ndarray,
                 eig: np.ndarray) -> int:
    """Offer the point ``(xi, y)`` to the history stack; record it if new enough and useful.

    Algorithm (Chowdhary & Johnson, ACC 2011): the point is new enough when
    ``||xi - xi_last||^2 / ||xi|| >= eps_record`` (``xi_last``: the last recorded regressor) or when
    it raises the stack's rank. A new-enough point is appended while the stack has room; once it
    is full, it replaces the row whose replacement gives the largest minimum singular value,
    and only if that beats the current one.

    Parameters
    ----------
    Z : ndarray, shape (p_max*q,)
        Recorded regressors, row j = ``xi_j`` (modified).
    Y : ndarray, shape (p_max*m,)
        Recorded targets ``y_j ~ Theta* xi_j`` (modified).
    state : ndarray, shape (>= 2,)
        ``state[0]`` = number of recorded points, ``state[1]`` = index of the last recorded row
        (floats; modified).
    last : ndarray, shape (q,)
        Last recorded regressor (modified).
    xi : ndarray, shape (q,)
        Candidate regressor.
    y : ndarray, shape (m,)
        Its target.
    eps_record : float
        Recording threshold (same units as ``xi``).
    rank_rtol : float
        Relative tolerance of the rank test.
    G, work, eig : ndarray
        Scratch of sizes q*q, >= 3*q*q, >= q.

    Returns
    -------
    int
        :data:`NOT_RECORDED`, :data:`APPENDED` or :data:`REPLACED`.
    """
    q = xi.shape[0]
    m = y.shape[0]
    p_max = Z.shape[0] // q
    count = int(state[0])
    nxi = 0.0
    for a in range(q):
        nxi += xi[a] * xi[a]
    nxi = math.sqrt(nxi)
    if nxi == 0.0:
        return NOT_RECORDED
    new = count == 0
    if not new:
        d2 = 0.0
        for a in range(q):
            d = xi[a] - last[a]
            d2 += d * d
        new = d2 / nxi >= eps_record
    if not new:
        # the rank test: does xi add a direction the stack lacks? Also once the stack holds q
        # points or more: they may still span less than the regressor space
        r0 = stack_rank(Z, count, q, rank_rtol, G, work, eig)
        if r0 < q:
            gram_matrix(Z, count, q, G)
            for a in range(q):
                for b in range(q):
                    work[q * q + a * q + b] = G[a * q + b] + xi[a] * xi[b]
            sym_eigenvalues(work[q * q:2 * q * q], q, work, eig)
            hi = 0.0
            for i in range(q):
                hi = max(hi, eig[i])
            r1 = 0
            for i in range(q):
                if eig[i] > rank_rtol * hi:
                    r1 += 1
            new = r1 > r0
    if not new:
        return NOT_RECORDED
    if count < p_max:
        row = count
        code = APPENDED
        state[0] = count + 1
    else:
        gram_matrix(Z, count, q, G)
        sym_eigenvalues(G, q, work, eig)
        old = eig[0]
        for i in range(1, q):
            old = min(old, eig[i])
        best = old
        row = -1
        # every candidate is G + xi xi^T minus one row's z_j z_j^T: diagonalise G + xi xi^T once,
        # then each swap is a rank-one downdate whose least eigenvalue a secular equation gives
        qq = q * q
        for a in range(q):
            for b in range(q):
                work[qq + a * q + b] = G[a * q + b] + xi[a] * xi[b]
        _jacobi(work[qq:2 * qq], q, work, eig, work[2 * qq:3 * qq], True)
        for j in range(p_max):
            base = j * q
            for a in range(q):  # c = V^T z_j, kept in G (no longer needed)
                acc = 0.0
                for b in range(q):
                    acc += work[2 * qq + b * q + a] * Z[base + b]
                G[a] = acc
            val = _min_eig_downdate(eig, G, q)
            if val > best:
                best = val
                row = j
        if row < 0:
            return NOT_RECORDED
        code = REPLACED
    for a in range(q):
        Z[row * q + a] = xi[a]
        last[a] = xi[a]
    for a in range(m):
        Y[row * m + a] = y[a]
    state[1] = row
    return code


@kernel
def stack_moments(Z: np.ndarray, Y: np.ndarray, count: int, q: int, G: np.ndarray, H: np.ndarray) -> None:
    """``G = sum_j xi_j xi_j^T`` (q*q) and ``H = sum_j y_j xi_j^T`` (m*q) of the recorded points.

    They change only when the stack does, so the loop computes them after :func:`stack_update`
    records a point and evaluates the concurrent term ``Theta G - H`` at every right-hand side
    (:func:`adaptive_ies.laws.concurrent.concurrent_rhs_at`: m q^2 operations instead of count m q).
    """
    m = H.shape[0] // q
    gram_matrix(Z, count, q, G)
    for i in range(m * q):
        H[i] = 0.0
    for j in range(count):
        for i in range(m):
            yi = Y[j * m + i]
            for a in range(q):
                H[i * q + a] += yi * Z[j * q + a]


# --------------------------------------------------------------------------------------------
# Python holders
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ConcurrentSettings:
    """Settings of the concurrent term (the ``[controller.concurrent]`` table).

    Parameters
    ----------
    stack_size : int
        Number of recorded points p_max (Chowdhary's wing rock: 30).
    record_threshold : float
        ``eps`` of the novelty test ``||xi - xi_last||^2 / ||xi|| >= eps`` [units of xi].
    gain : float
        Gamma_c, the concurrent term's own gain.
    window : int
        Savitzky-Golay window (odd, samples) of the derivative estimate; the estimate lags by
        ``(window - 1) / 2`` samples.
    polyorder : int
        Savitzky-Golay polynomial order (< window).
    rank_rtol : float
        Relative tolerance of the stack's numerical rank.
    """

    stack_size: int = 30
    record_threshold: float = 0.05
    gain: float = 1.0
    window: int = 11
    polyorder: int = 2
    rank_rtol: float = 1e-8

    def __post_init__(self) -> None:
        if not isinstance(self.stack_size, (int, np.integer)) or self.stack_size < 1:
            raise ValidationError(f"concurrent.stack_size: expected a positive integer, got {self.stack_size!r}")
        as_scalar("concurrent.record_threshold", self.record_threshold, minimum=0.0)
        as_scalar("concurrent.gain", self.gain, minimum=0.0)
        if not isinstance(self.window, (int, np.integer)) or self.window < 3 or self.window % 2 == 0:
            raise ValidationError(f"concurrent.window: expected an odd integer >= 3, got {self.window!r}")
        if not isinstance(self.polyorder, (int, np.integer)) or not 1 <= self.polyorder < self.window:
            raise ValidationError(
                f"concurrent.polyorder: expected an integer in [1, window - 1] = [1, {self.window - 1}], "
                f"got {self.polyorder!r}")
        as_scalar("concurrent.rank_rtol", self.rank_rtol, minimum=0.0, strict=True)


class HistoryStack:
    """A fixed-size history stack of regressors and targets for concurrent learning.

    Parameters
    ----------
    size : int
        Capacity p_max.
    q : int
        Regressor length.
    m : int
        Target length (number of inputs).
    record_threshold : float
        Novelty threshold ``eps`` (see :func:`stack_update`).
    rank_rtol : float
        Relative tolerance of the rank.

    Attributes
    ----------
    Z, Y : ndarray
        Flat row-major arrays ``(size, q)`` and ``(size, m)``; only the first :attr:`count`
        rows are recorded points. They are what the compiled loop would hold.
    """

    def __init__(self, size: int, q: int, m: int, record_threshold: float = 0.05, rank_rtol: float = 1e-8):
        for name, v in (("size", size), ("q", q), ("m", m)):
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValidationError(f"HistoryStack: {name} must be a positive integer, got {v!r}")
        self.size, self.q, self.m = int(size), int(q), int(m)
        self.record_threshold = as_scalar("record_threshold", record_threshold, minimum=0.0)
        self.rank_rtol = as_scalar("rank_rtol", rank_rtol, minimum=0.0, strict=True)
        self.Z = np.zeros(self.size * self.q)
        self.Y = np.zeros(self.size * self.m)
        self.state = np.zeros(2)
        self.last = np.zeros(self.q)
        self._G = np.zeros(self.q * self.q)
        self._work = np.zeros(3 * self.q * self.q)
        self._eig = np.zeros(self.q)

    @property
    def count(self) -> int:
        """Number of recorded points."""
        return int(self.state[0])

    @property
    def regressors(self) -> np.ndarray:
        """The recorded regressors, shape (count, q) (a copy)."""
        return self.Z.reshape(self.size, self.q)[: self.count].copy()

    @property
    def targets(self) -> np.ndarray:
        """The recorded targets, shape (count, m) (a copy)."""
        return self.Y.reshape(self.size, self.m)[: self.count].copy()

    def offer(self, xi: Any, y: Any) -> int:
        """Offer a point; returns :data:`NOT_RECORDED`, :data:`APPENDED` or :data:`REPLACED`."""
        xi = as_vector("xi", xi, self.q)
        y = as_vector("y", y, self.m)
        return stack_update(self.Z, self.Y, self.state, self.last, xi, y, self.record_threshold,
                            self.rank_rtol, self._G, self._work, self._eig)

    def rank(self) -> int:
        """Numerical rank of the recorded regressors."""
        return stack_rank(self.Z, self.count, self.q, self.rank_rtol, self._G, self._work, self._eig)

    def min_singular_value(self) -> float:
        """Minimum singular value of the recorded regressors (0 while fewer than q points)."""
        return stack_min_singular_value(self.Z, self.count, self.q, self._G, self._work, self._eig)

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """The stack's moments ``G = sum_j xi_j xi_j^T`` (q, q) and ``H = sum_j y_j xi_j^T`` (m, q).

        The concurrent term is ``sum_j (Theta xi_j - y_j) xi_j^T = Theta G - H``; the loop keeps
        these (:func:`stack_moments`) and evaluates the term from them.
        """
        G, H = np.zeros(self.q * self.q), np.zeros(self.m * self.q)
        stack_moments(self.Z, self.Y, self.count, self.q, G, H)
        return G.reshape(self.q, self.q), H.reshape(self.m, self.q)


# --------------------------------------------------------------------------------------------
# The law resolved for the package's loop
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ConcurrentLaw:
    """Concurrent learning resolved into arrays for the loop (``Controller.concurrent``).

    The loop records the adapted columns of ``xi`` (``adapted``) and the target
    ``y = TC + TX x + TR r + TW w - BP ds/dt`` of :mod:`adaptive_ies.simulation.laws`, with
    ``TX = B_r^+ (A_m - A_r)``, ``TR = B_r^+ B_m``, ``TC = B_r^+ (d_m - D_r)``,
    ``TW = B_r^+ (E_m - E_r)``, ``BP = B_r^+``; ``s`` integrates the nominal model
    ``A_r x + B_r u + D_r + E_r w``.

    Attributes
    ----------
    settings : ConcurrentSettings
    adapted : ndarray of int
        Columns of ``Theta`` that adapt (the stack's regressor is ``xi[adapted]``).
    TX, TR, TC, TW, BP : ndarray
        The target's maps (m, n), (m, m), (m,), (m, k), (m, n).
    A_r, B_r, D_r, E_r : ndarray
        The nominal model.
    coeffs : ndarray (window,)
        Savitzky-Golay derivative coefficients for a unit sample step, oldest first.
    """

    settings: ConcurrentSettings
    adapted: np.ndarray
    TX: np.ndarray
    TR: np.ndarray
    TC: np.ndarray
    TW: np.ndarray
    BP: np.ndarray
    A_r: np.ndarray
    B_r: np.ndarray
    D_r: np.ndarray
    E_r: np.ndarray
    coeffs: np.ndarray

    @property
    def sizes(self) -> tuple[int, int, int]:
        """``(stack size, window, adapted columns)``: the loop's layout."""
        return self.settings.stack_size, self.settings.window, int(self.adapted.size)

    def packed(self) -> np.ndarray:
        """The run constants of the loop's work vector in the law's block (the declared
        :data:`adaptive_ies.laws.concurrent.CONCURRENT`'s ``constants``, in order)."""
        s = self.settings
        f = lambda a: np.asarray(a, dtype=float).reshape(-1)
        return np.concatenate([[s.gain, s.record_threshold, s.rank_rtol], self.coeffs, f(self.adapted), f(self.TX),
                               f(self.TR), f(self.TC), f(self.TW), f(self.BP), f(self.A_r), f(self.B_r), f(self.D_r),
                               f(self.E_r)])


def resolve_concurrent(settings: ConcurrentSettings, *, mask: np.ndarray, A_m: np.ndarray, B_m: np.ndarray,
                       d_m: np.ndarray, E_m: np.ndarray, nominal: Any) -> ConcurrentLaw:
    """The :class:`ConcurrentLaw` of ``settings`` for a direct MRAC with adapt mask ``mask`` and
    reference model ``(A_m, B_m, d_m, E_m)`` around the nominal model ``nominal`` (a ``LinearModel``)."""
    if not isinstance(settings, ConcurrentSettings):
        raise ValidationError(f"concurrent: expected ConcurrentSettings, got {type(settings).__name__}")
    adapted = np.flatnonzero(np.asarray(mask) != 0)
    if adapted.size == 0:
        raise ValidationError("concurrent: no column of Theta adapts; concurrent learning needs an adaptive law")
    Br = np.asarray(nominal.B, float)
    BP = np.linalg.pinv(Br)
    from scipy.signal import savgol_coeffs  # imported when used: scipy.signal slows the package's import

    coeffs = np.ascontiguousarray(savgol_coeffs(settings.window, settings.polyorder, deriv=1, delta=1.0, use="dot"))
    return ConcurrentLaw(settings, adapted, BP @ (A_m - nominal.A), BP @ B_m, BP @ (d_m - nominal.D),
                         BP @ (E_m - nominal.E), BP, np.array(nominal.A, float), Br.copy(), np.array(nominal.D, float),
                         np.array(nominal.E, float), coeffs)
