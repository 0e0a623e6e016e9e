"""Lavretsky's projection operator for adaptive laws, in kernel style.

Lavretsky & Gibson, "Projection operator in adaptive systems" (arXiv:1112.4232), Definition 5:
with a convex, continuously differentiable ``f``,

    Proj(theta, y) = y - (grad f grad f^T / ||grad f||^2) y f(theta)   if f(theta) > 0 and y^T grad f > 0
                   = y                                                   otherwise.

Here ``f`` is their ball function, centred on ``theta_c`` (the nominal gains):

    f(theta) = ((1 + eps) ||theta - theta_c||^2 - theta_max^2) / (eps theta_max^2),

so ``f <= 0`` is the ball of radius ``theta_max / sqrt(1 + eps)`` (no change there), ``f <= 1``
the ball of radius ``theta_max``, which an estimate driven by ``dtheta/dt = Proj(theta, y)``
never leaves; in between, the outward part of ``y`` is removed in proportion to ``f``. As
``grad f`` is parallel to ``d = theta - theta_c``, the correction is ``d d^T y f / ||d||^2``.

The functions take float64 1-D arrays and floats, loop explicitly, use ``math`` only, allocate
nothing and write into ``out``, so ``numba.njit`` compiles each of them unchanged (each is
self-contained: none calls another). A matrix block of gains is passed flattened (C order), or
as a slice ``[start, stop)`` of a packed parameter vector with :func:`projection_range`.
"""

from __future__ import annotations

from ._jit import kernel

import math

from ..exceptions import ValidationError

__all__ = ["projection_f", "projection", "projection_range", "projection_block", "check_projection_bounds"]


def check_projection_bounds(theta_max: float, eps: float) -> None:
    """Refuse bounds the operator cannot use (call once, outside the hot path).

    Parameters
    ----------
    theta_max : float
        Radius of the outer ball ``f <= 1`` around the centre, > 0 and finite.
    eps : float
        Width of the boundary layer, in (0, 1]: the inner ball has radius ``theta_max / sqrt(1 + eps)``.

    Raises
    ------
    ValidationError
    """
    if not (isinstance(theta_max, (int, float)) and math.isfinite(theta_max) and theta_max > 0):
        raise ValidationError(f"projection: theta_max must be a finite number > 0, got {theta_max!r}")
    if not (isinstance(eps, (int, float)) and math.isfinite(eps) and 0 < eps <= 1):
        raise ValidationError(f"projection: eps must be in (0, 1] (the boundary layer's width), got {eps!r}")


def projection_f(theta, theta_c, theta_max, eps):
    """``f(theta) = ((1 + eps) ||theta - theta_c||^2 - theta_max^2) / (eps theta_max^2)``.

    Parameters
    ----------
    theta, theta_c : ndarray, shape (k,)
        Estimate and centre.
    theta_max : float
        Outer radius (``f = 1`` there).
    eps : float
        Boundary-layer width (``f = 0`` at radius ``theta_max / sqrt(1 + eps)``).

    Returns
    -------
    float
    """
    s = 0.0
    for i in range(theta.shape[0]):
        d = theta[i] - theta_c[i]
        s += d * d
    tm2 = theta_max * theta_max
    return ((1.0 + eps) * s - tm2) / (eps * tm2)


def projection(theta, y, theta_c, theta_max, eps, out):
    """``out = Proj(theta, y)`` for the ball function centred on ``theta_c`` (module docstring).

    Parameters
    ----------
    theta : ndarray, shape (k,)
        Current estimate.
    y : ndarray, shape (k,)
        The unprojected update (e.g. ``-Gamma xi e^T P B`` flattened).
    theta_c : ndarray, shape (k,)
        Centre of the ball (the nominal or initial gains).
    theta_max, eps : float
        Outer radius and boundary-layer width (see :func:`check_projection_bounds`).
    out : ndarray, shape (k,)
        Written with the projected update; may be ``y`` itself.
    """
    projection_range(theta, y, theta_c, 0, theta.shape[0], theta_max, eps, out)


@kernel
def projection_range(theta, y, theta_c, start, stop, theta_max, eps, out):
    """:func:`projection` on the entries ``[start, stop)`` of packed vectors; other entries untouched.

    Parameters
    ----------
    theta, y, theta_c : ndarray, shape (K,)
        Packed estimates, updates and centres (one block of gains occupies ``[start, stop)``).
    start, stop : int
        The block's slice.
    theta_max, eps : float
        The block's outer radius and boundary-layer width.
    out : ndarray, shape (K,)
        Entries ``[start, stop)`` written with the projected update; may be ``y`` itself.
    """
    for i in range(start, stop):  # harmless when out is y
        out[i] = y[i]
    projection_block(theta, 0, out, 0, theta_c, 0, 1, 0, start, stop, theta_max, eps)


@kernel
def projection_block(theta, tho, y, yo, theta_c, tco, rows, stride, c0, c1, theta_max, eps):
    """:func:`projection` in place on a block of a row-major matrix of gains held at offsets.

    The block is the entries ``(a, c)``, ``a < rows``, ``c0 <= c < c1`` of matrices stored
    row-major with ``stride`` columns: the estimate at ``theta[tho + a stride + c]``, the update
    at ``y[yo + a stride + c]`` (overwritten with the projected update) and the centre at
    ``theta_c[tco + a stride + c]``. This is how the adaptive laws project one block of ``Theta``
    (for instance its ``x`` columns, every input's row) on its own ball.

    Parameters
    ----------
    theta, y, theta_c : ndarray, 1-D
        Arrays holding the estimates, updates and centres.
    tho, yo, tco : int
        Where each matrix starts in its array.
    rows, stride : int
        Rows of the matrices and their row length.
    c0, c1 : int
        The block's columns ``[c0, c1)``.
    theta_max, eps : float
        The block's outer radius and boundary-layer width.
    """
    s = 0.0
    dy = 0.0
    for a in range(rows):
        for c in range(c0, c1):
            d = theta[tho + a * stride + c] - theta_c[tco + a * stride + c]
            s += d * d
            dy += d * y[yo + a * stride + c]
    tm2 = theta_max * theta_max
    f = ((1.0 + eps) * s - tm2) / (eps * tm2)
    if f > 0.0 and dy > 0.0:
        k = f * dy / s
        for a in range(rows):
            for c in range(c0, c1):
                y[yo + a * stride + c] -= k * (theta[tho + a * stride + c] - theta_c[tco + a * stride + c])
