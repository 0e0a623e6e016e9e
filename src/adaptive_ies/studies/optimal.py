"""``optimal``: the clairvoyant bound of a study point, with the matched nonlinearity and a disk cache.

For a linear plant the bound is one linear program (:func:`~adaptive_ies.control.optimal.tracking_bound`).
With a matched nonlinearity ``B_r theta_nl phi(x)`` the problem is not convex, and
:func:`optimal_bound` runs a sequential convex programme of fixed-point type (multiple shooting):

1. iteration 0 freezes the nonlinearity's increment over each interval at its value along the
   reference, ``g_k = Gamma_k B_r theta_nl (phi(x_ref,k) + phi(x_ref,k+1)) / 2`` (wherever the
   optimum tracks, that is where the plant is), and solves the linear program with it;
2. each next programme freezes the shooting defects along the last programme's own trajectory,
   ``g_k = F(x_k, u_k) - Ad_k x_k - Bd_k u_k - Gamma_k D`` (``F`` the nonlinear flow over the
   interval from ``x_k`` with ``u_k`` held, RK4 with 20 steps, every interval at once);
3. the ``residual`` of a programme, ``max_k,i |x_{k+1} - F(x_k, u_k)|_i / span_i``, says how far its
   trajectory is from one the plant follows; the programme stops below :data:`RESIDUAL_TOL` or after
   :data:`MAX_ITERATIONS` and keeps the iterate with the least residual.

At a residual of 0 the trajectory is the plant's and its ``wmae`` an achievable value (a local
optimum: an upper bound on the true limit, so a controller may come below it); the record states
the residual beside it. The start is the reference rather than the clipped LQR's trajectory: above
mu = 1.1 the clipped LQR ends at the input limits, far from where the optimum goes. The same inputs
replayed open loop through the package's integrator (``wmae_open_loop_replay``) drift from the
trajectory: ``B_r theta sin(x)`` with ``Q_ghx`` in kW makes the plant locally unstable (growth rates
up to about 0.05 1/s where ``cos(Q_ghx) > 0``), so following it needs feedback.

The bounds are cached on disk (``.npz``), keyed by a SHA-256 of everything they depend on: the
plant's matrices, nonlinearity and basis names, the reference's times and states, the actuators,
the initial state, the method and :data:`CACHE_VERSION`. The folder is ``$ADAPTIVE_IES_CACHE``
(or ``$XDG_CACHE_HOME/adaptive-ies``, else ``~/.cache/adaptive-ies``) under ``optimal/``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..control.discrete import zoh
from ..control.optimal import TrackingBound, tracking_bound, travel_budget, weighted_mae
from ..exceptions import ValidationError
from ..models.actuators import Actuators
from ..models.data import ReferenceTrajectory
from ..models.plant import Plant
from ..online.sampled import simulate_sampled

__all__ = ["CACHE_VERSION", "MAX_ITERATIONS", "Replay", "cache_folder", "optimal_bound"]

#: Part of every cache key: change it when the formulation changes.
CACHE_VERSION = "optimal-4"
#: Linear programmes of the sequential convex programme at most (iteration 0 included).
MAX_ITERATIONS = 4
#: The programme stops when its trajectory follows the plant to within this share of each state's
#: span per sample (the largest shooting residual ``|x_{k+1} - F(x_k, u_k)| / span``).
RESIDUAL_TOL = 1e-4


def cache_folder() -> Path:
    """The bound cache's folder: ``$ADAPTIVE_IES_CACHE/optimal``, else the user cache (see module)."""
    root = os.environ.get("ADAPTIVE_IES_CACHE")
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = str(Path(base) / "adaptive-ies")
    return Path(root) / "optimal"


class Replay:
    """A ``step()`` controller that plays given inputs back, one per sample (open loop).

    Parameters
    ----------
    t : ndarray (N,)
        Sample times [s].
    u : ndarray (N, m)
        The input to hold from each sample [input units].
    """

    def __init__(self, t: np.ndarray, u: np.ndarray):
        self._t, self._u = np.asarray(t, float), np.asarray(u, float)
        self.name = "optimal"

    def step(self, t: float, x: Any, x_ref: Any, u_ref: Any) -> np.ndarray:
        """The input stored for the sample at time ``t``."""
        k = int(np.searchsorted(self._t, t))
        if k >= self._t.size or not np.isclose(self._t[k], t):
            raise ValidationError(f"Replay: no stored input at t = {t} s")
        return self._u[k].copy()


def _key(plant: Plant, reference: ReferenceTrajectory, actuators: Actuators, x0: np.ndarray, method: str,
         max_iterations: int, travel: np.ndarray | None = None) -> str:
    h = hashlib.sha256(CACHE_VERSION.encode())
    for arr in (plant.model.A, plant.model.B, plant.model.D, plant.nominal.B, plant.theta_nl, reference.t,
                reference.x_ref, x0, *actuators.kernel_arrays()):
        a = np.ascontiguousarray(np.asarray(arr, float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps([list(plant.basis.names), method, int(max_iterations) if plant.has_nonlinearity else 0]).encode())
    if travel is not None:  # absent from the keys of the bounds without a budget, so theirs stay valid
        h.update(b"travel" + np.ascontiguousarray(travel, float).tobytes())
    return h.hexdigest()[:32]


def _simulate(plant: Plant, reference: ReferenceTrajectory, actuators: Actuators, u: np.ndarray,
              x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plant's states at the samples under the held inputs ``u``, and the inputs it applied."""
    res = simulate_sampled([plant], [Replay(reference.t, u)], reference, actuators=actuators, x0=x0)
    run = res.runs[0]
    return run.x, run.u


def _frozen_at_reference(plant: Plant, reference: ReferenceTrajectory) -> np.ndarray:
    """``Gamma_k B_r theta_nl phi(x_ref,k)``: the nonlinearity held at the reference over each interval."""
    model, t = plant.model, reference.t
    f = plant.basis(reference.x_ref) @ np.asarray(plant.theta_nl, float).T @ plant.nominal.B.T  # (N, n)
    out = np.empty((t.size - 1, model.n_states))
    zs: dict[float, Any] = {}
    for k, dt in enumerate(np.diff(t)):
        z = zs.setdefault(round(float(dt), 12), zoh(model, float(dt)))
        out[k] = z.Gamma @ (0.5 * (f[k] + f[k + 1]))
    return out


def _record(bound: TrackingBound, method: str, info: dict[str, Any]) -> dict[str, Any]:
    return {"wmae": bound.wmae, "mae": bound.mae.tolist(), "span": bound.span.tolist(), "method": method,
            "status": bound.status, "solve_s": bound.solve_s, **info}


def optimal_bound(
    plant: Plant,
    reference: ReferenceTrajectory,
    actuators: Actuators,
    *,
    x0: Any = None,
    method: str = "highs",
    max_iterations: int = MAX_ITERATIONS,
    cache: bool | str | os.PathLike[str] = True,
    travel: Any = None,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """The clairvoyant optimum of ``plant`` on ``reference`` within ``actuators``, cached on disk.

    Parameters
    ----------
    plant : Plant
        The plant; with a matched nonlinearity the sequential convex programme of the module runs.
    reference : ReferenceTrajectory
        Sample times [s] and ``x_ref``.
    actuators : Actuators
        Magnitude and rate limits (no lag).
    x0 : array_like (n,), optional
        Initial state; ``x_ref`` at the first sample if omitted.
    method : str
        :func:`scipy.optimize.linprog`'s HiGHS method.
    max_iterations : int
        Linear programmes of the sequential programme at most (>= 1).
    cache : bool or path
        ``True``: the folder of :func:`cache_folder`; a path: that folder; ``False``: no cache.
    travel : array_like (m,), optional
        A budget on each input's travel over the run [input units] (``inf``: none): the limit of a
        controller allowed to move each input only so far
        (:func:`~adaptive_ies.control.optimal.tracking_bound`'s ``travel``).

    Returns
    -------
    record : dict
        ``wmae``, ``mae`` [state units], ``span``, ``method`` (``"lp"`` or ``"scp"``), ``status``,
        ``solve_s`` [s] (the computation, 0 when read from the cache), ``cached``; for ``"scp"`` also
        ``iterations`` (per iterate: ``wmae_simulated``, ``wmae_lp``), ``gap`` (simulated minus
        predicted at the best iterate), ``best_iteration`` and ``kind = "achievable (upper bound)"``.
    x, u : ndarray (N, n), (N, m)
        The optimal trajectory and inputs (for ``"scp"``: the best iterate as the plant followed it).

    Raises
    ------
    ValidationError
        Bad arguments (see :func:`~adaptive_ies.control.optimal.tracking_bound`), a plant with a
        disturbance ``d(t)`` or measured exogenous inputs.
    """
    if not isinstance(plant, Plant):
        raise ValidationError(f"optimal_bound: expected a Plant, got {type(plant).__name__}")
    if plant.disturbance is not None or plant.model.n_exogenous:
        raise ValidationError("optimal_bound: plants with a disturbance d(t) or measured exogenous inputs are not supported")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise ValidationError(f"optimal_bound: max_iterations must be a whole number >= 1, got {max_iterations!r}")
    n = plant.n_states
    x_start = np.asarray(reference.x_ref[0] if x0 is None else x0, float).reshape(-1)
    if x_start.shape != (n,) or not np.all(np.isfinite(x_start)):
        raise ValidationError(f"optimal_bound: x0 must be {n} finite numbers")
    folder: Path | None = None
    if cache is True:
        folder = cache_folder()
    elif cache is not False and cache is not None:
        folder = Path(cache)
    budget = None if travel is None else travel_budget(travel, plant.model.n_inputs)
    key = _key(plant, reference, actuators, x_start, method, max_iterations, budget)
    path = None if folder is None else folder / f"{key}.npz"
    if path is not None and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as f:
                record = json.loads(str(f["record"]))
                return {**record, "cached": True, "solve_s": 0.0, "computed_s": record["solve_s"]}, f["x"], f["u"]
        except (OSError, KeyError, ValueError):
            pass  # an unreadable entry is computed again and overwritten
    start = time.perf_counter()
    if not plant.has_nonlinearity:
        bound = tracking_bound(plant.model, reference, actuators, x0=x_start, method=method, travel=budget)
        record = _record(bound, "lp", {"kind": "exact (linear programme)"})
        x, u = bound.x, bound.u
    else:
        record, x, u = _scp(plant, reference, actuators, x_start, method, int(max_iterations), budget)
    record["solve_s"] = time.perf_counter() - start
    if budget is not None:
        record["travel_budget"] = budget.tolist()
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, record=np.array(json.dumps(record)), x=x, u=u)
            os.replace(tmp, path)
        except OSError:
            pass  # a read-only cache only costs the computation next time
    return {**record, "cached": False}, x, u


def _shooting_defects(plant: Plant, t: np.ndarray, x: np.ndarray, u: np.ndarray, substeps: int = 20) -> np.ndarray:
    """``g_k = F(x_k, u_k) - Ad_k x_k - Bd_k u_k - Gamma_k D``: the nonlinear flow over each interval
    from ``x_k`` with ``u_k`` held (classical RK4, ``substeps`` per interval, all intervals at once)
    minus the linear part's exact map: the increment the linear programme must add to follow the plant."""
    model, nom = plant.model, plant.nominal
    theta = np.asarray(plant.theta_nl, float)
    K = t.size - 1
    h = (np.diff(t) / substeps)[:, None]
    drive = u[:K] @ model.B.T + model.D

    def f(z: np.ndarray) -> np.ndarray:
        return z @ model.A.T + drive + plant.basis(z) @ theta.T @ nom.B.T

    z = np.array(x[:K], float)
    for _ in range(substeps):
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z - _increments_linear(plant, t, x, u)


def _increments_linear(plant: Plant, t: np.ndarray, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``Ad_k x_k + Bd_k u_k + Gamma_k D`` per interval."""
    model = plant.model
    out = np.empty((t.size - 1, model.n_states))
    zs: dict[float, Any] = {}
    for k, dt in enumerate(np.diff(t)):
        z = zs.setdefault(round(float(dt), 12), zoh(model, float(dt)))
        out[k] = z.Ad @ x[k] + z.Bd @ u[k] + z.Gamma @ model.D
    return out


def _scp(plant: Plant, reference: ReferenceTrajectory, actuators: Actuators, x0: np.ndarray, method: str,
         max_iterations: int, travel: np.ndarray | None = None) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    span = np.ptp(reference.x_ref, axis=0)
    g = _frozen_at_reference(plant, reference)
    history: list[dict[str, float]] = []
    best: tuple[float, int, TrackingBound, float] | None = None
    status = ""
    for it in range(max_iterations):
        bound = tracking_bound(plant.model, reference, actuators, x0=x0, disturbance=g, span=span, method=method,
                               travel=travel)
        status = bound.status
        g_new = _shooting_defects(plant, reference.t, bound.x, bound.u)
        # how far the programme's trajectory is from one the plant follows: x_{k+1} - F(x_k, u_k) = g - g_new
        residual = float(np.max(np.abs(g - g_new) / span))
        history.append({"wmae_lp": bound.wmae, "residual": residual})
        if best is None or residual < best[3]:
            best = (bound.wmae, it, bound, residual)
        if residual <= RESIDUAL_TOL:
            break
        g = g_new
    assert best is not None
    w, it, bound, residual = best
    x, u = bound.x, bound.u
    # the same inputs open loop through the package's integrator, for information: the matched sin(x)
    # makes the plant locally unstable, so an open-loop replay drifts from the programme's trajectory
    xs, _ = _simulate(plant, reference, actuators, u, x0)
    record = {"wmae": w, "mae": bound.mae.tolist(), "span": span.tolist(), "method": "scp", "status": status,
              "kind": ("local optimum of a fixed-point sequential convex programme (multiple shooting): the "
                       "trajectory follows the plant to within `residual` per sample"),
              "iterations": history, "best_iteration": it, "residual": residual, "gap": residual,
              "wmae_open_loop_replay": weighted_mae(np.mean(np.abs(xs - reference.x_ref), axis=0), span)}
    return record, x, u
