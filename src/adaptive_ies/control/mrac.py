"""Direct MRAC around a nominal controller (spec section 4) and the LQR-alone controller.

Both controllers are written in one form, ``u = Theta xi`` with the regressor
``xi = [r; phi(x); x; 1; w]`` and ``r = K_r x_ref + u_ref`` (``w``: measured exogenous inputs, if
the model has any):

* LQR alone keeps ``Theta = [I, 0, -K, 0, -B_r^+ E_r]`` fixed, which is exactly
  ``u = -K (x - x_ref) + u_ref - B_r^+ E_r w``;
* MRAC integrates ``dTheta/dt = -Gamma B_r^T P_l e xi^T - sigma Theta`` on every adaptive block,
  with ``e = x - x_r`` and ``A_m^T P_l + P_l A_m = -Q_lyap``.

The reference system is ``dx_r/dt = A_m x_r + B_m r + d_m + E_m w``; under the LQR tracker
``A_m = A_h = A_r - B_r K``, ``B_m = B_r``, ``d_m = D_r`` and ``E_m = (I - B_r B_r^+) E_r``, the part
of ``E_r w`` the feed-forward cannot cancel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ..exceptions import DesignError, ValidationError
from ..models.basis import Basis, named_basis
from ..models.linear import LinearModel
from ..models.plant import Plant
from ..validation import as_matrix, as_scalar, as_square_weight, as_vector, unique_names
from .design import control_effectiveness, matching_gain, pinv_checked
from .lqr import LQRTracker, is_hurwitz, lyap
from .concurrent import ConcurrentLaw, ConcurrentSettings, resolve_concurrent
from .l1 import L1Design, L1Settings, l1_design
from .modifications import Modifications, crm_gain, resolve_modifications

__all__ = [
    "BLOCKS",
    "Controller",
    "MRACSettings",
    "ReferenceModel",
    "fixed_controller",
    "l1_controller",
    "lqr_controller",
    "mrac_controller",
]

#: Regressor blocks in the order they stand in ``xi``.
BLOCKS = ("r", "phi", "x", "bias", "w")


@dataclass(frozen=True)
class ReferenceModel:
    """The reference system ``dx_r/dt = A_m x_r + B_m r(t) + d_m + E_m w(t)``.

    Parameters
    ----------
    A_m : ndarray, shape (n, n)
        Hurwitz reference dynamics [1/s].
    B_m : ndarray, shape (n, m)
        Command input matrix.
    d_m : ndarray, shape (n,)
        Constant drift (``D_r`` under the LQR tracker).
    K_r : ndarray, shape (m, n)
        ``r = K_r x_ref + u_ref``: ``K`` under the LQR tracker, zero when the command is given
        directly as ``u_ref`` (textbook MRAC).
    E_m : ndarray, shape (n, k), optional
        Response to the measured exogenous inputs ``w`` (none if omitted).
    """

    A_m: np.ndarray
    B_m: np.ndarray
    d_m: np.ndarray
    K_r: np.ndarray
    E_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.E_m is None:
            object.__setattr__(self, "E_m", np.zeros((np.shape(self.A_m)[0], 0)))

    @classmethod
    def from_lqr(cls, tracker: LQRTracker) -> ReferenceModel:
        """The nominal model under the LQR with the feed-forward ``-B_r^+ E_r w`` (spec section 4)."""
        Br, Er = tracker.model.B, tracker.model.E
        E_m = Er - Br @ (np.linalg.pinv(Br) @ Er)
        return cls(tracker.A_h, Br.copy(), tracker.model.D.copy(), tracker.K.copy(), E_m)

    @classmethod
    def given(cls, A_m: Any, B_m: Any, d_m: Any = None) -> ReferenceModel:
        """A reference model given directly; the command ``r(t)`` is passed as ``u_ref``."""
        A_m = as_matrix("A_m", A_m)
        n = A_m.shape[0]
        if A_m.shape != (n, n):
            raise ValidationError(f"A_m: expected a square matrix, got {A_m.shape}")
        if not is_hurwitz(A_m):
            raise DesignError(f"A_m is not Hurwitz (eigenvalues {np.linalg.eigvals(A_m)}); choose a stable reference model")
        B_m = as_matrix("B_m", B_m, (n, None))
        d_m = np.zeros(n) if d_m is None else as_vector("d_m", d_m, n)
        return cls(A_m, B_m, d_m, np.zeros((B_m.shape[1], n)))


@dataclass(frozen=True)
class MRACSettings:
    """Hyper-parameters and structure of the adaptive law.

    Parameters
    ----------
    gamma : float or ndarray (m, m)
        Adaptation gain Gamma (scalar means ``gamma I``); the paper uses 1e-4.
    q_lyap : float or ndarray (n, n)
        Q of the Lyapunov equation for ``P_l``; the paper uses 1e-6.
    sigma : float
        sigma-modification leakage [1/s]; 0 disables it.
    explicit_d : bool
        Add the bias block (regressor 1) that estimates the D error explicitly.
    use_basis : bool
        Include the basis block ``phi(x)``.
    basis : Basis, optional
        The controller's basis (``sin`` of every state if omitted).
    initial : {"paper", "nominal"} or dict
        Initial estimates: the paper's Table 2 rule, the nominal controller's values
        (``Theta_r = I``, ``Theta_x = -K``, others 0), or a dict of block name -> array.
    lambda0_factor : float
        The paper's ``Lambda_0 = 0.8 Lambda``.
    initial_fraction : float
        The paper's 0.75 fraction of the ideal ``Theta_phi`` and ``theta_1``.
    leak_to : {"zero", "initial", "nominal"}
        Centre ``Theta_c`` of the sigma- and e-modification leakage ``-lambda (Theta - Theta_c)``.
        The paper leaks towards zero; towards the nominal gains the leakage no longer fights the
        nominal controller.
    e_modification : float
        e-modification gain ``mu`` (leakage rate ``mu ||G e||`` added to ``sigma``); 0 disables it.
    dead_zone : float or array_like (n,)
        Error size ``e_0`` per state [state units] below which adaptation stops (continuous
        dead-zone ``max(0, 1 - 1/||e / e_0||)``); 0 disables it.
    projection : float or dict, optional
        Lavretsky's projection per block: the outer radius of each block's ball around the nominal
        gains (a number for every block, or ``{"x": 2.0, "bias": 0.5, ...}``).
    projection_eps : float
        Boundary-layer width of the projection, in (0, 1].
    crm : float or array_like (n, n), optional
        ``L`` of the closed-loop reference model ``dx_r/dt = A_m x_r + f - L (x - x_r)`` (a number
        means ``L I``; ``A_m + L`` must be Hurwitz, so a negative number speeds the error up).
        ``P_l`` is then solved from ``A_m + L``.
    augmented_error : bool
        Drive every law by the augmented error ``e_u = e - e_D`` of Karason & Annaswamy (needs
        actuator limits to matter: ``du = u - u_cmd``).
    gamma_d : float or ndarray (m, m)
        ``Gamma_D`` of the augmented error's gain ``K_D``.
    concurrent : ConcurrentSettings, optional
        Concurrent learning (Chowdhary & Johnson): a history stack of recorded regressors and
        model-error estimates and the term ``-Gamma_c sum_j (Theta xi_j - y_j) xi_j^T`` added to
        the law (:mod:`adaptive_ies.control.concurrent`).
    fixed_blocks : tuple of str
        Blocks of ``Theta`` (``r``, ``phi``, ``x``, ``w``) kept at their initial estimates (e.g.
        ``("r", "x")`` to learn the nonlinearity only, as Chowdhary's wing rock does).
    """

    gamma: Any = 1e-4
    q_lyap: Any = 1e-6
    sigma: float = 0.0
    explicit_d: bool = False
    use_basis: bool = True
    basis: Basis | None = None
    initial: Literal["paper", "nominal"] | dict[str, Any] = "paper"
    lambda0_factor: float = 0.8
    initial_fraction: float = 0.75
    leak_to: Literal["zero", "initial", "nominal"] = "zero"
    e_modification: float = 0.0
    dead_zone: Any = 0.0
    projection: Any = None
    projection_eps: float = 0.1
    crm: Any = None
    augmented_error: bool = False
    gamma_d: Any = 1.0
    concurrent: ConcurrentSettings | None = None
    fixed_blocks: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class Controller:
    """A resolved controller: everything the simulator needs, as arrays.

    Parameters
    ----------
    name : str
        Label (e.g. ``"lqr"``, ``"mrac"``, ``"mrac_explicit_d"``).
    reference : ReferenceModel
        The reference system.
    basis : Basis
        Controller basis ``phi``.
    theta0 : ndarray, shape (m, q)
        Initial ``Theta`` over all blocks ``[r, phi, x, bias, w]`` (``q = m + p + n + 1 + k``).
    adapt_mask : ndarray, shape (q,)
        1 where the column of ``Theta`` adapts, 0 where it stays fixed.
    G : ndarray, shape (m, n)
        ``Gamma B_r^T P_l`` (zero for a fixed controller).
    sigma : float
        Leakage [1/s].
    P_l : ndarray, shape (n, n)
        Lyapunov matrix (zeros for a fixed controller).
    gamma : ndarray, shape (m, m)
        Gamma (zeros for a fixed controller).
    theta_ideal : ndarray, shape (m, q)
        Ideal values where defined (NaN where not, e.g. the bias block with implicit D).
    settings : MRACSettings, optional
        The settings it was resolved from.
    labels : tuple of str
        Column labels of ``Theta`` (flattened, row-major).
    mods : Modifications, optional
        Leakage centre, e-modification, dead-zone, projection, closed-loop reference model and
        augmented error (:mod:`adaptive_ies.control.modifications`); None: the plain law.
    concurrent : ConcurrentLaw, optional
        Concurrent learning added to the law (None: without).
    l1 : L1Design, optional
        The L1 augmentation of the fixed ``Theta`` (:func:`l1_controller`; None: without).
    laws : dict
        The designs of the other added laws it has, by their registered name
        (:mod:`adaptive_ies.laws.registry`; e.g. ``{"hedging": ...}``).
    """

    name: str
    reference: ReferenceModel
    basis: Basis
    theta0: np.ndarray
    adapt_mask: np.ndarray
    G: np.ndarray
    sigma: float
    P_l: np.ndarray
    gamma: np.ndarray
    theta_ideal: np.ndarray
    settings: MRACSettings | None = None
    labels: tuple[str, ...] = field(default=())
    mods: Modifications | None = None
    concurrent: ConcurrentLaw | None = None
    l1: L1Design | None = None
    laws: dict[str, Any] = field(default_factory=dict)

    @property
    def adaptive(self) -> bool:
        """True when some block adapts."""
        return bool(np.any(self.adapt_mask) and np.any(self.G != 0))

    @property
    def block_slices(self) -> dict[str, slice]:
        """Column ranges of each block in ``Theta``."""
        m, n, p = self.theta0.shape[0], self.reference.A_m.shape[0], self.basis.size
        return _block_slices(m, p, n, self.reference.E_m.shape[1])


def _block_slices(m: int, p: int, n: int, k: int) -> dict[str, slice]:
    """Column ranges of the blocks ``r, phi, x, bias, w`` of ``Theta``."""
    sizes = {"r": m, "phi": p, "x": n, "bias": 1, "w": k}
    out, start = {}, 0
    for b in BLOCKS:
        out[b] = slice(start, start + sizes[b])
        start += sizes[b]
    return out


def regressor_names(m: int, n: int, basis: Basis, exogenous: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Names of the regressor's entries ``xi = [r; phi(x); x; 1; w]``, each prefixed by its block.

    ``r:r0 .. r:r<m-1>``, ``phi:<feature>`` (the basis's names), ``x:x0 .. x:x<n-1>``, ``bias``,
    ``w:<exogenous input>``. The prefix keeps a basis feature ``x0`` apart from the state-feedback
    entry ``x0``. Commas become ``;`` so that every name is a safe CSV header.

    Raises
    ------
    ValidationError
        Two entries have the same name (a basis that lists a feature twice, two exogenous inputs
        of the same name).
    """
    names = ([f"r:r{j}" for j in range(m)] + [f"phi:{b}".replace(",", ";") for b in basis.names]
             + [f"x:x{j}" for j in range(n)] + ["bias"] + [f"w:{w}".replace(",", ";") for w in exogenous])
    unique_names("the regressor", names)
    return tuple(names)


def _column_labels(m: int, n: int, basis: Basis, exogenous: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Labels of ``Theta``'s entries, row-major: ``Theta[u<row>;<regressor entry>]``."""
    return tuple(f"Theta[u{i};{c}]" for i in range(m) for c in regressor_names(m, n, basis, exogenous))


def lqr_controller(tracker: LQRTracker, basis: Basis | None = None) -> Controller:
    """The LQR tracker alone, in the common ``u = Theta xi`` form (no adaptation).

    With measured exogenous inputs the law has the feed-forward ``-B_r^+ E_r w``.
    """
    return fixed_controller(tracker.model, ReferenceModel.from_lqr(tracker), tracker.K, basis, name="lqr")


def fixed_controller(model: LinearModel, reference: ReferenceModel, K: np.ndarray, basis: Basis | None = None, *,
                     name: str) -> Controller:
    """A fixed state feedback ``u = -K (x - x_ref) + u_ref - B^+ E w`` in the ``u = Theta xi`` form.

    Parameters
    ----------
    model : LinearModel
        The nominal model (sizes, ``B`` and ``E`` of the feed-forward, names).
    reference : ReferenceModel
        The closed loop it forms with ``model`` (its ``K_r`` forms the command).
    K : ndarray (m, n)
        State gain.
    basis : Basis, optional
        The regressor's basis block (unused: its gains stay zero); ``sin`` of every state if omitted.
    name : str
        Label.
    """
    n, m = model.n_states, model.n_inputs
    basis = basis or named_basis("sin", n)
    p = basis.size
    theta_w = -np.linalg.pinv(model.B) @ model.E
    theta0 = np.hstack([np.eye(m), np.zeros((m, p)), -np.asarray(K, float), np.zeros((m, 1)), theta_w])
    q = theta0.shape[1]
    return Controller(
        name=name,
        reference=reference,
        basis=basis,
        theta0=theta0,
        adapt_mask=np.zeros(q),
        G=np.zeros((m, n)),
        sigma=0.0,
        P_l=np.zeros((n, n)),
        gamma=np.zeros((m, m)),
        theta_ideal=np.full((m, q), np.nan),
        labels=_column_labels(m, n, basis, model.exogenous),
    )


def _gamma_matrix(gamma: Any, m: int) -> np.ndarray:
    g = np.asarray(gamma, dtype=float)
    if g.ndim == 0:
        as_scalar("gamma", float(g), minimum=0.0, strict=True)
        return float(g) * np.eye(m)
    return as_square_weight("gamma", g, m, positive_definite=True)


def mrac_controller(
    plant: Plant,
    settings: MRACSettings = MRACSettings(),
    *,
    tracker: LQRTracker | None = None,
    reference: ReferenceModel | None = None,
    name: str | None = None,
) -> Controller:
    """Resolve the direct MRAC of spec section 4 for ``plant``.

    Parameters
    ----------
    plant : Plant
        The true plant (its ``model`` is only used for the ideal values and the paper's
        initial-estimate rule, which assumes knowledge of Lambda and D).
    settings : MRACSettings
        Hyper-parameters.
    tracker : LQRTracker, optional
        The nominal controller; its closed loop is the reference model.
    reference : ReferenceModel, optional
        A reference model given directly (instead of ``tracker``).
    name : str, optional
        Label; ``"mrac"`` or ``"mrac_explicit_d"`` by default.

    Raises
    ------
    DesignError
        Non-Hurwitz reference model, singular ``B_r`` or ``B`` where an inverse is needed.
    """
    if (tracker is None) == (reference is None):
        raise ValidationError("mrac_controller: give exactly one of tracker= or reference=")
    ref = ReferenceModel.from_lqr(tracker) if tracker is not None else reference
    n, m = plant.n_states, plant.n_inputs
    nominal: LinearModel = plant.nominal
    if ref.A_m.shape != (n, n) or ref.B_m.shape != (n, m):
        raise ValidationError(
            f"reference model is {ref.A_m.shape[0]} states x {ref.B_m.shape[1]} inputs; the plant is {n} x {m}"
        )
    s = settings
    basis = s.basis or named_basis("sin", n)
    if basis.n_states != n:
        raise ValidationError(f"MRAC basis takes {basis.n_states} states; the plant has {n}")
    p = basis.size
    gamma = _gamma_matrix(s.gamma, m)
    sigma = as_scalar("sigma", s.sigma, minimum=0.0)
    L = np.zeros((n, n)) if s.crm is None else crm_gain(s.crm, ref.A_m)
    P_l = lyap(ref.A_m + L, s.q_lyap)  # with a closed-loop reference model the error decays with A_m + L
    with np.errstate(over="ignore", invalid="ignore"):
        G = gamma @ nominal.B.T @ P_l
    if not np.all(np.isfinite(G)):
        raise DesignError(f"the adaptation gain G = Gamma B_r^T P_l overflows (gamma = {s.gamma}, q_lyap = "
                          f"{s.q_lyap}): choose a smaller gamma or q_lyap")

    # Ideal values (spec section 4), over the blocks [r, phi, x, bias].
    A, B, D = plant.model.A, plant.model.B, plant.model.D
    Lam = control_effectiveness(B, nominal.B)
    Lam_inv = pinv_checked("Lambda = B_r^-1 B", Lam)
    B_inv = pinv_checked("B (plant input matrix)", B)
    theta_r = B_inv @ ref.B_m  # = Lambda^-1 when B_m = B_r
    theta_x, _ = matching_gain(A, B, ref.A_m)
    same_basis = plant.basis.names == basis.names
    theta_phi = -Lam_inv @ plant.theta_nl if same_basis else np.full((m, p), np.nan)
    theta_1 = -B_inv @ (D - ref.d_m)
    k = plant.n_exogenous
    if ref.E_m.shape != (n, k):
        raise ValidationError(f"reference model takes {ref.E_m.shape[1]} exogenous inputs; the plant has {k}")
    theta_w = B_inv @ (ref.E_m - plant.model.E)  # matching: B Theta_w + E = E_m
    ideal = np.hstack([theta_r, theta_phi, theta_x, theta_1[:, None], theta_w])

    mask = np.concatenate([np.ones(m), np.full(p, 1.0 if s.use_basis else 0.0), np.ones(n),
                           [1.0 if s.explicit_d else 0.0], np.ones(k)])
    if not s.explicit_d:
        ideal[:, m + p + n] = np.nan  # the bias column (the w block follows it)
    if not s.use_basis:
        ideal[:, m:m + p] = np.nan
    blocks = _block_slices(m, p, n, k)

    theta0 = _initial_estimates(s, plant, ref, Lam, basis, n, m, p)
    theta0[:, mask == 0] = 0.0  # unused blocks stay at zero
    nominal_theta = _nominal_estimates(plant, ref, m, p)
    nominal_theta[:, mask == 0] = 0.0
    for b in s.fixed_blocks:  # kept at their initial estimates (not zeroed as the unused blocks are)
        if b not in ("r", "phi", "x", "w"):
            raise ValidationError(f"fixed_blocks: unknown block {b!r}; use r, phi, x or w (the bias follows explicit_d)")
        mask[blocks[b]] = 0.0
    mods = resolve_modifications(s, n=n, m=m, theta0=theta0, nominal_theta=nominal_theta, blocks=blocks, P_l=P_l,
                                 B_r=nominal.B, crm=L)
    return Controller(
        name=name or ("mrac_explicit_d" if s.explicit_d else "mrac"),
        reference=ref,
        basis=basis,
        theta0=theta0,
        adapt_mask=mask,
        G=G,
        sigma=sigma,
        P_l=P_l,
        gamma=gamma,
        theta_ideal=ideal,
        settings=s,
        labels=_column_labels(m, n, basis, plant.nominal.exogenous),
        mods=mods,
        concurrent=None if s.concurrent is None else resolve_concurrent(
            s.concurrent, mask=mask, A_m=ref.A_m, B_m=ref.B_m, d_m=ref.d_m, E_m=ref.E_m, nominal=nominal),
    )


def l1_controller(
    plant: Plant,
    settings: L1Settings = L1Settings(),
    *,
    tracker: LQRTracker | None = None,
    reference: ReferenceModel | None = None,
    basis: Basis | None = None,
    name: str = "l1",
) -> Controller:
    """The nominal controller (the LQR tracker's, or the one matching a given reference model)
    augmented by L1 adaptive control (Hovakimyan & Cao; :mod:`adaptive_ies.control.l1`).

    ``u = Theta_nom xi + u_ad``: ``Theta`` stays at the nominal gains (``Theta_r = B_r^+ B_m``,
    ``Theta_x = B_r^+ (A_m - A_r)``, the feed-forward of ``w``) and ``u_ad`` is the filtered output
    of the predictor-based estimate (:func:`adaptive_ies.laws.l1.l1_rhs_at`).

    Raises
    ------
    ValidationError, DesignError
        Neither or both of ``tracker`` and ``reference``; a non-Hurwitz ``A_m``; a bandwidth per
        input that does not match.
    """
    if (tracker is None) == (reference is None):
        raise ValidationError("l1_controller: give exactly one of tracker= or reference=")
    if not isinstance(settings, L1Settings):
        raise ValidationError(f"l1_controller: settings must be L1Settings, got {type(settings).__name__}")
    ref = ReferenceModel.from_lqr(tracker) if tracker is not None else reference
    n, m = plant.n_states, plant.n_inputs
    if ref.A_m.shape != (n, n) or ref.B_m.shape != (n, m):
        raise ValidationError(
            f"reference model is {ref.A_m.shape[0]} states x {ref.B_m.shape[1]} inputs; the plant is {n} x {m}")
    basis = basis or named_basis("sin", n)
    p = basis.size
    theta0 = _nominal_estimates(plant, ref, m, p)
    q = theta0.shape[1]
    return Controller(
        name=name, reference=ref, basis=basis, theta0=theta0, adapt_mask=np.zeros(q), G=np.zeros((m, n)), sigma=0.0,
        P_l=np.zeros((n, n)), gamma=np.zeros((m, m)), theta_ideal=np.full((m, q), np.nan),
        labels=_column_labels(m, n, basis, plant.nominal.exogenous), l1=l1_design(ref.A_m, ref.B_m, settings))


def _nominal_estimates(plant: Plant, ref: ReferenceModel, m: int, p: int) -> np.ndarray:
    """The nominal controller's ``Theta`` over ``[r, phi, x, bias, w]`` (see :func:`_initial_estimates`)."""
    Br_inv = pinv_checked("B_r (nominal input matrix)", plant.nominal.B)
    return np.hstack([Br_inv @ ref.B_m, np.zeros((m, p)), Br_inv @ (ref.A_m - plant.nominal.A), np.zeros((m, 1)),
                      Br_inv @ (ref.E_m - plant.nominal.E)])


def _initial_estimates(
    s: MRACSettings, plant: Plant, ref: ReferenceModel, Lam: np.ndarray, basis: Basis, n: int, m: int, p: int
) -> np.ndarray:
    """Theta(0) over [r, phi, x, bias, w] by the paper's rule, the nominal rule, or given blocks.

    The nominal values are what the controller would use if the plant were the nominal model:
    ``Theta_r = B_r^-1 B_m`` (I under the LQR), ``Theta_x = B_r^-1 (A_m - A_r)`` (-K under the LQR)
    and ``Theta_w = B_r^-1 (E_m - E_r)`` (the LQR's feed-forward). The paper's rule leaves
    ``Theta_w`` at its nominal value.
    """
    nominal_theta = _nominal_estimates(plant, ref, m, p)
    k = ref.E_m.shape[1]
    if isinstance(s.initial, dict):
        theta = nominal_theta.copy()
        blocks = _block_slices(m, p, n, k)
        for key, value in s.initial.items():
            if key not in blocks:
                raise ValidationError(f"MRAC initial: unknown block {key!r}; use r, phi, x, bias or w")
            arr = np.asarray(value, dtype=float)
            if key == "bias" and arr.size == m:
                arr = arr.reshape(m, 1)
            cols = blocks[key]
            theta[:, cols] = as_matrix(f"initial.{key}", arr, (m, cols.stop - cols.start))
        return theta
    if s.initial == "nominal":
        return nominal_theta
    if s.initial != "paper":
        raise ValidationError(f"MRAC initial: expected 'paper', 'nominal' or a dict of blocks, got {s.initial!r}")
    # Paper's Table 2: Lambda_0 = 0.8 Lambda, 75 % of the ideal nonlinearity and D-error terms.
    Br_inv = pinv_checked("B_r (nominal input matrix)", plant.nominal.B)
    theta_r_nom, theta_x_nom = nominal_theta[:, :m], nominal_theta[:, m + p:m + p + n]
    theta_w_nom = nominal_theta[:, m + p + n + 1:]
    lam0_inv = pinv_checked("Lambda_0", s.lambda0_factor * Lam)
    frac = s.initial_fraction
    same_basis = plant.basis.names == basis.names
    theta_phi0 = -lam0_inv @ (frac * plant.theta_nl) if same_basis else np.zeros((m, p))
    theta_10 = -lam0_inv @ (frac * Br_inv @ (plant.model.D - ref.d_m))
    return np.hstack([lam0_inv @ theta_r_nom, theta_phi0, theta_x_nom, theta_10[:, None], theta_w_nom])
