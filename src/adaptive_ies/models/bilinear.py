"""Flow x temperature terms: a model bilinear in the measured exogenous inputs ``w``.

The GHX's heat balance ``Q = m c_p dT`` couples flows (the bypass flow, a state; the pump flow, an
input) with the temperatures ``w``. :class:`BilinearModel` adds these couplings to the affine model::

    dx/dt = A x + B u + E w + D + sum_j (w_j - w_ref_j) (A_j x + F_j u)

with ``w_ref`` a fixed operating point (the mean of the training data, for conditioning). For a
given ``w`` it is an affine model with ``A(w) = A + sum_j (w_j - w_ref_j) A_j`` and
``B(w) = B + sum_j (w_j - w_ref_j) F_j``: linear-parameter-varying in the measured ``w``. A
controller would use it by re-evaluating ``A(w)``, ``B(w)`` from the current measurement (gain
scheduling; the LQR feedforward ``-B(w)^+ (E w + D)``), or design on ``A(w_ref)``, ``B(w_ref)``
(:meth:`BilinearModel.at`) and leave the rest to MRAC as matched uncertainty in ``Lambda`` and
``Theta``. The package's controllers use the affine :class:`~adaptive_ies.models.linear.LinearModel`;
this class is for prediction and identification (:func:`refine_bilinear`).

The simulation holds ``u`` and ``w`` over each sample; within a sample the model is affine and
its exact step is evaluated by the Taylor series of the matrix exponential to 4th order, whose
error is ``O((|M| dt)^5)``: negligible for the GHX (time constants of hundreds of seconds at
``dt = 1 s``), checked against scipy's LSODA in the tests.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..exceptions import ValidationError
from .coefficients import model_to_vector, vector_to_model
from .data import Experiment
from .linear import LinearModel
from .output_error import OutputErrorOptions, stack_runs

__all__ = ["BilinearModel", "BilinearFit", "refine_bilinear", "simulate_bilinear"]


@dataclass(frozen=True, eq=False)
class BilinearModel:
    """Affine model plus terms bilinear in the measured exogenous inputs.

    Parameters
    ----------
    affine : LinearModel
        ``A``, ``B``, ``E``, ``D`` and the names; must have exogenous inputs (k >= 1).
    Aw : ndarray, shape (k, n, n)
        ``A_j`` [1/(s exogenous unit)].
    Fw : ndarray, shape (k, n, m)
        ``F_j`` [state unit / (input unit s exogenous unit)].
    w_ref : ndarray, shape (k,)
        Operating point of the exogenous inputs [exogenous units].
    """

    affine: LinearModel
    Aw: np.ndarray
    Fw: np.ndarray
    w_ref: np.ndarray

    def __post_init__(self) -> None:
        a = self.affine
        if not isinstance(a, LinearModel) or a.n_exogenous < 1:
            raise ValidationError("BilinearModel: affine must be a LinearModel with at least one exogenous input")
        n, m, k = a.n_states, a.n_inputs, a.n_exogenous
        Aw = np.asarray(self.Aw, float).reshape(k, n, n)
        Fw = np.asarray(self.Fw, float).reshape(k, n, m)
        w_ref = np.asarray(self.w_ref, float).reshape(k)
        for arr in (Aw, Fw, w_ref):
            if not np.all(np.isfinite(arr)):
                raise ValidationError("BilinearModel: Aw, Fw and w_ref must be finite")
            arr.setflags(write=False)
        object.__setattr__(self, "Aw", Aw)
        object.__setattr__(self, "Fw", Fw)
        object.__setattr__(self, "w_ref", w_ref)

    def at(self, w: Any) -> LinearModel:
        """The affine model frozen at exogenous inputs ``w``: ``A(w)``, ``B(w)``, same ``E``, ``D``."""
        c = np.asarray(w, float).reshape(self.affine.n_exogenous) - self.w_ref
        return self.affine.with_matrices(A=self.affine.A + np.tensordot(c, self.Aw, 1),
                                         B=self.affine.B + np.tensordot(c, self.Fw, 1))

    def to_vector(self) -> np.ndarray:
        """Coefficients: the affine ones (order of ``coefficient_names``), then ``Aw``, then ``Fw``."""
        return np.concatenate([model_to_vector(self.affine), self.Aw.ravel(), self.Fw.ravel()])

    def with_vector(self, vec: np.ndarray) -> "BilinearModel":
        """A copy with the coefficients of :meth:`to_vector` replaced."""
        a = self.affine
        p = model_to_vector(a).size
        n, m, k = a.n_states, a.n_inputs, a.n_exogenous
        v = np.asarray(vec, float)
        if v.shape != (p + k * n * n + k * n * m,):
            raise ValidationError(f"BilinearModel.with_vector: expected {p + k * n * (n + m)} coefficients, got {v.shape}")
        return BilinearModel(vector_to_model(v[:p], a), v[p : p + k * n * n], v[p + k * n * n :], self.w_ref)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping: the affine model's keys plus ``Aw``, ``Fw``, ``w_ref``."""
        return dict(self.affine.to_dict(), Aw=self.Aw.tolist(), Fw=self.Fw.tolist(), w_ref=self.w_ref.tolist(),
                    form="dx/dt = A x + B u + E w + D + sum_j (w_j - w_ref_j) (Aw[j] x + Fw[j] u)")


def _simulate(A: np.ndarray, B: np.ndarray, E: np.ndarray, D: np.ndarray, Aw: np.ndarray, Fw: np.ndarray,
              w_ref: np.ndarray, U: np.ndarray, Wx: np.ndarray, x0: np.ndarray, dt: float) -> np.ndarray:
    """(R, N, n) states; numpy over runs, a loop over samples."""
    R, N, _ = U.shape
    C = Wx - w_ref  # (R, N, k)
    M = A[None, None] + np.einsum("rnj,jab->rnab", C, Aw) * 1.0
    Bk = B[None, None] + np.einsum("rnj,jab->rnab", C, Fw)
    f = np.einsum("rnab,rnb->rna", Bk, U) + Wx @ E.T + D
    M = np.ascontiguousarray(M * dt)
    f = np.ascontiguousarray(f * dt)
    x0 = np.ascontiguousarray(x0, dtype=float)
    if _HAVE_NUMBA:
        return _taylor_numba(M, f, x0)
    return _taylor_numpy(M, f, x0)


def _taylor_numpy(M: np.ndarray, f: np.ndarray, x0: np.ndarray) -> np.ndarray:
    R, N, n = f.shape
    x = np.empty((R, N, n))
    x[:, 0] = x0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N - 1):
            Mk = M[:, k]
            d = np.einsum("rab,rb->ra", Mk, x[:, k]) + f[:, k]
            e = np.einsum("rab,rb->ra", Mk, d)
            g = np.einsum("rab,rb->ra", Mk, e)
            h = np.einsum("rab,rb->ra", Mk, g)
            x[:, k + 1] = x[:, k] + d + e / 2.0 + g / 6.0 + h / 24.0
    return x


try:  # pragma: no cover - which branch runs depends on the installation
    from .._lazy import njit  # through load_numba: the stale-cache check first

    @njit(cache=True)
    def _taylor_numba(M, f, x0):  # type: ignore[no-untyped-def]
        R, N, n = f.shape
        x = np.empty((R, N, n))
        d = np.empty(n)
        e = np.empty(n)
        for r in range(R):
            for i in range(n):
                x[r, 0, i] = x0[r, i]
            for k in range(N - 1):
                # x+ = x + phi(M) (M x + f), phi(M) = I + M/2 + M^2/6 + M^3/24 (Horner)
                for i in range(n):
                    acc = f[r, k, i]
                    for j in range(n):
                        acc += M[r, k, i, j] * x[r, k, j]
                    d[i] = acc
                for i in range(n):
                    e[i] = d[i]
                for c in (4.0, 3.0, 2.0):
                    tmp = np.empty(n)
                    for i in range(n):
                        acc = 0.0
                        for j in range(n):
                            acc += M[r, k, i, j] * e[j]
                        tmp[i] = d[i] + acc / c
                    for i in range(n):
                        e[i] = tmp[i]
                for i in range(n):
                    x[r, k + 1, i] = x[r, k, i] + e[i]
        return x

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _HAVE_NUMBA = False


def simulate_bilinear(model: BilinearModel, experiments: Sequence[Experiment], *, start: str = "measured") -> np.ndarray:
    """Predict runs of equal length open loop, inputs held over each sample: shape (R, N, n)."""
    V, _, x0, dt = stack_runs(list(experiments), model.affine, start=start)
    m, k = model.affine.n_inputs, model.affine.n_exogenous
    a = model.affine
    return _simulate(a.A, a.B, a.E, a.D, model.Aw, model.Fw, model.w_ref, V[:, :, :m], V[:, :, m : m + k], x0, dt)


@dataclass(frozen=True, eq=False)
class BilinearFit:
    """Result of :func:`refine_bilinear`: the model, least_squares' cost and evaluations, wall time [s]."""

    model: BilinearModel
    cost: float
    nfev: int
    seconds: float


def refine_bilinear(
    model: LinearModel | BilinearModel,
    experiments: Sequence[Experiment],
    *,
    options: OutputErrorOptions = OutputErrorOptions(),
) -> BilinearFit:
    """Fit a :class:`BilinearModel` on the open-loop simulation error over whole runs.

    Starts from ``model`` (an affine model, normally already refined by
    :func:`~adaptive_ies.models.output_error.refine_output_error`, whose bilinear terms start at
    zero with ``w_ref`` the mean of the runs' ``w``) and refines every coefficient, as the affine
    refinement does (same residuals, scaling, loss and settings; ``options.hold`` must be "zoh").

    Parameters
    ----------
    model : LinearModel or BilinearModel
        Starting point, with exogenous inputs.
    experiments : sequence of Experiment
        Runs of equal length on one uniform grid.
    options : OutputErrorOptions
        Settings (``stride``, ``max_nfev``, ``loss``, ``start``...).

    Returns
    -------
    BilinearFit
    """
    if options.hold != "zoh":
        raise ValidationError("refine_bilinear holds the inputs over each sample: use OutputErrorOptions(hold='zoh')")
    exps = list(experiments)
    affine = model.affine if isinstance(model, BilinearModel) else model
    V, X, x0, dt = stack_runs(exps, affine, start=options.start, savgol_window=options.savgol_window,
                              savgol_polyorder=options.savgol_polyorder)
    n, m, k = affine.n_states, affine.n_inputs, affine.n_exogenous
    U, Wx = V[:, :, :m], V[:, :, m : m + k]
    if isinstance(model, BilinearModel):
        start = model
    else:
        start = BilinearModel(affine, np.zeros((k, n, n)), np.zeros((k, n, m)), Wx.reshape(-1, k).mean(axis=0))
    scales = X.reshape(-1, n).std(axis=0)
    scales = np.where(scales > 0, scales, 1.0)
    keep = slice(None, None, int(options.stride))
    target = X[:, keep] / scales

    def residuals(theta: np.ndarray) -> np.ndarray:
        b = start.with_vector(theta)
        a = b.affine
        xs = _simulate(a.A, a.B, a.E, a.D, b.Aw, b.Fw, b.w_ref, U, Wx, x0, dt)
        r = (xs[:, keep] / scales - target).ravel()
        r[~np.isfinite(r)] = 1e6
        return np.clip(r, -1e6, 1e6)

    t0 = time.perf_counter()
    sol = least_squares(residuals, start.to_vector(), method="trf", x_scale="jac", max_nfev=int(options.max_nfev),
                        ftol=options.ftol, xtol=options.xtol, loss=options.loss, f_scale=options.f_scale)
    return BilinearFit(start.with_vector(sol.x), float(sol.cost), int(sol.nfev), time.perf_counter() - t0)
