"""A batch of closed loops as stacked arrays: what the integrators of :mod:`adaptive_ies.simulation.kernel` run.

State of one run: ``z = [x (n), x_r (n), vec(Theta) (m*q)]`` (``Theta`` row-major), then
``[e_D (n), vec(K_D) (m*m)]`` when some run of the batch has the augmented error, then the states
each added law declares (:mod:`adaptive_ies.laws`, registry order) when some run has it. The equations
themselves are in :mod:`adaptive_ies.simulation.equations`; this module only gathers the plants'
and controllers' matrices, the bases (as plans of compiled features, see :func:`basis_plan`) and
the signals.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..control.modifications import none_packed
from ..control.mrac import Controller
from ..exceptions import ValidationError
from ..laws.registry import LAWS, by_name, law_dims
from ..models.basis import Basis
from ..models.plant import Plant
from .equations import CONSTANT, COS, EXTERNAL, IDENTITY, MONOMIAL, PLAN_WIDTH, SIN, aug_size
from .signals import Signal

__all__ = ["Loop", "build_loop", "basis_plan"]

_SIMPLE_FEATURE = re.compile(r"^(sin|cos)\(x(\d+)\)$|^x(\d+)$|^1$")
_FACTOR = re.compile(r"abs\(x(\d+)\)(?:\*\*(\d+))?|x(\d+)(?:\*\*(\d+))?")


def _monomial(name: str, n_states: int) -> list[int] | None:
    """The factor codes of a product of at most three ``x_i`` and ``abs(x_i)`` (powers written out),
    e.g. ``abs(x0)*x1`` -> [-1, 2], ``x0**3`` -> [1, 1, 1]; None for anything else."""
    s, pos, codes = name.replace(" ", ""), 0, []
    while True:
        mt = _FACTOR.match(s, pos)
        if mt is None:
            return None
        absolute = mt.group(1) is not None
        i, power = int(mt.group(1) or mt.group(3)), int(mt.group(2) or mt.group(4) or 1)
        if i >= n_states or power < 1:
            return None
        codes += [-(i + 1) if absolute else i + 1] * power
        pos = mt.end()
        if pos == len(s):
            break
        if s[pos] != "*":
            return None
        pos += 1
    return codes if len(codes) <= PLAN_WIDTH - 1 else None


def basis_plan(basis: Basis) -> np.ndarray:
    """The compiled form of each feature of ``basis``, shape (p, 4) (see :mod:`~adaptive_ies.simulation.equations`).

    ``sin(x3)``, ``cos(x3)``, ``x3``, ``1`` and products of up to three ``x_i`` or ``abs(x_i)``
    (``x0*x1``, ``abs(x0)*x1``, ``x0**3``: the polynomial basis and the wing rock's) are
    evaluated by the compiled equations; any other feature is ``EXTERNAL`` (evaluated in Python,
    see :class:`~adaptive_ies.simulation.kernel.Hooks`).
    """
    plan = np.zeros((basis.size, PLAN_WIDTH), dtype=np.int64)
    for c, name in enumerate(basis.names):
        mt = _SIMPLE_FEATURE.match(name)
        if mt is None:
            codes = _monomial(name, basis.n_states)
            if codes is None:
                plan[c, 0] = EXTERNAL
            else:
                plan[c, :len(codes) + 1] = [MONOMIAL, *codes]
            continue
        if mt.group(1):
            plan[c, :2] = (SIN if mt.group(1) == "sin" else COS, int(mt.group(2)))
        elif mt.group(3):
            plan[c, :2] = (IDENTITY, int(mt.group(3)))
        else:
            plan[c, 0] = CONSTANT
        if plan[c, 1] >= basis.n_states:
            plan[c] = (EXTERNAL, 0, 0, 0)
    return plan


@dataclass(frozen=True, eq=False)
class Loop:
    """Stacked arrays of a batch of closed loops that share n, m, bases and signals.

    Shapes use b for the batch size, ``p`` for the controller basis size, ``pp`` for the plant
    basis size, ``k`` for the exogenous inputs and ``q = m + p + n + 1 + k``.
    """

    n: int
    m: int
    q: int
    A: np.ndarray  # (b, n, n)
    B: np.ndarray  # (b, n, m)
    E: np.ndarray  # (b, n, k)
    D: np.ndarray  # (b, n)
    BrTheta: np.ndarray  # (b, n, pp)  B_r theta_nl
    Br: np.ndarray  # (b, n, m)
    A_m: np.ndarray  # (b, n, n)
    B_m: np.ndarray  # (b, n, m)
    d_m: np.ndarray  # (b, n)
    E_m: np.ndarray  # (b, n, k)
    K_r: np.ndarray  # (b, m, n)
    G: np.ndarray  # (b, m, n)
    sigma: np.ndarray  # (b,)
    mask: np.ndarray  # (b, q)
    plant_basis: Basis
    basis: Basis
    disturbance: Callable[[float], np.ndarray] | None
    x_ref: Signal
    u_ref: Signal
    w: Signal
    z0: np.ndarray  # (b, 2n + m q [+ n + m m])
    has_nonlinearity: np.ndarray  # (b,) bool
    adaptive: np.ndarray  # (b,) bool
    mods: np.ndarray  # (b, R) the law's modifications, packed (Modifications.packed)
    mod_flags: np.ndarray  # (b, 5) bool: e-modification, dead-zone, projection, CRM, augmented error
    laws: np.ndarray | None = None  # (b, R') the added laws' run constants, in the registry's order
    law_sizes: dict[str, tuple[int, ...]] | None = None  # each added law some run has: its layout sizes
    law_flags: np.ndarray | None = None  # (b, len(LAWS)) bool: which run has which law (registry order)

    def law_size(self, law: str, size: str) -> int:
        """The layout size ``size`` of the added law ``law`` (its declared ``sizes``, e.g. L1's
        ``"order"``, concurrent learning's ``"P"``) when some run has the law (0: none)."""
        sizes = (self.law_sizes or {}).get(law)
        return 0 if sizes is None else int(sizes[by_name(law).sizes.index(size)])

    @property
    def cl_sizes(self) -> tuple[int, ...] | None:
        """Concurrent learning's layout sizes (stack size, window, adapted columns) when some run
        has it; ``law_sizes["cl"]``, kept for existing code."""
        return (self.law_sizes or {}).get("cl")

    @property
    def l1_order(self) -> int:
        """The L1 filter's order when some run has L1 (0: none); :meth:`law_size`, kept for existing code."""
        return self.law_size("l1", "order")

    @property
    def batch(self) -> int:
        """Number of runs b."""
        return int(self.z0.shape[0])

    @property
    def size(self) -> int:
        """Length of one run's state vector."""
        return int(self.z0.shape[1])

    @property
    def plan(self) -> np.ndarray:
        """The controller basis's plan (:func:`basis_plan`)."""
        return basis_plan(self.basis)

    @property
    def plant_plan(self) -> np.ndarray:
        """The plant basis's plan."""
        return basis_plan(self.plant_basis)

    @property
    def same_basis(self) -> bool:
        """True when plant and controller share the basis (its features are then evaluated once)."""
        return self.plant_basis.names == self.basis.names

    @property
    def any_adaptive(self) -> bool:
        """True when some run adapts."""
        return bool(np.any(self.adaptive))

    @property
    def augmented(self) -> bool:
        """True when the state carries the augmented error's ``e_D`` and ``K_D``."""
        return bool(self.mod_flags[:, 4].any())

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views ``x (b, n)``, ``x_r (b, n)``, ``Theta (b, m, q)`` of ``z (b, size)``."""
        n = self.n
        return z[:, :n], z[:, n:2 * n], z[:, 2 * n:2 * n + self.m * self.q].reshape(z.shape[0], self.m, self.q)


def build_loop(
    plants: Sequence[Plant],
    controllers: Sequence[Controller],
    x_ref: Signal,
    u_ref: Signal,
    x0: np.ndarray | Sequence[np.ndarray] | None = None,
    w: Signal | None = None,
    xm0: np.ndarray | Sequence[np.ndarray] | None = None,
) -> Loop:
    """Stack plants and controllers (same sizes and bases) into one :class:`Loop`.

    Parameters
    ----------
    plants, controllers : sequences of equal length
        One plant and one controller per run.
    x_ref, u_ref : Signal
        Shared state reference and feed-forward (or command) signals.
    x0 : array_like, optional
        Initial plant state per run (or one for all); ``x_ref(t_0)`` if omitted.
    w : Signal, optional
        Measured exogenous inputs, required when the plants have any.
    xm0 : array_like, optional
        Initial reference-model state per run (or one for all); the plant's ``x0`` if omitted.
    """
    if len(plants) != len(controllers) or not plants:
        raise ValidationError(f"build_loop: give one controller per plant ({len(plants)} plants, {len(controllers)} controllers)")
    p0, c0 = plants[0], controllers[0]
    n, m = p0.n_states, p0.n_inputs
    for i, (pl, c) in enumerate(zip(plants, controllers)):
        if (pl.n_states, pl.n_inputs) != (n, m) or c.theta0.shape[0] != m or c.reference.A_m.shape[0] != n:
            raise ValidationError(f"build_loop: run {i} has other sizes than run 0 (all runs of a batch must share n and m)")
        if c.basis.names != c0.basis.names or pl.basis.names != p0.basis.names:
            raise ValidationError(f"build_loop: run {i} uses another basis than run 0; batch runs must share bases")
        if pl.disturbance is not p0.disturbance:
            raise ValidationError(f"build_loop: run {i} has another disturbance than run 0; batch runs must share d(t)")
    q = c0.theta0.shape[1]
    k = p0.n_exogenous
    if any(pl.n_exogenous != k for pl in plants):
        raise ValidationError("build_loop: all runs of a batch must have the same exogenous inputs w")
    if w is None:
        if k:
            names = ", ".join(p0.model.exogenous)
            raise ValidationError(f"the plant has measured exogenous inputs ({names}); give their signal w")
        w = Signal(0, x_ref.t, None if x_ref.t is None else np.zeros((x_ref.t.size, 0)))
    elif w.size != k:
        raise ValidationError(f"w: expected {k} exogenous inputs per sample, got {w.size}")
    stack = lambda f: np.stack([np.asarray(f(pl, c), dtype=float) for pl, c in zip(plants, controllers)])  # noqa: E731
    if x0 is None:
        x_init = np.tile(x_ref.at(float(x_ref.t[0]) if x_ref.t is not None else 0.0, 0), (len(plants), 1))
    else:
        x_init = np.broadcast_to(np.asarray(x0, dtype=float), (len(plants), n)).copy()
    if x_init.shape != (len(plants), n) or not np.all(np.isfinite(x_init)):
        raise ValidationError(f"x0: expected {n} finite numbers per run, got shape {np.shape(x0)}")
    if xm0 is None:
        xm_init = x_init
    else:
        xm_init = np.broadcast_to(np.asarray(xm0, dtype=float), (len(plants), n)).copy()
        if not np.all(np.isfinite(xm_init)):
            raise ValidationError(f"xm0: expected {n} finite numbers per run, got {np.asarray(xm0).tolist()}")
    theta0 = stack(lambda pl, c: c.theta0.reshape(-1))
    mods = [c.mods for c in controllers]
    mod_flags = np.array([[False] * 5 if md is None else
                          [md.has_e_mod, md.has_dead_zone, md.has_projection, md.has_crm, md.augmented] for md in mods])
    packed = np.stack([none_packed(n, m, q) if md is None else md.packed() for md in mods])
    parts = [x_init, xm_init, theta0]
    if mod_flags[:, 4].any():  # e_D and K_D start at zero
        parts.append(np.zeros((len(plants), aug_size(n, m))))
    p = c0.basis.size
    laws, law_sizes, law_flags = _added_laws(controllers, n, m, p, k)
    for law in LAWS:  # each added law's states at the start (declared by the law)
        if law.name in law_sizes:
            parts.append(law.initial_states(x_init, law_dims(law, n, m, p, k, law_sizes[law.name])))
    return Loop(
        n=n,
        m=m,
        q=q,
        A=stack(lambda pl, c: pl.model.A),
        B=stack(lambda pl, c: pl.model.B),
        E=stack(lambda pl, c: pl.model.E),
        D=stack(lambda pl, c: pl.model.D),
        BrTheta=stack(lambda pl, c: pl.nominal.B @ pl.theta_nl),
        Br=stack(lambda pl, c: pl.nominal.B),
        A_m=stack(lambda pl, c: c.reference.A_m),
        B_m=stack(lambda pl, c: c.reference.B_m),
        d_m=stack(lambda pl, c: c.reference.d_m),
        E_m=stack(lambda pl, c: c.reference.E_m),
        K_r=stack(lambda pl, c: c.reference.K_r),
        G=stack(lambda pl, c: c.G),
        sigma=stack(lambda pl, c: c.sigma),
        mask=stack(lambda pl, c: c.adapt_mask),
        plant_basis=p0.basis,
        basis=c0.basis,
        disturbance=p0.disturbance,
        x_ref=x_ref,
        u_ref=u_ref,
        w=w,
        z0=np.concatenate(parts, axis=1),
        has_nonlinearity=np.array([pl.has_nonlinearity for pl in plants]),
        adaptive=np.array([c.adaptive for c in controllers]),
        mods=packed,
        mod_flags=mod_flags,
        laws=laws,
        law_sizes=law_sizes,
        law_flags=law_flags,
    )


def _added_laws(controllers: Sequence[Controller], n: int, m: int, p: int, k: int
                ) -> tuple[np.ndarray, dict[str, tuple[int, ...]], np.ndarray]:
    """The added laws' run constants per run (registry order), the layout sizes of each law some run
    has, and which run has which law."""
    designs = {law.name: [law.design(c) for c in controllers] for law in LAWS}
    law_sizes = {}
    for law in LAWS:
        sizes = {tuple(law.sizes_of(d)) for d in designs[law.name] if d is not None}
        if len(sizes) > 1:
            raise ValidationError(f"build_loop: the runs of a batch use {law.title} with different sizes "
                                  f"({', '.join(law.sizes)}: {sorted(sizes)}); give them the same, or simulate them apart")
        if sizes:
            law_sizes[law.name] = sizes.pop()
    rows = []
    for i in range(len(controllers)):
        row = []
        for law in LAWS:
            if law.name in law_sizes:
                d = designs[law.name][i]
                row.append(law.constants_off(law_dims(law, n, m, p, k, law_sizes[law.name])) if d is None
                           else d.packed())
        rows.append(np.concatenate(row) if row else np.zeros(0))
    flags = np.array([[designs[law.name][i] is not None for law in LAWS] for i in range(len(controllers))],
                     dtype=bool).reshape(-1, len(LAWS))
    return np.stack(rows), law_sizes, flags
