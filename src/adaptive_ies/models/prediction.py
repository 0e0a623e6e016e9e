"""Open-loop prediction of affine models ``dx/dt = A x + B u + E w + D`` on sampled inputs.

Sampled inputs are turned into continuous ones in one of two ways, and the discretization is exact
for each (matrix exponential of an augmented matrix):

* ``"zoh"`` (zero-order hold, the default): every input is held over each sample period, as the
  TEDS runs were produced (the Modelica model was driven by inputs held over each 1 s step);
* ``"linear"`` (first-order hold): every input moves linearly from one sample to the next.

The recursion over samples runs in a numba-compiled loop when numba is installed (the optional
``fast`` extra) and in numpy otherwise; the output-error refinement calls it hundreds of times.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import expm

from ..exceptions import IdentificationError, ValidationError
from .linear import LinearModel

__all__ = ["HOLDS", "discretize", "input_matrix", "propagate", "simulate_open_loop"]

#: Ways of turning sampled inputs into continuous ones.
HOLDS = ("zoh", "linear")


def _check_hold(hold: str) -> str:
    if hold not in HOLDS:
        raise ValidationError(f"hold must be one of {', '.join(HOLDS)}, got {hold!r}")
    return hold


def input_matrix(model: LinearModel) -> np.ndarray:
    """Return ``[B, E, D]`` (n, m + k + 1): the coefficients of the augmented input ``[u; w; 1]``."""
    return np.hstack([model.B, model.E, model.D[:, None]])


def discretize(model: LinearModel, dt: float, hold: str = "zoh") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretization of a model over one sample period.

    With ``v = [u; w; 1]`` the augmented input, one step is
    ``x[k+1] = Ad x[k] + G0 v[k] + G1 (v[k+1] - v[k])``: ``G1`` is zero for ``"zoh"``.

    Parameters
    ----------
    model : LinearModel
        The continuous-time model [time in seconds].
    dt : float
        Sample period [s].
    hold : {"zoh", "linear"}
        How inputs behave between samples.

    Returns
    -------
    Ad : ndarray, shape (n, n)
    G0, G1 : ndarray, shape (n, m + k + 1)
    """
    _check_hold(hold)
    n = model.n_states
    Bv = input_matrix(model)
    q = Bv.shape[1]
    if hold == "zoh":
        M = np.zeros((n + q, n + q))
        M[:n, :n] = model.A
        M[:n, n:] = Bv
        F = expm(M * dt)
        return F[:n, :n], F[:n, n:], np.zeros((n, q))
    # first-order hold: z = [x; v; s] with dv/dt = s = (v[k+1] - v[k]) / dt constant over the step
    M = np.zeros((n + 2 * q, n + 2 * q))
    M[:n, :n] = model.A
    M[:n, n : n + q] = Bv
    M[n : n + q, n + q :] = np.eye(q)
    F = expm(M * dt)
    return F[:n, :n], F[:n, n : n + q], F[:n, n + q :] / dt


def _forced(G0: np.ndarray, G1: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The input term of every step, (S, R, N - 1, n), by matrix products (BLAS)."""
    f = np.matmul(V[None, :, :-1, :], np.transpose(G0, (0, 2, 1))[:, None])
    if np.any(G1):
        f += np.matmul(np.diff(V, axis=1)[None], np.transpose(G1, (0, 2, 1))[:, None])
    return f


def _recursion_numpy(Ad: np.ndarray, f: np.ndarray, x0: np.ndarray) -> np.ndarray:
    S, R, N1, n = f.shape
    x = np.empty((S, R, N1 + 1, n))
    x[:, :, 0] = x0[None]
    AdT = np.transpose(Ad, (0, 2, 1))[:, None]
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N1):
            x[:, :, k + 1] = np.matmul(x[:, :, k, None, :], AdT)[:, :, 0] + f[:, :, k]
    return x


try:  # pragma: no cover - which branch runs depends on the installation
    from .._lazy import njit  # through load_numba: the stale-cache check first

    @njit(cache=True)
    def _recursion_numba(Ad, f, x0):  # type: ignore[no-untyped-def]
        S, R, N1, n = f.shape
        x = np.empty((S, R, N1 + 1, n))
        for s in range(S):
            for r in range(R):
                for i in range(n):
                    x[s, r, 0, i] = x0[r, i]
                for k in range(N1):
                    for i in range(n):
                        acc = f[s, r, k, i]
                        for j in range(n):
                            acc += Ad[s, i, j] * x[s, r, k, j]
                        x[s, r, k + 1, i] = acc
        return x

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _HAVE_NUMBA = False


def propagate(Ad: np.ndarray, G0: np.ndarray, G1: np.ndarray, V: np.ndarray, x0: np.ndarray, *,
              compiled: bool = True) -> np.ndarray:
    """Run the discrete recursion of :func:`discretize` for S models on R runs at once.

    Parameters
    ----------
    Ad : ndarray, shape (S, n, n)
    G0, G1 : ndarray, shape (S, n, q)
    V : ndarray, shape (R, N, q)
        Augmented inputs ``[u, w, 1]`` of each run.
    x0 : ndarray, shape (R, n)
        Initial state of each run.
    compiled : bool
        Run the recursion compiled by numba (fast for many models and runs); False: in numpy,
        which costs no compiling on first use (for a single short prediction).

    Returns
    -------
    ndarray, shape (S, R, N, n)
        Non-finite where a model blows up (the caller decides what that means).
    """
    Ad, G0, G1, V, x0 = (np.ascontiguousarray(a, dtype=float) for a in (Ad, G0, G1, V, x0))
    f = np.ascontiguousarray(_forced(G0, G1, V))
    if compiled and _HAVE_NUMBA:
        return _recursion_numba(Ad, f, x0)
    return _recursion_numpy(Ad, f, x0)


def simulate_open_loop(
    models: LinearModel | Sequence[LinearModel],
    t: np.ndarray,
    u: np.ndarray,
    x0: np.ndarray,
    w: np.ndarray | None = None,
    *,
    hold: str = "zoh",
    compiled: bool = True,
) -> np.ndarray:
    """Predict states open loop from ``x0`` under measured inputs, for one model or many.

    Exact for inputs held over each sample (``hold="zoh"``, the default) or moving linearly
    between samples (``hold="linear"``) on a uniform grid.

    Parameters
    ----------
    models : LinearModel or sequence of LinearModel
        The model(s); all of the same size.
    t : ndarray, shape (N,)
        Uniform time grid [s].
    u : ndarray, shape (N, m)
        Inputs [input units].
    x0 : ndarray, shape (n,)
        Initial state [state units].
    w : ndarray, shape (N, k), optional
        Measured exogenous inputs, needed when the models have ``E`` columns.
    hold : {"zoh", "linear"}
        How inputs behave between samples.
    compiled : bool
        See :func:`propagate`.

    Returns
    -------
    ndarray, shape (N, n) for one model, (S, N, n) for S models

    Raises
    ------
    IdentificationError
        The prediction overflowed (a model far too unstable for the horizon).
    """
    _check_hold(hold)
    single = isinstance(models, LinearModel)
    ms = [models] if single else list(models)
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    k = ms[0].n_exogenous
    if k:
        if w is None:
            raise ValidationError(f"the model has exogenous inputs ({', '.join(ms[0].exogenous)}): give w")
        w = np.asarray(w, float).reshape(t.size, k)
    else:
        w = np.zeros((t.size, 0))
    dt = float(t[1] - t[0])
    parts = [discretize(mod, dt, hold) for mod in ms]
    Ad, G0, G1 = (np.stack([p[i] for p in parts]) for i in range(3))
    V = np.hstack([u, w, np.ones((t.size, 1))])[None]
    x = propagate(Ad, G0, G1, V, np.asarray(x0, float)[None], compiled=compiled)[:, 0]
    if not np.all(np.isfinite(x)):
        raise IdentificationError("open-loop prediction overflowed: a model is far too unstable for this horizon")
    return x[0] if single else x
