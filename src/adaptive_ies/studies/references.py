"""References for the deployment study: the paper's and a ``feasible`` one.

The paper's reference (the Savitzky–Golay-filtered experiment) asks, on the perturbed plant, for
inputs far outside the actuators' range (spec section 7). The ``feasible`` reference asks only for
what the nominal model does when driven by the measured inputs squeezed into the middle 40 % of
each input's range:

    u_sq(t) = lower + 0.3 (upper - lower) + 0.4 (u_meas(t) - lower)

the affine map of ``[lower, upper]`` onto ``[lower + 0.3 span, lower + 0.7 span]`` (an input at a
limit goes to the edge of the middle 40 %; inputs inside keep their shape at 40 % of their swing),
then ``x_ref`` = the nominal model ``dx/dt = A_r x + B_r u_sq + D_r`` from ``x_ref(0)`` of the
paper's reference, with ``u_sq`` linear between samples, solved exactly at the samples (matrix
exponential of the first-order hold), and ``u_ref = u_sq``. The nominal plant under the LQR then
tracks it exactly; a perturbed plant needs more, which is what the feasibility check measures.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ValidationError
from ..models.actuators import Actuators
from ..models.data import ReferenceTrajectory
from ..models.linear import LinearModel

__all__ = ["squeeze_inputs", "feasible_reference", "model_response", "MIDDLE_SHARE"]

#: Share of each input's range the ``feasible`` reference uses, centred in the range.
MIDDLE_SHARE = 0.4


def squeeze_inputs(u: np.ndarray, actuators: Actuators, share: float = MIDDLE_SHARE) -> np.ndarray:
    """Map inputs affinely from ``[lower, upper]`` onto the middle ``share`` of that range.

    Parameters
    ----------
    u : ndarray, shape (N, m)
        Inputs [input units] (normally inside the range; outside it they map outside the middle part).
    actuators : Actuators
        Finite ``lower`` and ``upper`` limits.
    share : float
        Share of the range kept, in (0, 1]; 0.4 for the study.

    Returns
    -------
    ndarray, shape (N, m)
        ``lower + (1 - share) / 2 * span + share * (u - lower)``.
    """
    if not (0.0 < share <= 1.0):
        raise ValidationError(f"squeeze_inputs: share must be in (0, 1], got {share}")
    if not (np.all(np.isfinite(actuators.lower)) and np.all(np.isfinite(actuators.upper))):
        raise ValidationError("squeeze_inputs: every input needs finite lower and upper limits")
    u = np.asarray(u, float)
    if u.ndim != 2 or u.shape[1] != actuators.n_inputs:
        raise ValidationError(f"squeeze_inputs: expected inputs of shape (N, {actuators.n_inputs}), got {u.shape}")
    lo, span = actuators.lower, actuators.span
    return lo + 0.5 * (1.0 - share) * span + share * (u - lo)


def model_response(model: LinearModel, t: np.ndarray, u: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """States of ``dx/dt = A x + B u + D`` at the samples, ``u`` linear between them (exact).

    Each interval is solved with the matrix exponential of the augmented system
    ``[x, u_k, slope_k, 1]`` (first-order hold), so the result has no solver error.

    Parameters
    ----------
    model : LinearModel
        ``(A, B, D)``; a model with exogenous inputs is refused (they are not given here).
    t : ndarray, shape (N,)
        Sample times [s], strictly increasing.
    u : ndarray, shape (N, m)
        Inputs at the samples.
    x0 : ndarray, shape (n,)
        State at ``t[0]``.

    Returns
    -------
    ndarray, shape (N, n)
    """
    if model.n_exogenous:
        raise ValidationError("model_response: the model has exogenous inputs w; this helper does not take them")
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    n, m = model.n_states, model.n_inputs
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValidationError("model_response: t must be strictly increasing with at least 2 samples")
    if u.shape != (t.size, m):
        raise ValidationError(f"model_response: expected u of shape ({t.size}, {m}), got {u.shape}")
    # augmented state z = [x, u0, s, 1]: dx = A x + B (u0 + s tau) + D, du0 = s, ds = 0, d1 = 0
    size = n + 2 * m + 1
    M = np.zeros((size, size))
    M[:n, :n] = model.A
    M[:n, n:n + m] = model.B
    M[:n, -1] = model.D
    M[n:n + m, n + m:n + 2 * m] = np.eye(m)
    from scipy.linalg import expm  # imported when used: scipy.linalg slows a restarted runtime's start

    cache: dict[float, np.ndarray] = {}
    x = np.empty((t.size, n))
    x[0] = np.asarray(x0, float)
    for k in range(t.size - 1):
        h = float(t[k + 1] - t[k])
        Phi = cache.get(h)
        if Phi is None:
            Phi = cache[h] = expm(M * h)[:n]
        z = np.concatenate([x[k], u[k], (u[k + 1] - u[k]) / h, [1.0]])
        x[k + 1] = Phi @ z
    return x


def feasible_reference(
    paper: ReferenceTrajectory, nominal: LinearModel, actuators: Actuators, share: float = MIDDLE_SHARE
) -> ReferenceTrajectory:
    """The ``feasible`` reference of the deployment study (module docstring).

    Parameters
    ----------
    paper : ReferenceTrajectory
        The paper's reference: its ``u_ref`` are the measured inputs, its ``x_ref[0]`` the start.
    nominal : LinearModel
        The nominal model ``(A_r, B_r, D_r)``.
    actuators : Actuators
        The input ranges (finite).
    share : float
        Middle share of each range (0.4).

    Returns
    -------
    ReferenceTrajectory
        ``x_ref`` = nominal response to the squeezed inputs, ``u_ref`` = the squeezed inputs.
    """
    u_sq = squeeze_inputs(paper.u_ref, actuators, share)
    x = model_response(nominal, paper.t, u_sq, paper.x_ref[0])
    return ReferenceTrajectory(np.array(paper.t, float), x, u_sq)
