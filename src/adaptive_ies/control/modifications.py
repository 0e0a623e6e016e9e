"""Constraint-aware and robust modifications of the MRAC law, resolved into arrays.

The options of :class:`~adaptive_ies.control.mrac.MRACSettings` that change the adaptive law or
the reference model are resolved here into one :class:`Modifications` per controller; the
equations that use them are in :mod:`adaptive_ies.simulation.equations` (written once for the
continuous loop and the online controller). With ``e = x - x_r`` the law is

    dTheta/dt = s(e_a) * Proj( -(G e_a) (mask * xi)^T - lambda (Theta - Theta_c) )

* ``e_a``: the adaptation error, ``e`` or, with the augmented error (Karason & Annaswamy 1994),
  ``e_u = e - e_D`` with ``de_D/dt = A_m e_D + B_r K_D^T du``, ``du = u - u_cmd`` and
  ``dK_D/dt = Gamma_D du e_u^T P_l B_r``;
* ``lambda = sigma + mu ||G e_a||``: sigma-modification plus e-modification (Narendra &
  Annaswamy 1987; for ``Gamma = gamma I`` the textbook ``gamma mu |e^T P_l B_r|``), leaking towards
  ``Theta_c`` (zero, the initial or the nominal estimates);
* ``s(e_a) = max(0, 1 - 1 / ||e_a / e_0||)``: a continuous dead-zone (Ioannou & Sun, sec. 8.5):
  no adaptation while the error, scaled per state by ``e_0``, is inside the unit ball;
* ``Proj``: Lavretsky's projection (:func:`~adaptive_ies.control.projection.projection_block`)
  applied to each block of ``Theta`` on its own ball around the nominal gains;
* the closed-loop reference model (Gibson, Annaswamy & Lavretsky):
  ``dx_r/dt = A_m x_r + f - L (x - x_r)``, ``A_m + L`` Hurwitz, ``P_l`` solved from ``A_m + L``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import DesignError, ValidationError
from ..validation import as_matrix, as_scalar, as_square_weight
from .lqr import is_hurwitz
from .projection import check_projection_bounds

__all__ = ["Modifications", "crm_gain", "resolve_modifications"]

_BLOCKS = ("r", "phi", "x", "bias", "w")


@dataclass(frozen=True, eq=False)
class Modifications:
    """The resolved modifications of one adaptive law (arrays; zeros switch a term off).

    Attributes
    ----------
    leak_centre : ndarray (m, q)
        ``Theta_c`` of the leakage terms.
    e_mod : float
        e-modification gain ``mu`` [1/(input units)] (0: off).
    dead_zone_inv : ndarray (n,)
        ``1 / e_0`` per state [1/state units] (all zero: no dead-zone).
    proj_radius : ndarray (5,)
        Outer radius of each block's ball, in the order ``r, phi, x, bias, w`` (0: not projected).
    proj_centre : ndarray (m, q)
        Centre of the projection balls (the nominal gains).
    proj_eps : float
        Boundary-layer width of the projection.
    crm : ndarray (n, n)
        ``L`` of the closed-loop reference model (zeros: open-loop reference model).
    gamma_d : ndarray (m, m)
        ``Gamma_D`` of the augmented error (zeros: no augmented error).
    P_l_B_r : ndarray (n, m)
        ``P_l B_r``, for the augmented error's law.
    B_r : ndarray (n, m)
        Nominal input matrix.
    """

    leak_centre: np.ndarray
    e_mod: float
    dead_zone_inv: np.ndarray
    proj_radius: np.ndarray
    proj_centre: np.ndarray
    proj_eps: float
    crm: np.ndarray
    gamma_d: np.ndarray
    P_l_B_r: np.ndarray
    B_r: np.ndarray

    @property
    def has_e_mod(self) -> bool:
        return self.e_mod != 0.0

    @property
    def has_dead_zone(self) -> bool:
        return bool(np.any(self.dead_zone_inv != 0.0))

    @property
    def has_projection(self) -> bool:
        return bool(np.any(self.proj_radius > 0.0))

    @property
    def has_crm(self) -> bool:
        return bool(np.any(self.crm != 0.0))

    @property
    def augmented(self) -> bool:
        return bool(np.any(self.gamma_d != 0.0))

    def packed(self) -> np.ndarray:
        """The run constants of the loop's work vector after the actuator limits, in
        :func:`~adaptive_ies.simulation.equations.layout`'s order (``O_TL`` .. ``O_PAR``)."""
        f = lambda a: np.asarray(a, dtype=float).reshape(-1)  # noqa: E731
        return np.concatenate([f(self.leak_centre), f(self.proj_centre), f(self.crm), f(self.B_r), f(self.P_l_B_r),
                               f(self.gamma_d), f(self.dead_zone_inv), f(self.proj_radius),
                               [self.e_mod, self.proj_eps]])


def none_packed(n: int, m: int, q: int) -> np.ndarray:
    """:meth:`Modifications.packed` of a law without modifications (all terms off)."""
    return np.concatenate([np.zeros(2 * m * q + n * n + 2 * n * m + m * m + n + 5), [0.0, 0.1]])


def crm_gain(value: Any, A_m: np.ndarray) -> np.ndarray:
    """``L`` of the closed-loop reference model from a number (``L I``) or an (n, n) matrix.

    Raises
    ------
    DesignError
        ``A_m + L`` is not Hurwitz.
    """
    n = A_m.shape[0]
    if np.ndim(value) == 0:
        L = as_scalar("crm", value) * np.eye(n)
    else:
        L = as_matrix("crm", value, (n, n))
    if not is_hurwitz(A_m + L):
        raise DesignError(f"crm: A_m + L has eigenvalues {np.round(np.linalg.eigvals(A_m + L), 6)}; give L with A_m + L "
                          "Hurwitz (e.g. a negative number: L = l I, l < 0, makes the error decay faster)")
    return L


def _radii(value: Any) -> np.ndarray:
    """Projection radius per block from a number (every block) or a dict of block -> radius."""
    out = np.zeros(len(_BLOCKS))
    if value is None:
        return out
    items = value.items() if isinstance(value, dict) else ((b, value) for b in _BLOCKS)
    for key, radius in items:
        if key not in _BLOCKS:
            raise ValidationError(f"projection: unknown block {key!r}; use r, phi, x, bias or w")
        if radius is None:
            continue
        radius = float(radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValidationError(f"projection.{key}: the radius must be a finite number > 0, got {radius!r}")
        out[_BLOCKS.index(key)] = radius
    return out


def resolve_modifications(settings: Any, *, n: int, m: int, theta0: np.ndarray, nominal_theta: np.ndarray,
                          blocks: dict[str, slice], P_l: np.ndarray, B_r: np.ndarray,
                          crm: np.ndarray) -> Modifications:
    """The :class:`Modifications` of ``settings`` (an :class:`~adaptive_ies.control.mrac.MRACSettings`).

    Parameters
    ----------
    theta0, nominal_theta : ndarray (m, q)
        The initial and the nominal estimates (leakage and projection centres).
    blocks : dict of str to slice
        Columns of each block of ``Theta`` (``Controller.block_slices``).
    P_l : ndarray (n, n)
        The Lyapunov matrix (of ``A_m + L`` with a closed-loop reference model).
    B_r : ndarray (n, m)
        Nominal input matrix.
    crm : ndarray (n, n)
        ``L`` (zeros without a closed-loop reference model).
    """
    s = settings
    centres = {"zero": np.zeros_like(theta0), "initial": theta0, "nominal": nominal_theta}
    if s.leak_to not in centres:
        raise ValidationError(f"leak_to: expected 'zero', 'initial' or 'nominal', got {s.leak_to!r}")
    mu = as_scalar("e_modification", s.e_modification, minimum=0.0)
    dz = np.broadcast_to(np.asarray(s.dead_zone, dtype=float), (n,)) if np.ndim(s.dead_zone) == 0 else \
        np.asarray(s.dead_zone, dtype=float)
    if dz.shape != (n,) or not np.all(np.isfinite(dz)) or np.any(dz < 0):
        raise ValidationError(f"dead_zone: give one error size >= 0 per state ({n}) or one for all, got {s.dead_zone!r}")
    if np.any(dz > 0) and np.any(dz == 0):
        raise ValidationError("dead_zone: give every state a size > 0 (or 0 for all: no dead-zone)")
    radius = _radii(s.projection)
    if np.any(radius > 0):
        check_projection_bounds(float(np.max(radius)), s.projection_eps)
        for b, radius_b in zip(_BLOCKS, radius):  # Proj keeps an estimate in its ball only from inside
            dist = float(np.linalg.norm(theta0[:, blocks[b]] - nominal_theta[:, blocks[b]]))
            if radius_b > 0 and dist > radius_b:
                raise ValidationError(f"projection.{b}: the initial estimate lies {dist:.4g} from the nominal gains, "
                                      f"outside the radius {radius_b:.4g}; give a radius >= {dist:.4g}")
    gamma_d = np.zeros((m, m))
    if s.augmented_error:
        g = np.asarray(s.gamma_d, dtype=float)
        gamma_d = float(as_scalar("gamma_d", float(g), minimum=0.0, strict=True)) * np.eye(m) if g.ndim == 0 else \
            as_square_weight("gamma_d", g, m, positive_definite=True)
    return Modifications(
        leak_centre=np.array(centres[s.leak_to], dtype=float), e_mod=float(mu),
        dead_zone_inv=np.where(dz > 0, 1.0 / np.where(dz > 0, dz, 1.0), 0.0), proj_radius=radius,
        proj_centre=np.array(nominal_theta, dtype=float), proj_eps=float(s.projection_eps), crm=np.array(crm, float),
        gamma_d=gamma_d, P_l_B_r=P_l @ B_r, B_r=np.array(B_r, dtype=float))
