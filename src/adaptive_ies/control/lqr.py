"""Nominal controller: the LQR tracker ``u = -K (x - x_ref) + u_ref``, and Lyapunov equations."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._lazy import solve
from ..exceptions import DesignError
from ..models.linear import LinearModel
from ..validation import as_matrix, as_square_weight

__all__ = ["lqr", "lyap", "LQRTracker", "is_hurwitz"]


def is_hurwitz(A: np.ndarray) -> bool:
    """True when every eigenvalue of ``A`` has a strictly negative real part."""
    return bool(np.all(np.linalg.eigvals(np.asarray(A, float)).real < 0))


def _system(sys_or_A: Any, B: Any = None) -> tuple[np.ndarray, np.ndarray]:
    if B is None:
        if isinstance(sys_or_A, LinearModel):
            return sys_or_A.A, sys_or_A.B
        if hasattr(sys_or_A, "A") and hasattr(sys_or_A, "B"):
            return np.asarray(sys_or_A.A, float), np.asarray(sys_or_A.B, float)
        raise DesignError("lqr: give (A, B, Q, R), a LinearModel or a python-control StateSpace")
    A = as_matrix("A", sys_or_A)
    return A, as_matrix("B", B, (A.shape[0], None))


def lqr(sys_or_A: Any, *args: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time LQR gain ``K = R^-1 B^T P`` from the algebraic Riccati equation.

    Call as ``lqr(A, B, Q, R)`` or ``lqr(model, Q, R)`` (model: LinearModel or StateSpace).
    ``Q`` and ``R`` may be scalars (times identity), vectors (diagonal) or matrices.

    Returns
    -------
    K : ndarray, shape (m, n)
        State-feedback gain.
    P : ndarray, shape (n, n)
        Stabilising solution of ``A^T P + P A - P B R^-1 B^T P + Q = 0``.
    poles : ndarray, shape (n,)
        Eigenvalues of ``A - B K`` [1/s].

    Raises
    ------
    DesignError
        When the Riccati equation has no stabilising solution (e.g. an uncontrollable pair).
    """
    if len(args) == 3:
        A, B = _system(sys_or_A, args[0])
        Q, R = args[1], args[2]
    elif len(args) == 2:
        A, B = _system(sys_or_A)
        Q, R = args
    else:
        raise DesignError("lqr: call as lqr(A, B, Q, R) or lqr(model, Q, R)")
    n, m = B.shape
    Q = as_square_weight("Q", Q, n, positive_definite=False)
    R = as_square_weight("R", R, m, positive_definite=True)
    try:  # scipy.linalg's, imported there (a resumed runtime gives the run's own solution: _lazy.solve)
        P = solve("care", A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"lqr: the Riccati equation has no stabilising solution ({exc}); is (A, B) stabilisable?") from None
    if not np.all(np.isfinite(P)):
        raise DesignError("lqr: the Riccati solution is not finite; is (A, B) stabilisable?")
    K = np.linalg.solve(R, B.T @ P)
    poles = np.linalg.eigvals(A - B @ K)
    if not np.all(poles.real < 0):
        raise DesignError(f"lqr: A - B K is not Hurwitz (poles {poles}); is (A, B) stabilisable?")
    return K, P, poles


def lyap(A: Any, Q: Any) -> np.ndarray:
    """Solve ``A^T P + P A = -Q`` for ``P`` (the MRAC Lyapunov matrix ``P_l``).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Hurwitz matrix (the reference model ``A_h``).
    Q : array_like
        Positive-definite weight (scalar means ``Q I``).

    Raises
    ------
    DesignError
        When ``A`` is not Hurwitz (then ``P`` would not be positive definite).
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise DesignError(f"lyap: A must be square, got {A.shape}")
    Q = as_square_weight("Q_lyap", Q, n, positive_definite=True)
    if not is_hurwitz(A):
        raise DesignError(
            f"lyap: the reference model matrix is not Hurwitz (eigenvalues {np.linalg.eigvals(A)}); "
            "choose a stable reference model"
        )
    P = solve("lyap", A.T, -Q)  # as in lqr
    return 0.5 * (P + P.T)  # symmetric to rounding, so e^T P e is a proper quadratic form


@dataclass(frozen=True, eq=False)
class LQRTracker:
    """The LQR tracker of spec section 4, designed on the nominal model.

    Parameters
    ----------
    model : LinearModel
        Nominal model ``(A_r, B_r, D_r)``.
    Q, R : float or array_like
        State and input weights (the paper: ``Q = 10 I``, ``R = 1000 I``).
    """

    model: LinearModel
    Q: Any = 10.0
    R: Any = 1000.0

    K: np.ndarray = field(init=False, repr=False)
    P: np.ndarray = field(init=False, repr=False)
    poles: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K, P, poles = lqr(self.model, self.Q, self.R)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "poles", poles)

    @property
    def A_h(self) -> np.ndarray:
        """Closed-loop nominal matrix ``A_r - B_r K`` (Hurwitz) [1/s]."""
        return self.model.A - self.model.B @ self.K

    def control(self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """``u = -K (x - x_ref) + u_ref``."""
        return -self.K @ (np.asarray(x, float) - x_ref) + u_ref
