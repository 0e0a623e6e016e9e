"""L1 adaptive control for matched uncertainty, augmenting the LQR nominal (Hovakimyan & Cao, 2010).

Under the nominal LQR ``u_nom = -K (x - x_ref) + u_ref`` the plant with matched uncertainty reads

    dx/dt = A_m x + B_m (u_ad + Theta x + sigma) + g(t),   A_m = A_r - B_r K,  B_m = B_r,
    g(t) = B_m r(t) + d_m,  r = K x_ref + u_ref,

with unknown ``Theta`` (m, n) and ``sigma`` (m). The L1 architecture has three parts:

- a **state predictor** ``dxhat/dt = A_m xhat + B_m (u_ad + Thetahat x + sigmahat) + g``;
- an **adaptation law** driven by ``xtilde = xhat - x``: either the projection-based law
  ``dThetahat_i/dt = Gamma Proj(Thetahat_i, -(xtilde^T P B_m)_i x)``,
  ``dsigmahat_i/dt = Gamma Proj(sigmahat_i, -(xtilde^T P B_m)_i)`` (``P``: ``A_m^T P + P A_m = -Q``),
  or the **piecewise-constant law** with sample period ``T_s``: the predictor carries a full
  n-vector ``sigmahat`` (``dxhat/dt = A_m xhat + B_m u_ad + sigmahat + g``), held between samples
  and set at ``t = i T_s`` to ``sigmahat = -Phi(T_s)^-1 e^{A_m T_s} xtilde(i T_s)`` with
  ``Phi(T_s) = A_m^-1 (e^{A_m T_s} - I)``; its matched part ``B_m^+ sigmahat`` enters the control;
- a **strictly proper low-pass filter** ``C(s)`` (DC gain 1) on the adaptive input:
  ``u_ad = -C(s) eta_hat``, ``eta_hat = Thetahat x + sigmahat``; first order
  ``omega / (s + omega)`` or second order ``omega^2 / (s^2 + 2 zeta omega s + omega^2)``, per input.

Design rule (the L1-norm condition, Hovakimyan & Cao Sec. 2.1): with
``G(s) = (sI - A_m)^-1 B_m (I - C(s))`` and ``L`` a bound of ``max_i ||Theta_i||_1`` over the
projection set, the closed-loop reference system is stable when ``||G||_L1 L < 1``;
:func:`check_l1_condition` evaluates it (impulse-response integral).

This module holds what stays outside the loop: the settings, the design (``P``, the piecewise
gain, the packed run constants) and the design condition. The equations the loop integrates are
written once, in the law's module :mod:`adaptive_ies.laws.l1` (``l1_rhs_at``: predictor, projection law
through :func:`~adaptive_ies.control.projection.projection_block`, filter; ``l1_input_at``: ``u_ad``
added to the nominal input; ``l1_sample_at``: the piecewise-constant law at the samples).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ..exceptions import DesignError, ValidationError
from ..validation import as_choice, as_matrix, as_scalar
from .lqr import LQRTracker, is_hurwitz, lyap

__all__ = [
    "L1Condition",
    "L1Design",
    "L1Settings",
    "PREDICTOR_INPUTS",
    "check_l1_condition",
    "filter_matrices",
    "l1_design",
    "l1_norm",
]


# --------------------------------------------------------------------------------------------
# Settings and design
# --------------------------------------------------------------------------------------------

#: What the state predictor integrates as the adaptive input (:attr:`L1Settings.predictor_input`).
PREDICTOR_INPUTS = ("command", "applied")


@dataclass(frozen=True)
class L1Settings:
    """Settings of the L1 adaptive augmentation (the ``[controller] kind = "l1"`` keys).

    Parameters
    ----------
    bandwidth : float or sequence of float
        Filter bandwidth ``omega`` [rad/s] per input (a scalar applies to every input).
    filter_order : {1, 2}
        ``omega/(s + omega)`` or ``omega^2/(s^2 + 2 zeta omega s + omega^2)``.
    zeta : float
        Damping of the second-order filter.
    gain : float
        Adaptation gain Gamma (projection law) [units of 1/(state^2 s)].
    theta_max : float
        Radius of the projection ball of each row ``Thetahat_i`` (2-norm).
    sigma_max : float
        Bound of each ``|sigmahat_i|`` (0: no ``sigmahat`` is estimated, as the book's example of
        Sec. 2.1.5).
    eps : float
        Projection tolerance (the operator starts acting at radius ``theta_max / sqrt(1 + eps)``).
    law : {"projection", "piecewise"}
        Adaptation law.
    sample_period : float
        ``T_s`` of the piecewise-constant law [s].
    q_lyap : float or ndarray
        ``Q`` of ``A_m^T P + P A_m = -Q``.
    lipschitz : float, optional
        ``L`` of the design condition; default ``sqrt(n) * theta_max`` (the largest 1-norm of a
        row in the projection ball).
    predictor_input : {"command", "applied"}
        The adaptive input the state predictor integrates. ``"command"``: the filter's output
        ``u_ad`` (the book's law). ``"applied"``: the adaptive share the actuators actually applied,
        ``u_ad + (u - u_cmd)`` with ``u`` the applied input (magnitude and rate limits, lag), as
        Hovakimyan & Cao do under saturation. Then the prediction error does not see the
        actuators' shortfall, so ``sigmahat`` and the filter do not integrate it, and the command
        does not wind up. Without an actuator model ``u = u_cmd`` and both choices are the same law.
    """

    bandwidth: Any = 1.0
    filter_order: int = 1
    zeta: float = 0.7071067811865476
    gain: float = 1e4
    theta_max: float = 10.0
    sigma_max: float = 10.0
    eps: float = 0.1
    law: Literal["projection", "piecewise"] = "projection"
    sample_period: float = 0.01
    q_lyap: Any = 1.0
    lipschitz: float | None = None
    predictor_input: Literal["command", "applied"] = "command"

    def __post_init__(self) -> None:
        bw = np.atleast_1d(np.asarray(self.bandwidth, float))
        if bw.ndim != 1 or bw.size == 0 or not np.all(np.isfinite(bw)) or np.any(bw <= 0):
            raise ValidationError(f"l1.bandwidth: expected positive finite numbers [rad/s], got {self.bandwidth!r}")
        if self.filter_order not in (1, 2):
            raise ValidationError(f"l1.filter_order: expected 1 or 2, got {self.filter_order!r}")
        as_scalar("l1.zeta", self.zeta, minimum=0.0, strict=True)
        as_scalar("l1.gain", self.gain, minimum=0.0, strict=True)
        as_scalar("l1.theta_max", self.theta_max, minimum=0.0, strict=True)
        as_scalar("l1.sigma_max", self.sigma_max, minimum=0.0)
        if not as_scalar("l1.eps", self.eps, minimum=0.0, strict=True) <= 1.0:  # as the MRAC projection's
            raise ValidationError(f"l1.eps: the projection's boundary layer must be in (0, 1], got {self.eps!r}")
        if self.law not in ("projection", "piecewise"):
            raise ValidationError(f"l1.law: expected 'projection' or 'piecewise', got {self.law!r}")
        as_scalar("l1.sample_period", self.sample_period, minimum=0.0, strict=True)
        if self.lipschitz is not None:
            as_scalar("l1.lipschitz", self.lipschitz, minimum=0.0, strict=True)
        as_choice("l1.predictor_input", self.predictor_input, PREDICTOR_INPUTS)


def filter_matrices(bandwidth: Any, m: int, order: int = 1, zeta: float = 0.7071067811865476
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State-space ``(A_f, B_f, C_f)`` of the diagonal filter ``C(s)`` (m inputs, DC gain 1).

    The state of input i is ``chi_i`` (order 1) or ``(chi_i, dchi_i/dt)`` (order 2), in that
    order, input after input: the layout of the filter states in
    :func:`adaptive_ies.laws.l1.l1_rhs_at`.
    """
    w = np.broadcast_to(np.atleast_1d(np.asarray(bandwidth, float)), (m,))
    nf = order * m
    A_f, B_f, C_f = np.zeros((nf, nf)), np.zeros((nf, m)), np.zeros((m, nf))
    for i in range(m):
        if order == 1:
            A_f[i, i], B_f[i, i], C_f[i, i] = -w[i], w[i], 1.0
        else:
            j = 2 * i
            A_f[j, j + 1] = 1.0
            A_f[j + 1, j], A_f[j + 1, j + 1] = -w[i] ** 2, -2 * zeta * w[i]
            B_f[j + 1, i] = w[i] ** 2
            C_f[i, j] = 1.0
    return A_f, B_f, C_f


@dataclass(frozen=True, eq=False)
class L1Design:
    """Everything the loop needs for an L1 augmentation, as arrays (flat copies for kernels).

    Attributes
    ----------
    A_m, B_m : ndarray
        Closed-loop nominal ``A_r - B_r K`` and ``B_r``.
    P : ndarray
        Lyapunov matrix of ``A_m`` for ``q_lyap``.
    PB : ndarray, shape (n, m)
        ``P B_m``.
    omega : ndarray, shape (m,)
        Filter bandwidths [rad/s].
    pwc_gain : ndarray, shape (n, n)
        ``-Phi(T_s)^-1 e^{A_m T_s}`` of the piecewise-constant law.
    B_pinv : ndarray, shape (m, n)
        ``B_m^+``: the matched part of the piecewise law's ``sigmahat``.
    settings : L1Settings
    """

    A_m: np.ndarray
    B_m: np.ndarray
    P: np.ndarray
    PB: np.ndarray
    omega: np.ndarray
    pwc_gain: np.ndarray
    B_pinv: np.ndarray
    settings: L1Settings = field(repr=False)

    def packed(self) -> np.ndarray:
        """The run constants of the loop's work vector in L1's block
        (:func:`~adaptive_ies.simulation.equations.layout`; the blocks of
        :data:`adaptive_ies.laws.l1.L1`'s ``constants``): the scalars, bandwidths, ``P B_m``,
        ``B_m``, the piecewise gain, ``B_m^+``, the projection centres (zero) and the predictor's
        input (1: the applied input, 0: the command)."""
        s = self.settings
        n, m = self.B_m.shape
        f = lambda a: np.asarray(a, dtype=float).reshape(-1)
        return np.concatenate([[s.gain, s.theta_max, s.sigma_max, s.eps, s.zeta, float(s.law == "piecewise")],
                               f(self.omega), f(self.PB), f(self.B_m), f(self.pwc_gain), f(self.B_pinv),
                               np.zeros(m * n + m), [float(s.predictor_input == "applied")]])

    @property
    def lipschitz(self) -> float:
        """``L`` of the design condition (settings' value, else ``sqrt(n) theta_max``)."""
        s = self.settings
        return float(s.lipschitz) if s.lipschitz is not None else math.sqrt(self.A_m.shape[0]) * s.theta_max


def l1_design(tracker_or_Am: Any, B_m: Any = None, settings: L1Settings | None = None) -> L1Design:
    """Build the L1 design from an :class:`~adaptive_ies.control.lqr.LQRTracker` or ``(A_m, B_m)``.

    Raises
    ------
    DesignError
        When ``A_m`` is not Hurwitz or the bandwidth vector does not match the inputs.
    """
    settings = settings or L1Settings()
    if isinstance(tracker_or_Am, LQRTracker):
        A_m, B_m = tracker_or_Am.A_h, tracker_or_Am.model.B
    else:
        A_m = as_matrix("A_m", tracker_or_Am)
        B_m = as_matrix("B_m", B_m, (A_m.shape[0], None))
    n, m = B_m.shape
    if not is_hurwitz(A_m):
        raise DesignError(f"l1: A_m is not Hurwitz (eigenvalues {np.linalg.eigvals(A_m)}); the predictor "
                          "and the design condition need a stable nominal closed loop")
    bw = np.atleast_1d(np.asarray(settings.bandwidth, float))
    if bw.size not in (1, m):
        raise DesignError(f"l1.bandwidth: give one bandwidth or one per input ({m}), got {bw.size}")
    omega = np.broadcast_to(bw, (m,)).copy()
    P = lyap(A_m, settings.q_lyap)
    T = settings.sample_period
    import scipy.linalg as sla  # imported when used: scipy.linalg slows a restarted runtime's start

    eAT = sla.expm(A_m * T)
    Phi = np.linalg.solve(A_m, eAT - np.eye(n))
    pwc_gain = -np.linalg.solve(Phi, eAT)
    return L1Design(A_m.copy(), B_m.copy(), P, P @ B_m, omega, pwc_gain, np.linalg.pinv(B_m), settings)


# --------------------------------------------------------------------------------------------
# The L1-norm design condition
# --------------------------------------------------------------------------------------------

def l1_norm(A: Any, B: Any, C: Any, *, epsrel: float = 1e-7) -> tuple[float, np.ndarray]:
    """L1 norm (induced infinity-norm) of the strictly proper system ``(A, B, C, 0)``.

    ``||G||_L1 = max_i sum_j int_0^inf |g_ij(t)| dt`` with ``g(t) = C e^{At} B``, integrated over
    ``[0, 60 / min |Re lambda|]`` with break points at multiples of every time constant, so fast
    filter modes and slow plant modes are both resolved (the tail beyond is below ``e^-60`` of
    the peak): adaptively (scipy ``quad_vec``) on the modal form when ``A`` is diagonalisable and
    well conditioned, else by Simpson's rule stepping the exact matrix exponential.

    Returns
    -------
    norm : float
        The L1 norm.
    entries : ndarray, shape (p, m)
        ``int |g_ij| dt`` per entry.

    Raises
    ------
    DesignError
        When ``A`` is not Hurwitz (the norm is infinite).
    """
    A = as_matrix("A", A)
    B = as_matrix("B", B, (A.shape[0], None))
    C = as_matrix("C", C, (None, A.shape[0]))
    lam = np.linalg.eigvals(A)
    if not np.all(lam.real < 0):
        raise DesignError(f"l1_norm: A is not Hurwitz (eigenvalues {lam}); the L1 norm is infinite")
    rates = np.unique(np.abs(lam.real))
    t_end = 60.0 / rates.min()
    points = sorted({min(t_end, k / r) for r in rates for k in (0.5, 1, 3, 10, 30)} - {t_end})
    p, m = C.shape[0], B.shape[1]

    lam_v, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e8:
        # diagonalisable and well conditioned: g(t) = Re(C V e^{Lambda t} V^-1 B), cheap to evaluate
        CV, VB = C @ V, np.linalg.solve(V, B.astype(complex))

        def f(t):
            return np.abs(((CV * np.exp(lam_v * t)) @ VB).real).ravel()

        from scipy.integrate import quad_vec  # imported when used: scipy.integrate slows the package's import

        val, _err = quad_vec(f, 0.0, t_end, epsrel=epsrel, epsabs=1e-14, points=points, limit=20000)
    else:
        # defective (e.g. a critically damped filter): Simpson's rule on each segment between the
        # break points, stepping the matrix exponential exactly, e^{A (t + h)} = e^{A t} e^{A h}
        import scipy.linalg as sla  # as in l1_design

        val = np.zeros(p * m)
        edges = [0.0, *points, t_end]
        for a, b in itertools.pairwise(edges):
            N = 4000
            h = (b - a) / N
            E = sla.expm(A * h)
            M = sla.expm(A * a) @ B
            acc = np.abs(C @ M).ravel() * 0.0
            for k in range(N + 1):
                w = 1.0 if k in (0, N) else (4.0 if k % 2 else 2.0)
                acc += w * np.abs(C @ M).ravel()
                M = E @ M
            val += acc * h / 3.0
    entries = np.asarray(val).reshape(p, m)
    return float(entries.sum(axis=1).max()), entries


@dataclass(frozen=True)
class L1Condition:
    """Result of :func:`check_l1_condition`.

    Attributes
    ----------
    norm : float
        ``||G||_L1``.
    lipschitz : float
        ``L``.
    value : float
        ``||G||_L1 L`` (must be below 1).
    passed : bool
    message : str
        Plain-words verdict with the numbers and, on failure, what to change.
    """

    norm: float
    lipschitz: float
    value: float
    passed: bool
    message: str


def check_l1_condition(design_or_Am: Any, B_m: Any = None, *, bandwidth: Any = None, order: int = 1,
                       zeta: float = 0.7071067811865476, lipschitz: float | None = None) -> L1Condition:
    """Evaluate the L1 design condition ``||G||_L1 L < 1``, ``G = (sI - A_m)^-1 B_m (I - C(s))``.

    Call with an :class:`L1Design` (filter and ``L`` from its settings) or with
    ``(A_m, B_m, bandwidth=..., lipschitz=...)``.
    """
    if isinstance(design_or_Am, L1Design):
        d = design_or_Am
        A_m, B_m = d.A_m, d.B_m
        bandwidth, order, zeta = d.omega, d.settings.filter_order, d.settings.zeta
        lipschitz = d.lipschitz if lipschitz is None else lipschitz
    else:
        A_m = as_matrix("A_m", design_or_Am)
        B_m = as_matrix("B_m", B_m, (A_m.shape[0], None))
        if bandwidth is None or lipschitz is None:
            raise ValidationError("check_l1_condition: with (A_m, B_m) give bandwidth= [rad/s] and lipschitz= (L)")
    L = as_scalar("lipschitz", lipschitz, minimum=0.0)
    n, m = B_m.shape
    if not is_hurwitz(A_m):
        return L1Condition(math.inf, L, math.inf, False,
                           f"L1 condition fails: A_m is not Hurwitz (eigenvalues {np.linalg.eigvals(A_m)}); "
                           "stabilise the nominal loop first")
    A_f, B_f, C_f = filter_matrices(bandwidth, m, order, zeta)
    nf = A_f.shape[0]
    # G: filter states chi (input v), x' = A_m x + B_m (v - C_f chi), output x
    A_G = np.block([[A_m, -B_m @ C_f], [np.zeros((nf, n)), A_f]])
    B_G = np.vstack([B_m, B_f])
    C_G = np.hstack([np.eye(n), np.zeros((n, nf))])
    norm, _ = l1_norm(A_G, B_G, C_G)
    value = norm * L
    w = np.atleast_1d(np.asarray(bandwidth, float))
    if value < 1.0:
        msg = (f"L1 condition holds: ||G||_L1 L = {norm:.4g} x {L:.4g} = {value:.4g} < 1 "
               f"(filter bandwidth {np.array2string(w, precision=4)} rad/s)")
    else:
        msg = (f"L1 condition fails: ||G||_L1 L = {norm:.4g} x {L:.4g} = {value:.4g} >= 1; raise the filter "
               f"bandwidth (now {np.array2string(w, precision=4)} rad/s), tighten the projection bound "
               "(smaller L) or make the nominal loop faster")
    return L1Condition(norm, L, value, value < 1.0, msg)
