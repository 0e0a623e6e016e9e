"""A sampled-data closed loop for the baselines: a controller with ``step()`` against an affine plant.

The plant ``dx/dt = A x + B u + E w + D + d`` is advanced exactly over each sample interval with the
input held (zero-order hold, :func:`~adaptive_ies.control.discrete.zoh`); the controller is called
at every sample time. This is the plain stepping that the MPC and PID baselines need before they are
wired into the package's simulation layer; it knows nothing of MRAC.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..exceptions import ValidationError
from ..models.linear import LinearModel
from ..validation import as_matrix, as_time_grid, as_vector
from .discrete import zoh

__all__ = ["SampledController", "ZOHRun", "is_uniform", "reference_preview", "simulate_zoh"]


class SampledController(Protocol):
    """What :func:`simulate_zoh` needs: ``step(t, x, x_ref, u_ref) -> u`` (and optionally ``counts``)."""

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any) -> np.ndarray:  # pragma: no cover - protocol
        """Return the input to hold from ``t`` to the next call."""


@dataclass(frozen=True, eq=False)
class ZOHRun:
    """A sampled closed-loop run.

    Parameters
    ----------
    t : ndarray (T,)
        Sample times [s].
    x : ndarray (T, n)
        Plant state at the samples (before the controller's call at that time).
    u : ndarray (T - 1, m)
        Input held over each interval ``[t_k, t_{k+1})``.
    counts : dict
        The controller's ``counts`` at the end (solver outcomes for the MPC), empty if it has none.
    status : list of str
        The controller's ``last_status`` after each call, when it has one.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)
    status: list[str] = field(default_factory=list)


def reference_preview(t: np.ndarray, arr: np.ndarray, i: int, rows: int, Ts: float, sliced: bool) -> np.ndarray:
    """Rows of ``arr`` (samples at ``t`` [s]) at ``t[i], t[i] + Ts, ...``: ``rows`` of them, held after ``t[-1]``.

    ``sliced`` (the grid is spaced ``Ts`` apart, see :func:`is_uniform`): a slice of ``arr`` (the rows
    past the end are left to the controller's padding); otherwise linear interpolation.
    """
    if sliced:
        return arr[i:i + rows]
    tq = np.minimum(t[i] + Ts * np.arange(rows), t[-1])
    return np.column_stack([np.interp(tq, t, arr[:, j]) for j in range(arr.shape[1])])


def is_uniform(t: np.ndarray, Ts: float) -> bool:
    """True when the sample times ``t`` [s] are spaced ``Ts`` apart (to 1e-9 relative)."""
    return bool(np.allclose(np.diff(t), Ts, rtol=1e-9, atol=0.0))


def _samples(name: str, value: Any, T: int, cols: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == cols:
        arr = np.repeat(arr[None, :], T, axis=0)
    return as_matrix(name, arr, (T, cols))


def simulate_zoh(controller: SampledController, plant: LinearModel, t: Any, x_ref: Any, u_ref: Any, x0: Any, *,
                 w: Any = None, disturbance: Any = None, preview: bool = True) -> ZOHRun:
    """Run ``controller`` in closed loop with ``plant`` at the sample times ``t``.

    Parameters
    ----------
    controller : object with ``step(t, x, x_ref, u_ref, ...)``
        E.g. :class:`~adaptive_ies.control.mpc.MPCController` or :class:`~adaptive_ies.control.pid.PIDController`.
    plant : LinearModel
        The true plant (may differ from the controller's model).
    t : array_like (T,)
        Strictly increasing sample times [s].
    x_ref, u_ref : array_like (T, n) and (T, m), or one row held constant
        References at the samples.
    x0 : array_like (n,)
        Plant state at ``t[0]``.
    w : array_like (T, k) or (k,), optional
        Exogenous inputs at the samples (held over each interval), for the plant and the controller.
    disturbance : array_like (n,), optional
        Constant additive rate on the plant [state units / s]: a model error the controller does not know.
    preview : bool
        Give a controller with a horizon ``N`` and period ``Ts`` (the MPC) the references at
        ``t_k, t_k + Ts, ...`` (its preview: slices of the arrays when ``t`` is spaced ``Ts`` apart,
        linear interpolation otherwise, held after ``t[-1]``); otherwise only the current sample.

    Returns
    -------
    ZOHRun
    """
    if not isinstance(plant, LinearModel):
        raise ValidationError(f"simulate_zoh: plant must be a LinearModel, got {type(plant).__name__}")
    t = as_time_grid("t", t)
    T, n, m, k = t.size, plant.n_states, plant.n_inputs, plant.n_exogenous
    xr = _samples("x_ref", x_ref, T, n)
    ur = _samples("u_ref", u_ref, T, m)
    wv = _samples("w", w, T, k) if k else None
    dist = np.zeros(n) if disturbance is None else as_vector("disturbance", disturbance, n)
    x = np.empty((T, n))
    x[0] = as_vector("x0", x0, n)
    u = np.empty((T - 1, m))
    horizon = int(getattr(controller, "N", 0)) if preview else 0
    Ts = float(getattr(controller, "Ts", 0.0))
    sliced = horizon == 0 or is_uniform(t, Ts)

    def window(arr: np.ndarray | None, i: int, rows: int) -> np.ndarray | None:
        return None if arr is None else reference_preview(t, arr, i, rows, Ts, sliced)

    cache: dict[float, Any] = {}
    status: list[str] = []
    for i in range(T - 1):
        extra = {}
        if wv is not None and getattr(controller, "k", 0):  # only a controller with a model of w gets it
            extra["w"] = window(wv, i, horizon) if horizon else wv[i]
        if horizon:
            u[i] = controller.step(t[i], x[i], window(xr, i, horizon + 1), window(ur, i, horizon), **extra)
        else:
            u[i] = controller.step(t[i], x[i], xr[i], ur[i], **extra)
        if hasattr(controller, "last_status"):
            status.append(str(controller.last_status))
        dt = float(t[i + 1] - t[i])
        z = cache.get(dt)
        if z is None:
            z = cache[dt] = zoh(plant, dt)
        rate = plant.D + dist + (plant.E @ wv[i] if wv is not None else 0.0)
        x[i + 1] = z.Ad @ x[i] + z.Bd @ u[i] + z.Gamma @ rate
    counts = dict(getattr(controller, "counts", {}) or {})
    return ZOHRun(t, x, u, counts, status)
