"""MRAC around a PID nominal controller: the PID's states appended to the plant.

The package's loop (``simulate``, ``simulate_batch``, ``simulate_sampled``, ``OnlineController``)
adapts a state feedback ``u = Theta xi`` around a reference model on the plant's states. A PID is a
dynamic controller, so :func:`pid_wrapped` moves its states into the plant. The augmented state is

    x_a = [x (n); I (q); v (p)],   dI_i/dt = ki_i (x_ref,j - x_j)  (j = pairing[i]),   dv/dt = (S_d x - v) / tau,

with ``I = ki z`` the integral terms of the ``q`` inputs with ``ki != 0``, in input units (so the
regressor's columns are of the inputs' size), and ``v`` the derivative-filter states of the ``p``
inputs with ``kd != 0``. ``x_ref`` of the
paired states enters the integrators as known exogenous inputs, ``w_a = [w; x_ref[pairing]]``, and
the reference of the augmented state is ``x_a,ref = [x_ref; 0; S_d x_ref]``. The PID is then the
state feedback ``u = -K_a (x_a - x_a,ref) + u_ref`` with ``K_a = -K_xi`` of
:func:`~adaptive_ies.control.pid.pid_reference_system` (the ``v`` block of ``x_a,ref`` cancels the
derivative of the reference: the derivative acts on the measurement), and the augmented model is

    dx_a/dt = A_a x_a + B_a u + E_a w_a + D_a,
    A_a = [[A, 0, 0], [-k_i S, 0, 0], [S_d / tau, 0, -I / tau]],  B_a = [B; 0; 0],
    E_a = [[E, 0], [0, k_i], [0, 0]],  D_a = [D; 0; 0]   (k_i = diag(ki) of the integrating inputs).

The reference model is the nominal model under the PID, ``A_m = A_a,r - B_a,r K_a`` (the poles of
:func:`~adaptive_ies.control.pid.pid_reference_system`), ``B_m = B_a,r``, ``d_m = D_a,r``,
``K_r = K_a``, ``E_m = E_a - B_a,r B_a,r^+ E_a`` (the ``x_ref`` columns stay: no input can cancel
them, and none need to). Matching holds wherever it holds for the plant alone: the integrator and
filter rows are the controller's own arithmetic, the same in the plant and the nominal model, so
``A_m - A_a`` and ``E_m - E_a`` are zero outside the plant's rows and the ideal gains are
``B^-1`` of the plant's rows only. The matched nonlinearity and disturbance enter through
``B_a,r = [B_r; 0; 0]``, the basis reads the plant's states only.

Limits: the integrators in ``x_a`` integrate the error whatever the actuators apply, so there is
no anti-windup in the wrapped loop (the plant cannot see the command before the limits); keep the
reference within the actuators' reach, or use the discrete
:class:`~adaptive_ies.control.pid.PIDController` alone, which has back-calculation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..exceptions import DesignError, ValidationError
from ..models.basis import Basis, named_basis
from ..models.data import ReferenceTrajectory
from ..models.linear import LinearModel
from ..models.plant import Plant
from .lqr import is_hurwitz
from .mrac import (
    Controller,
    MRACSettings,
    ReferenceModel,
    fixed_controller,
    mrac_controller,
)
from .pid import PIDReferenceSystem, PIDSettings, pid_reference_system

__all__ = ["PIDWrapped", "lift_basis", "pid_wrapped"]


def _on_leading(f: Any, n: int) -> Any:
    return lambda x, t: f(x[..., :n], t)


def lift_basis(basis: Basis, n_total: int) -> Basis:
    """``basis`` of the first ``basis.n_states`` entries of a longer state (``n_total`` entries).

    The names are kept, so named features (``sin(x0)``, ``x1``) stay compiled.
    """
    n = basis.n_states
    if n_total < n:
        raise ValidationError(f"lift_basis: the longer state ({n_total}) must hold the basis's {n} states")
    feats = tuple(_on_leading(f, n) for f in basis.features)
    vec = basis.vectorized
    return Basis(n_total, feats, basis.names, None if vec is None else (lambda x, t: vec(x[..., :n], t)))


@dataclass(frozen=True, eq=False)
class _Form:
    """The PID as a state feedback on ``x_a`` (from the ``xi`` of ``pid_reference_system``)."""

    A_m: np.ndarray  # (N, N) the nominal model under the PID
    K: np.ndarray  # (m, N): u = -K (x_a - x_a,ref) + u_ref
    E_ref: np.ndarray  # (N, q): how x_ref[ref_states] enters the integrators
    integrating: np.ndarray  # (q,) the inputs with an integrator (ki != 0)
    ref_states: np.ndarray  # (q,) the states their integrators take
    filtered: np.ndarray  # (p,) the inputs with a derivative filter
    filt_states: np.ndarray  # (p,) the states their filters take


def _form(sys: PIDReferenceSystem) -> _Form:
    """Rescale and trim ``xi = [x; z; v]`` into ``x_a = [x; ki z; v]`` (the integrals in input units)."""
    n, m, p = sys.n_states, sys.pairing.size, sys.filtered.size
    ki = np.diag(sys.K_xi[:, n:n + m])
    integrating = np.flatnonzero(ki != 0)
    # an integrator with ki = 0 feeds nothing (a zero column of A_m): dropping it is exact
    keep = np.concatenate([np.arange(n), n + integrating, n + m + np.arange(p)])
    scale = np.concatenate([np.ones(n), ki, np.ones(p)])[keep]
    ref_states = sys.pairing[integrating]
    # x_ref's direct entry (the command K_r x_ref carries the rest): the integrator rows, ki per column
    direct = sys.B_m - sys.B_u @ sys.K_r
    return _Form(A_m=scale[:, None] * sys.A_m[np.ix_(keep, keep)] / scale[None, :],
                 K=-sys.K_xi[:, keep] / scale[None, :], E_ref=scale[:, None] * direct[np.ix_(keep, ref_states)],
                 integrating=integrating, ref_states=ref_states, filtered=sys.filtered,
                 filt_states=sys.pairing[sys.filtered])


def _augmented(model: LinearModel, form: _Form) -> LinearModel:
    """``model`` with the PID's integrator and filter states appended (module docstring)."""
    n, m, k = model.n_states, model.n_inputs, model.n_exogenous
    N = form.A_m.shape[0]
    A = np.zeros((N, N))
    A[:n, :n] = model.A
    A[n:] = form.A_m[n:]  # the PID's own rows: no input enters them, so open and closed loop agree
    E = np.zeros((N, k + form.ref_states.size))
    E[:n, :k] = model.E
    E[:, k:] = form.E_ref
    names, units, inputs = model.state_names, model.state_units, model.input_names
    return LinearModel(
        A, np.vstack([model.B, np.zeros((N - n, m))]), np.concatenate([model.D, np.zeros(N - n)]),
        state_names=tuple(names) + tuple(f"I_{inputs[i]}" for i in form.integrating)
        + tuple(f"v_{inputs[i]}" for i in form.filtered),
        input_names=inputs,
        state_units=tuple(units) + tuple(model.input_units[i] for i in form.integrating)
        + tuple(units[j] for j in form.filt_states),
        input_units=model.input_units,
        name=f"{model.name} + PID",
        E=E,
        exogenous=tuple(model.exogenous) + tuple(f"x_ref:{names[j]}" for j in form.ref_states),
    )


@dataclass(frozen=True, eq=False)
class PIDWrapped:
    """A plant with the PID's states appended, its controller, and how to form its reference.

    Parameters
    ----------
    plant : Plant
        The augmented true plant (``n + m + p`` states; the matched terms act on the first ``n``).
    controller : Controller
        The MRAC around the PID, or the PID alone (no adaptation) when no MRAC settings were given.
    pid : Controller
        The PID alone in the same form (``Theta = [I, 0, -K_a, 0, -B_a^+ E_a]``, fixed).
    reference_model : ReferenceModel
        The nominal model under the PID on ``x_a``.
    system : PIDReferenceSystem
        :func:`~adaptive_ies.control.pid.pid_reference_system` of the nominal model (on
        ``xi = [x; z; v]``, before the integrals are scaled into input units).
    K : ndarray (m, n + q + p)
        The PID as a state gain on ``x_a``.
    n_states : int
        ``n``, the plant's own states (the leading block of ``x_a``).
    ref_states : ndarray of int (q,)
        The states whose reference the ``q`` integrators take (``w_a = [w; x_ref[ref_states]]``).
    filt_states : ndarray of int (p,)
        The states the ``p`` derivative filters take.
    """

    plant: Plant
    controller: Controller
    pid: Controller
    reference_model: ReferenceModel
    system: PIDReferenceSystem
    K: np.ndarray
    n_states: int
    ref_states: np.ndarray
    filt_states: np.ndarray

    @property
    def n_augmented(self) -> int:
        """``n + m + p``."""
        return self.plant.n_states

    def reference(self, ref: ReferenceTrajectory) -> ReferenceTrajectory:
        """The augmented reference: ``x_a,ref = [x_ref; 0; S_d x_ref]``, ``w_a = [w; x_ref[pairing]]``.

        Parameters
        ----------
        ref : ReferenceTrajectory
            The plant's sampled reference (and its measured exogenous inputs ``w`` when the plant
            has any).
        """
        if not isinstance(ref, ReferenceTrajectory):
            raise ValidationError(f"PIDWrapped.reference: expected a ReferenceTrajectory, got {type(ref).__name__}")
        n, k = self.n_states, self.plant.n_exogenous - self.ref_states.size
        xr = np.asarray(ref.x_ref, dtype=float)
        if xr.ndim != 2 or xr.shape[1] != n:
            raise ValidationError(f"PIDWrapped.reference: x_ref must have {n} columns (the plant's states), "
                                  f"got shape {xr.shape}")
        if k and ref.w is None:
            raise ValidationError(f"PIDWrapped.reference: the plant has {k} measured exogenous inputs; give ref.w")
        w = np.zeros((xr.shape[0], 0)) if not k else np.asarray(ref.w, dtype=float).reshape(xr.shape[0], k)
        return ReferenceTrajectory(np.asarray(ref.t, dtype=float), self.augment(xr), np.asarray(ref.u_ref, float),
                                   np.hstack([w, xr[:, self.ref_states]]))

    def augment(self, x: Any) -> np.ndarray:
        """``[x; 0; S_d x]`` for states ``x`` (..., n): a plant state with the integrators empty and
        the derivative filters settled (the initial augmented state, or ``x_a,ref`` of ``x_ref``)."""
        x = np.asarray(x, dtype=float)
        n = self.n_states
        if x.shape[-1:] != (n,):
            raise ValidationError(f"PIDWrapped.augment: expected states with {n} entries, got shape {x.shape}")
        z = np.zeros(x.shape[:-1] + (self.ref_states.size,))
        return np.concatenate([x, z, x[..., self.filt_states]], axis=-1)


def pid_wrapped(plant: Plant, pid: PIDSettings, settings: MRACSettings | None = None, *,
                name: str | None = None) -> PIDWrapped:
    """The plant with the PID's states appended, and the MRAC (or the PID alone) on it.

    Parameters
    ----------
    plant : Plant
        The true plant on ``n`` states, with its nominal model (the PID is designed on it).
    pid : PIDSettings
        Gains and pairing (its limits and anti-windup belong to the discrete PID and are not used:
        give actuator limits to the simulator).
    settings : MRACSettings, optional
        The adaptive law around the PID; its ``basis`` (of the plant's ``n`` states, ``sin`` of each
        if omitted) is lifted to the augmented state. None: ``controller`` is the PID alone.
    name : str, optional
        The controller's label (``"mrac_pid"`` or ``"pid"``).

    Returns
    -------
    PIDWrapped
        Pass ``wrapped.plant``, ``wrapped.controller`` and ``wrapped.reference(ref)`` (with
        ``x0=wrapped.augment(x0)`` for a start other than ``x_ref(0)``) to any of the simulators.

    Raises
    ------
    ValidationError
        Not a Plant, bad PID settings.
    DesignError
        A singular input matrix or a non-Hurwitz reference model (from the MRAC's design).
    """
    if not isinstance(plant, Plant):
        raise ValidationError(f"pid_wrapped: plant must be a Plant, got {type(plant).__name__}")
    if settings is not None and not isinstance(settings, MRACSettings):
        raise ValidationError(f"pid_wrapped: settings must be MRACSettings or None, got {type(settings).__name__}")
    sys = pid_reference_system(plant.nominal, pid)
    form = _form(sys)
    n = plant.n_states
    nom_a, true_a = _augmented(plant.nominal, form), _augmented(plant.model, form)
    N, K = nom_a.n_states, form.K
    if not is_hurwitz(form.A_m):
        raise DesignError(f"pid_wrapped: the nominal model under this PID is unstable (poles "
                          f"{np.round(np.linalg.eigvals(form.A_m), 6).tolist()} 1/s); choose gains (or a pairing) "
                          "that stabilise it: it is the MRAC's reference model")
    Br, Er = nom_a.B, nom_a.E
    ref_model = ReferenceModel(form.A_m, Br.copy(), nom_a.D.copy(), K.copy(), Er - Br @ (np.linalg.pinv(Br) @ Er))
    extra = (sys, K, n, form.ref_states, form.filt_states)
    plant_a = Plant(model=true_a, nominal=nom_a, theta_nl=plant.theta_nl, basis=lift_basis(plant.basis, N),
                    disturbance=plant.disturbance, name=f"{plant.name} + PID")
    basis = lift_basis(named_basis("sin", n) if settings is None or settings.basis is None else settings.basis, N)
    fixed = fixed_controller(nom_a, ref_model, K, basis, name=name if settings is None and name else "pid")
    if settings is None:
        return PIDWrapped(plant_a, fixed, fixed, ref_model, *extra)
    if settings.basis is not None and settings.basis.n_states != n:
        raise ValidationError(f"pid_wrapped: the MRAC basis takes {settings.basis.n_states} states; give one of the "
                              f"plant's {n} states (it is lifted to the PID's augmented state)")
    ctl = mrac_controller(plant_a, replace(settings, basis=basis), reference=ref_model, name=name or "mrac_pid")
    # x_ref feeds only the PID's own integrators, known exactly: nothing to adapt on those columns
    mask = ctl.adapt_mask.copy()
    mask[ctl.block_slices["w"].stop - form.ref_states.size:ctl.block_slices["w"].stop] = 0.0
    return PIDWrapped(plant_a, replace(ctl, adapt_mask=mask), fixed, ref_model, *extra)
