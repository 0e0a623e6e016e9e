"""Reference governors: the reference bent into one the plant can follow within the actuators.

A reference governor (survey: Garone, Di Cairano & Kolmanovsky, "Reference and command governors for
systems with constraints", Automatica 75, 2017) sits between the reference and a controller that
tracks it, and replaces the reference ``r_k`` by a governed one ``v_k`` that is *admissible*: with
``v_k`` held from now on, the predicted loop keeps every command within the actuators' magnitude
limits and rate limits (inputs held over each sample of ``Ts``) over the horizon, and its steady
state within the magnitude limits shrunk by ``epsilon`` of each range (the tightening that makes
the finite horizon an inner approximation of the maximal admissible set; Gilbert & Tan, IEEE TAC
36(9), 1991). This is the scalar reference governor (Gilbert & Kolmanovsky):

    v_k = v_{k-1} + kappa_k (r_k - v_{k-1}),      kappa_k in [0, 1] as large as admissible;

``kappa = 1`` passes the reference through unchanged.

The prediction model is the loop a designer knows: the nominal model under the nominal LQR tracker
``u = -K (x - x_ref) + u_ref``, discretised exactly by zero-order hold. The loop sees the reference
only through the feed-forward command ``w = K x_ref + u_ref`` (the ``r`` that drives the MRAC and
L1 reference models), so the constraints are written in ``w``; the governed pair is the blend
``v_{k-1} + kappa (r_k - v_{k-1})`` of ``(x_ref, u_ref)``, whose ``w`` is the same blend. The
plant's matched uncertainty enters as an input-equivalent disturbance ``sigma`` estimated from the
last sample's prediction error, ``Bd^+ (x_k - Ad x_{k-1} - Bd u_{k-1} - Gamma D)`` (``u_{k-1}``
the applied input), low-pass filtered. With ``compensation`` (a law that cancels the matched
uncertainty: L1, an offset-free MPC) the predicted command is the nominal loop's minus ``sigma``;
without it (a fixed-gain or slowly adapting law) the predicted state carries ``Bd sigma``.

Where no ``kappa`` is admissible (``v_{k-1}`` itself no longer is: the estimate moved, the model is
wrong), the governor takes the ``kappa`` of least worst violation (the rows per range or per rate
step) and counts the sample as ``inadmissible``.

Why the scalar governor: the loop is sampled at 1 s and the actuators limit the held input and its
change per sample. The discrete governor's test is exact for the linear prediction model at those
samples and takes rate limits as linear constraints on the predicted commands; every constraint is
affine in ``kappa``, so ``kappa`` is a closed-form ratio (a one-dimensional linear programme) with
no online solver. The explicit reference governor (Nicotra & Garone, IEEE CSM 38(5), 2018) is a
continuous-time law whose safety margin comes from Lyapunov level sets, which bound magnitude
constraints but not the change of a held input per sample. A command governor (the admissible
``v`` nearest to ``r_k``, Bemporad, Casavola & Mosca, IEEE TAC 42(3), 1997) was tried on the real
data and is not offered: where the tracking is infeasible it found no admissible ``v`` in most
samples either, and its fallback (the first command kept in range) lost the task (docs/deploy-results.md).

:class:`~adaptive_ies.online.governed.Governed` is how any controller wears one (a step controller
or an MRAC or L1 :class:`~adaptive_ies.control.mrac.Controller`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import DesignError, ValidationError
from ..models.actuators import Actuators
from ..models.linear import LinearModel
from ..validation import as_instance, as_matrix, as_scalar, as_step_time, as_vector, settings_table
from .discrete import ZOHModel, zoh

__all__ = ["GOVERNOR_KEYS", "GovernorSettings", "ReferenceGovernor", "governor_settings"]

#: The most samples an automatic horizon may take (the prediction matrices grow with it).
MAX_HORIZON = 5000


@dataclass(frozen=True)
class GovernorSettings:
    """Design of the scalar reference governor.

    Parameters
    ----------
    sample_time : float
        ``Ts`` [s]: the prediction model's sample and the rate limits' interval (1 s for TEDS).
    horizon : int or None
        Predicted samples ``N``; ``None`` takes the smallest ``N`` with ``rho(Phi)^N <= decay``
        (``Phi = Ad - Bd K``), so the horizon covers the loop's transient.
    decay : float
        In (0, 1): the share of the slowest mode left at the automatic horizon's end.
    epsilon : float
        In [0, 0.5): the steady state's margin inside each magnitude range, as a share of the range.
    compensation : bool
        The governed controller cancels the matched uncertainty: the predicted command is the
        nominal loop's minus ``sigma``. ``False``: the predicted state carries ``Bd sigma``.
    estimate_gain : float
        In [0, 1]: each sample the estimate ``sigma`` closes this share of its gap to the last
        sample's prediction error (1: the last error itself; 0: no estimate, ``sigma = 0``).
    """

    sample_time: float = 1.0
    horizon: int | None = None
    decay: float = 1e-2
    epsilon: float = 0.01
    compensation: bool = True
    estimate_gain: float = 0.5


#: The keys of a ``[governor]`` table and the type each takes (:func:`governor_settings`).
GOVERNOR_KEYS = {"sample_time": "number", "horizon": "int", "decay": "number", "epsilon": "number",
                 "compensation": "bool", "estimate_gain": "number"}


def governor_settings(table: Mapping[str, Any] | None = None, path: str = "governor") -> GovernorSettings:
    """:class:`GovernorSettings` from a mapping (a scenario's ``[governor]`` table), every key checked.

    Parameters
    ----------
    table : mapping, optional
        Keys of :data:`GOVERNOR_KEYS`; the defaults for those left out.
    path : str
        The table's name in error messages.

    Raises
    ------
    ValidationError
        An unknown key (the message lists the allowed ones), a value of the wrong type, or out of range.
    """
    table = settings_table(path, table, GOVERNOR_KEYS, {"int": "a whole number of samples"})
    s = GovernorSettings(**table)
    _check_settings(s, path)
    return s


def _check_settings(s: GovernorSettings, path: str = "GovernorSettings") -> None:
    as_scalar(f"{path}.sample_time", s.sample_time, minimum=0.0, strict=True)
    if s.horizon is not None and (isinstance(s.horizon, bool) or not isinstance(s.horizon, (int, np.integer))
                                  or not 1 <= s.horizon <= MAX_HORIZON):
        raise ValidationError(f"{path}.horizon: a whole number of samples in 1..{MAX_HORIZON} (or None for the "
                              f"loop's settling time), got {s.horizon!r}")
    d = as_scalar(f"{path}.decay", s.decay, minimum=0.0, strict=True)
    if d >= 1:
        raise ValidationError(f"{path}.decay: must lie in (0, 1), got {d:g}")
    e = as_scalar(f"{path}.epsilon", s.epsilon, minimum=0.0)
    if e >= 0.5:
        raise ValidationError(f"{path}.epsilon: the steady state's margin must lie in [0, 0.5) of each range, got {e:g}")
    g = as_scalar(f"{path}.estimate_gain", s.estimate_gain, minimum=0.0)
    if g > 1:
        raise ValidationError(f"{path}.estimate_gain: must lie in [0, 1], got {g:g}")
    if not isinstance(s.compensation, (bool, np.bool_)):
        raise ValidationError(f"{path}.compensation: expected true or false, got {s.compensation!r}")


class ReferenceGovernor:
    """The scalar reference governor on a nominal model under an LQR tracker (the module's description).

    Parameters
    ----------
    model : LinearModel
        The designer's model (no measured exogenous inputs).
    K : array_like (m, n)
        The tracker's gain: ``u = -K (x - x_ref) + u_ref``. ``Ad - Bd K`` must be stable (Schur).
    actuators : Actuators
        Finite magnitude limits; rate limits (``inf`` for none) [input units, per s].
    settings : GovernorSettings
        The design.

    Attributes
    ----------
    horizon : int
        The predicted samples ``N``.
    kappa : float
        The last call's ``kappa`` (``nan`` before the first).
    counts : dict
        ``admissible``: samples with an admissible ``kappa``; ``inadmissible``: samples without one,
        where the ``kappa`` of least violation was taken.
    """

    def __init__(self, model: LinearModel, K: Any, actuators: Actuators,
                 settings: GovernorSettings = GovernorSettings()):
        as_instance("ReferenceGovernor", "model", model, LinearModel, "a LinearModel")
        as_instance("ReferenceGovernor", "settings", settings, GovernorSettings)
        as_instance("ReferenceGovernor", "actuators", actuators, Actuators, "an Actuators object")
        if model.n_exogenous:
            raise ValidationError("ReferenceGovernor: the prediction model has measured exogenous inputs; the governor "
                                  "holds the reference only (give a model without E)")
        _check_settings(settings)
        n, m = model.n_states, model.n_inputs
        if np.size(actuators.lower) != m:
            raise ValidationError(f"ReferenceGovernor: the actuators have {np.size(actuators.lower)} inputs, the model {m}")
        lo, hi = np.asarray(actuators.lower, float), np.asarray(actuators.upper, float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValidationError("ReferenceGovernor: the actuators need finite magnitude limits (what is there to govern?)")
        self.model, self.settings, self.n, self.m = model, settings, n, m
        self.K = as_matrix("ReferenceGovernor.K", K, (m, n))
        self.Ts = float(settings.sample_time)
        self.lower, self.upper = lo, hi
        self.rate = np.full(m, np.inf) if actuators.rate is None else np.asarray(actuators.rate, float)
        self.zoh: ZOHModel = zoh(model, self.Ts)
        z = self.zoh
        Phi = z.Ad - z.Bd @ self.K
        rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
        if not rho < 1.0:
            raise DesignError(f"ReferenceGovernor: the predicted loop Ad - Bd K is not stable (spectral radius {rho:.6g} "
                              ">= 1); a reference governor needs a stabilising tracker")
        if settings.horizon is None:
            N = 1 if rho == 0.0 else int(math.ceil(math.log(settings.decay) / math.log(rho)))
            if N > MAX_HORIZON:
                raise DesignError(f"ReferenceGovernor: the loop settles too slowly (spectral radius {rho:.6g} needs "
                                  f"{N} samples to decay to {settings.decay:g}); give horizon= or a faster tracker")
        else:
            N = int(settings.horizon)
        self.horizon = max(N, 1)
        self._build(Phi)
        self._bd_pinv = np.linalg.pinv(z.Bd)
        self._zoh_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.reset()

    # ------------------------------------------------------------------ design
    def _build(self, Phi: np.ndarray) -> None:
        """The constraints ``G p <= g`` on ``p = [x (n), w (m), sigma (m), u_prev (m), 1]``, each row
        divided by its input's range (magnitude rows) or rate step (rate rows)."""
        n, m, N, z = self.n, self.m, self.horizon, self.zoh
        c = 1.0 if self.settings.compensation else 0.0
        P = n + 3 * m + 1
        iw, isg, iup = n, n + m, n + 2 * m
        # the predicted state X_j p and command U_j p under u = -K x + w - c sigma
        drive = np.zeros((n, P))
        drive[:, iw:iw + m] = z.Bd
        drive[:, isg:isg + m] = (1.0 - c) * z.Bd
        drive[:, -1] = z.Gamma @ self.model.D
        ff = np.zeros((m, P))
        ff[:, iw:iw + m] = np.eye(m)
        ff[:, isg:isg + m] = -c * np.eye(m)
        X = np.zeros((n, P))
        X[:, :n] = np.eye(n)
        U = np.empty((N, m, P))
        for j in range(N):
            U[j] = -self.K @ X + ff
            X = Phi @ X + drive
        Us = -self.K @ np.linalg.solve(np.eye(n) - Phi, drive) + ff  # the steady state: independent of x
        first = U[0].copy()
        first[:, iup:iup + m] -= np.eye(m)  # U_0 - u_prev
        width, step = self.upper - self.lower, self.rate * self.Ts
        eps = self.settings.epsilon * width
        blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = [
            ("magnitude", U.reshape(N * m, P), np.tile(self.upper, N), np.tile(width, N)),
            ("magnitude", -U.reshape(N * m, P), -np.tile(self.lower, N), np.tile(width, N)),
            ("steady", Us, self.upper - eps, width), ("steady", -Us, -(self.lower + eps), width),
            ("first_rate", first, step, step), ("first_rate", -first, step, step)]
        if N > 1:
            dU = np.diff(U, axis=0).reshape((N - 1) * m, P)
            blocks += [("rate", dU, np.tile(step, N - 1), np.tile(step, N - 1)),
                       ("rate", -dU, np.tile(step, N - 1), np.tile(step, N - 1))]
        G, g, kind = [], [], []
        for name, Gb, gb, sb in blocks:
            keep = np.isfinite(gb)  # no rate limit: no row
            G.append(Gb[keep] / sb[keep, None])
            g.append(gb[keep] / sb[keep])
            kind += [name] * int(keep.sum())
        self._G, self._g = np.vstack(G), np.concatenate(g)
        self._kind = np.array(kind)
        self._first = np.flatnonzero(self._kind == "first_rate")
        self._Gw = np.ascontiguousarray(self._G[:, iw:iw + m])
        self._idx = (iw, isg, iup)
        self._P = P

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the governed reference, the estimate and the counts (a new run)."""
        self._v: np.ndarray | None = None
        self._sigma = np.zeros(self.m)
        self._t: float | None = None
        self._x: np.ndarray | None = None
        self.counts = {"admissible": 0, "inadmissible": 0}
        self.kappa = float("nan")
        self._kappas: list[float] = []

    @property
    def sigma(self) -> np.ndarray:
        """The matched uncertainty estimate [input units]."""
        return self._sigma.copy()

    @property
    def reference(self) -> np.ndarray | None:
        """The last governed reference ``[x_v, u_v]`` (None before the first call)."""
        return None if self._v is None else self._v.copy()

    @property
    def kappas(self) -> np.ndarray:
        """``kappa`` at every call that advanced time (1: the reference passed unchanged)."""
        return np.array(self._kappas)

    def feedforward(self, x_ref: Any, u_ref: Any) -> np.ndarray:
        """``w = K x_ref + u_ref``: what the predicted loop sees of a reference [input units]."""
        return self.K @ as_vector("x_ref", x_ref, self.n) + as_vector("u_ref", u_ref, self.m)

    def _interval(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, Gamma D)`` over an elapsed interval (cached)."""
        hit = self._zoh_cache.get(dt)
        if hit is None:
            z = self.zoh if dt == self.Ts else zoh(self.model, dt)
            hit = (z.Ad, z.Bd, z.Gamma @ self.model.D)
            if len(self._zoh_cache) < 64:
                self._zoh_cache[dt] = hit
        return hit

    # ------------------------------------------------------------------ admissibility
    def constraints(self, x: Any, sigma: Any = None, u_prev: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(Gw, h)``: ``w`` is admissible from the state ``x`` when ``Gw @ w <= h`` (every row).

        Rows are in units of their input's range (magnitude) or rate step (rate). ``sigma`` is the
        matched uncertainty estimate [input units] (zeros if omitted), ``u_prev`` the input held over
        the last sample; without it the first rate limit is not imposed.
        """
        n, m = self.n, self.m
        iw, isg, iup = self._idx
        p = np.zeros(self._P)
        p[:n] = as_vector("x", x, n)
        if sigma is not None:
            p[isg:isg + m] = as_vector("sigma", sigma, m)
        if u_prev is not None:
            p[iup:iup + m] = as_vector("u_prev", u_prev, m)
        p[-1] = 1.0
        h = self._g - self._G @ p  # the w columns of p are zero
        if u_prev is None:
            h[self._first] = np.inf
        return self._Gw, h

    @staticmethod
    def largest_kappa(alpha: np.ndarray, beta: np.ndarray, tol: float = 1e-9) -> tuple[float, bool]:
        """The largest ``kappa`` in [0, 1] with ``alpha + kappa beta <= 0`` in every row, and True; or,
        where ``kappa = 0`` already violates a row by more than ``tol``, the ``kappa`` of least worst
        violation, and False. (Rows are per range or per rate step: ``tol`` absorbs the round-off of
        a reference left on a limit at the last sample.)"""
        if np.all(alpha <= tol):
            up = beta > 0
            if not np.any(up):
                return 1.0, True
            return float(min(1.0, max(0.0, np.min(-alpha[up] / beta[up])))), True
        fin = np.isfinite(alpha)
        a, b = alpha[fin], beta[fin]
        # a row whose largest value on [0, 1] is below another row's smallest is never the worst: drop it
        keep = np.maximum(a, a + b) >= np.max(np.minimum(a, a + b))
        a, b = a[keep], b[keep]
        lo, hi = 0.0, 1.0
        for _ in range(40):  # the worst row is convex and piecewise linear in kappa: bisect on its slope
            mid = 0.5 * (lo + hi)
            if b[np.argmax(a + mid * b)] > 0:
                hi = mid
            else:
                lo = mid
        cands = (0.0, 0.5 * (lo + hi), 1.0)
        return float(min(cands, key=lambda k: (float(np.max(a + k * b)), -k))), False

    # ------------------------------------------------------------------ the law
    def govern(self, t: float, x: Any, x_ref: Any, u_ref: Any, *, u_applied: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """The governed reference ``(x_v, u_v)`` at time ``t`` from the measured state ``x``.

        Parameters
        ----------
        t : float
            Time [s], not going backwards (an equal time returns the last governed reference).
        x : array_like (n,)
            Measured state [state units].
        x_ref, u_ref : array_like (n,), (m,)
            The reference at ``t`` (what the controller would have been given).
        u_applied : array_like (m,), optional
            The input the plant held since the last call (after the actuators): it feeds the
            estimate and the first rate limit.

        Returns
        -------
        x_v, u_v : ndarray (n,), (m,)
        """
        n, m = self.n, self.m
        t = as_step_time(t, self._t)
        if self._t is not None and t == self._t and self._v is not None:
            return self._v[:n].copy(), self._v[n:].copy()
        x = as_vector("x", x, n)
        if not np.all(np.isfinite(x)):
            raise ValidationError("ReferenceGovernor.govern: x contains a non-finite value; give the measured state")
        r = np.concatenate([as_vector("x_ref", x_ref, n), as_vector("u_ref", u_ref, m)])
        if not np.all(np.isfinite(r)):
            raise ValidationError("ReferenceGovernor.govern: the reference contains a non-finite value")
        u_prev = None if u_applied is None else as_vector("u_applied", u_applied, m)
        gain = float(self.settings.estimate_gain)
        if self._t is not None and self._x is not None and u_prev is not None and gain > 0:
            Ad, Bd, c = self._interval(t - self._t)
            err = self._bd_pinv @ (x - Ad @ self._x - Bd @ u_prev - c)  # input units
            self._sigma = self._sigma + gain * (err - self._sigma)
        Gw, h = self.constraints(x, self._sigma, u_prev)
        w_r = self.K @ r[:n] + r[n:]
        v_prev = r if self._v is None else self._v
        w_prev = self.K @ v_prev[:n] + v_prev[n:]
        kappa, ok = self.largest_kappa(Gw @ w_prev - h, Gw @ (w_r - w_prev))
        v = v_prev + kappa * (r - v_prev)
        self.counts["admissible" if ok else "inadmissible"] += 1
        self.kappa = kappa
        self._kappas.append(kappa)
        self._v = v
        self._t, self._x = t, x
        return v[:n].copy(), v[n:].copy()
