"""The sampled direct MRAC of a controller as plain numbers: what the generated C code is made of.

:func:`sampled_law` reads the constants the online controller
(:class:`~adaptive_ies.online.controller.OnlineController`) runs on, from an instance of it, so the
FMU's numbers are those of the Python law by construction: the command gain ``K_r``, the
adaptation gain ``G = Gamma B_r^T P_l``, the reference model ``(A_m, B_m, d_m, E_m)``, the initial
estimates, the adaptation mask, the leakage ``sigma`` and its centre, the law's modifications
(e-modification, dead-zone, projection, closed-loop reference model, augmented error: the run
constants the online controller's work vector holds), the basis plan and the integration
tolerance. Laws the C code does not carry (concurrent learning, the L1 augmentation with a
modification, features evaluated in Python) are refused with a clear error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.mrac import Controller
from ..exceptions import ValidationError
from ..laws.registry import LAWS
from ..online.controller import OnlineController
from ..simulation.equations import (
    AUG,
    CONSTANT,
    COS,
    CRM,
    DEADZONE,
    EMOD,
    EPS,
    IDENTITY,
    LAW_FLAG,
    MONOMIAL,
    MU,
    O_BR,
    O_E0,
    O_GD,
    O_L,
    O_PAR,
    O_PB,
    O_RAD,
    O_TL,
    O_TP,
    PROJ,
    SIN,
)

__all__ = ["SampledLaw", "sampled_law"]


@dataclass(frozen=True, eq=False)
class SampledLaw:
    """The numbers of one sampled direct MRAC (sizes n, m, q, p, k; arrays row-major).

    Attributes
    ----------
    n, m, p, k, q : int
        States, inputs, basis features, exogenous inputs, regressor size ``m + p + n + 1 + k``.
    K_r, G : ndarray (m, n)
        Command gain (``r = K_r x_ref + u_ref``) and adaptation gain ``Gamma B_r^T P_l``.
    A_m, B_m, d_m, E_m : ndarray
        Reference model ``dx_r/dt = A_m x_r + B_m r + d_m + E_m w``.
    theta0, theta_c : ndarray (m, q)
        Initial estimates and the leakage's centre.
    mask : ndarray (q,)
        1 where a regressor column adapts.
    l1 : ndarray or None
        The L1 augmentation's constants (:meth:`~adaptive_ies.control.l1.L1Design.packed`): gain,
        bounds, eps, zeta, law (1 piecewise), bandwidths, ``P B_m``, ``B_m``, the piecewise gain,
        ``B_m^+``, the projection centres; None without L1.
    l1_order : int
        The L1 filter's order (0 without L1).
    x_r0 : ndarray (n,) or None
        Initial reference-model state; None: the first measurement (as the online controller's default).
    sigma : float
        Leakage [1/s].
    adaptive : bool
        False for a fixed controller (the LQR alone).
    rtol : float
        Relative tolerance of the reference model's DOPRI5 between calls (absolute ``1e-2 rtol``).
    plan : ndarray of int (p, 4)
        The basis plan (:func:`adaptive_ies.simulation.loop.basis_plan`).
    state_names, input_names, state_units, input_units, exogenous : tuple of str
        Labels of the nominal model.
    name : str
        The controller's name.
    e_mod : float
        e-modification gain ``mu`` (0: off).
    dead_zone_inv : ndarray (n,) or None
        ``1 / e_0`` per state of the dead-zone; None: no dead-zone.
    proj_radius : ndarray (5,) or None
        Projection radius per block ``r, phi, x, bias, w`` (0: not projected); None: no projection.
    proj_eps : float
        The projection's boundary layer.
    proj_centre : ndarray (m, q) or None
        The projection's centre (the nominal gains).
    crm : ndarray (n, n) or None
        ``L`` of the closed-loop reference model; None: open loop.
    gamma_d, B_r, P_l_B_r : ndarray or None
        The augmented error's ``Gamma_D`` (m, m), ``B_r`` (n, m) and ``P_l B_r`` (n, m); None: no augmented error.
    """

    n: int
    m: int
    p: int
    k: int
    q: int
    K_r: np.ndarray
    G: np.ndarray
    A_m: np.ndarray
    B_m: np.ndarray
    d_m: np.ndarray
    E_m: np.ndarray
    theta0: np.ndarray
    theta_c: np.ndarray
    mask: np.ndarray
    x_r0: np.ndarray | None
    l1: np.ndarray | None
    l1_order: int
    sigma: float
    adaptive: bool
    rtol: float
    plan: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    exogenous: tuple[str, ...]
    name: str
    e_mod: float = 0.0
    dead_zone_inv: np.ndarray | None = None
    proj_radius: np.ndarray | None = None
    proj_eps: float = 0.1
    proj_centre: np.ndarray | None = None
    crm: np.ndarray | None = None
    gamma_d: np.ndarray | None = None
    B_r: np.ndarray | None = None
    P_l_B_r: np.ndarray | None = None

    @property
    def modifications(self) -> tuple[str, ...]:
        """The modifications the law has, by name (``emod``, ``deadzone``, ``proj``, ``crm``, ``aug``)."""
        return tuple(name for name, on in (("emod", self.e_mod != 0.0), ("deadzone", self.dead_zone_inv is not None),
                                           ("proj", self.proj_radius is not None), ("crm", self.crm is not None),
                                           ("aug", self.gamma_d is not None)) if on)


def sampled_law(controller: Controller, *, rtol: float = 1e-8, x_r0: np.ndarray | None = None, state_names: tuple[str, ...] = (),
                input_names: tuple[str, ...] = (), state_units: tuple[str, ...] = (),
                input_units: tuple[str, ...] = (), exogenous: tuple[str, ...] = ()) -> SampledLaw:
    """The numbers of ``controller``'s sampled law, as :class:`~adaptive_ies.online.controller.OnlineController` runs it
    (``OnlineController(controller, rtol=rtol, x_r0=x_r0)``).

    Raises
    ------
    ValidationError
        A law the C code does not carry: concurrent learning, the L1 augmentation with a
        modification of the MRAC law, or a basis feature other than
        ``sin(x_i)``, ``cos(x_i)``, ``x_i``, ``1`` and products of up to three ``x_i`` / ``abs(x_i)``.
    """
    if not isinstance(controller, Controller):
        raise ValidationError(f"export: expected a Controller, got {type(controller).__name__}")
    ctl = OnlineController(controller, rtol=rtol, x_r0=x_r0)
    F = ctl._F
    mods = [label for flag, label in ((EMOD, "e-modification"), (DEADZONE, "dead-zone"), (PROJ, "projection"),
                                      (CRM, "closed-loop reference model"), (AUG, "augmented error")) if F[flag]]
    for law in LAWS:  # the added laws the generated C code does not carry (each law's declaration says)
        if not law.in_fmu and law.design(controller) is not None:
            raise ValidationError("export: the FMU carries the direct MRAC with its modifications and the L1 "
                                  f"augmentation; this law has {law.title}")
    if controller.l1 is not None and controller.l1.settings.predictor_input != "command":
        raise ValidationError("export: the FMU's L1 predictor integrates the command (predictor_input = 'command'); "
                              "this law's predictor takes the applied input: export it with the default")
    if F[LAW_FLAG["l1"]] and mods:
        raise ValidationError(f"export: the FMU carries the L1 augmentation without modifications of the MRAC law; "
                              f"this law has {', '.join(mods)}")
    plan = np.asarray(ctl._plan, dtype=np.int64)
    if plan.size and not np.all(np.isin(plan[:, 0], (SIN, COS, IDENTITY, CONSTANT, MONOMIAL))):
        bad = [controller.basis.names[i] for i in np.flatnonzero(~np.isin(plan[:, 0], (SIN, COS, IDENTITY, CONSTANT,
                                                                                         MONOMIAL)))]
        raise ValidationError(f"export: basis features {bad} are evaluated in Python; the FMU takes sin(x_i), cos(x_i), "
                              "x_i, 1 and products of up to three x_i or abs(x_i)")
    n, m, q, k = ctl.n, ctl.m, ctl.q, ctl.k
    ref = controller.reference
    o_tl = int(ctl._I[O_TL])
    W, I = ctl._W, ctl._I

    def blk(slot: int, *shape: int) -> np.ndarray:  # a block of the work vector's run constants
        at = int(I[slot])
        return np.array(W[at:at + int(np.prod(shape))], float).reshape(shape)

    aug = bool(F[AUG])
    return SampledLaw(
        n=n, m=m, p=controller.basis.size, k=k, q=q,
        K_r=np.array(ref.K_r, float).reshape(m, n), G=np.array(controller.G, float).reshape(m, n),
        A_m=np.array(ref.A_m, float), B_m=np.array(ref.B_m, float).reshape(n, m), d_m=np.array(ref.d_m, float),
        E_m=np.array(ref.E_m, float).reshape(n, k), theta0=np.array(controller.theta0, float).reshape(m, q),
        theta_c=np.array(ctl._W[o_tl:o_tl + m * q]).reshape(m, q), mask=np.array(ctl._mask, float),
        x_r0=None if x_r0 is None else np.array(x_r0, float).reshape(n),
        # L1Design.packed less its last block (the predictor's input: the command, checked above)
        l1=None if controller.l1 is None else np.array(controller.l1.packed()[:-1], float),
        l1_order=0 if controller.l1 is None else int(controller.l1.settings.filter_order),
        sigma=float(ctl._sigma), adaptive=bool(controller.adaptive), rtol=float(rtol), plan=plan,
        state_names=tuple(state_names) or tuple(f"x{i}" for i in range(n)),
        input_names=tuple(input_names) or tuple(f"u{i}" for i in range(m)),
        state_units=tuple(state_units) or ("",) * n, input_units=tuple(input_units) or ("",) * m,
        exogenous=tuple(exogenous) or tuple(f"w{i}" for i in range(k)), name=controller.name,
        e_mod=float(W[int(I[O_PAR]) + MU]) if F[EMOD] else 0.0,
        dead_zone_inv=blk(O_E0, n) if F[DEADZONE] else None,
        proj_radius=blk(O_RAD, 5) if F[PROJ] else None, proj_eps=float(W[int(I[O_PAR]) + EPS]),
        proj_centre=blk(O_TP, m, q) if F[PROJ] else None, crm=blk(O_L, n, n) if F[CRM] else None,
        gamma_d=blk(O_GD, m, m) if aug else None, B_r=blk(O_BR, n, m) if aug else None,
        P_l_B_r=blk(O_PB, n, m) if aug else None)
