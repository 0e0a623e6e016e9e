"""Batches of perturbed plants and their controllers, built as arrays (no Python object per run).

A Monte Carlo batch is many copies of the nominal model with a few coefficients replaced by draws,
each run by the same few controller designs. Everything the simulators need is then one of:

* shared by every run: the LQR tracker (designed on the nominal model), the reference model
  (``A_m = A_r - B_r K``), the Lyapunov matrix ``P_l`` and the adaptation gain
  ``G = Gamma B_r^T P_l``, the mask, the leakage and the law's modifications. These come from one
  call of :func:`~adaptive_ies.control.mrac.mrac_controller` (or
  :func:`~adaptive_ies.control.mrac.lqr_controller`) per design, which also runs every design check;
  no Riccati or Lyapunov equation is solved per run;
* per run: the plant's ``A, B, D, E`` (the nominal with the drawn entries written in) and, under the
  paper's rule for the initial estimates, ``Theta(0)``, which depends on the plant through
  ``Lambda = B_r^-1 B`` and ``D`` (:func:`paper_theta0`, the rule of
  :func:`~adaptive_ies.control.mrac.mrac_controller` on a stack of plants).

:func:`perturbed_loop` fills the continuous simulator's :class:`~adaptive_ies.simulation.loop.Loop`
directly, and :func:`adaptive_ies.online.perturbed.perturbed_online` the compiled sampled loop's
packed controller buffers (:func:`adaptive_ies.online.sampled_kernel.run_arrays`). Both give the arrays that building one
:class:`~adaptive_ies.models.plant.Plant` and one controller per run gives, bit for bit (the same
operations, batched: ``tests/test_perturbed.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.design import ILL_CONDITIONED
from ..control.lqr import LQRTracker
from ..control.mrac import Controller, MRACSettings, lqr_controller, mrac_controller
from ..control.modifications import none_packed
from ..exceptions import DesignError, ValidationError
from ..laws.registry import LAWS
from ..models.basis import Basis, named_basis
from ..models.linear import LinearModel
from ..models.plant import Plant
from .equations import aug_size
from .loop import Loop
from .signals import Signal

__all__ = ["PerturbedPlants", "perturbed_plants", "Design", "designs_of", "paper_theta0", "prototypes",
           "perturbed_loop"]


@dataclass(frozen=True, eq=False)
class PerturbedPlants:
    """``b`` plants: the nominal model with chosen entries replaced per plant.

    Attributes
    ----------
    nominal : LinearModel
        The designer's model ``(A_r, B_r, D_r, E_r)``.
    A, B, D, E : ndarray, shapes (b, n, n), (b, n, m), (b, n), (b, n, k)
        Each plant's linear part.
    theta_nl : ndarray, shape (m, p)
        The matched nonlinearity ``B_r theta_nl phi(x)`` every plant has.
    basis : Basis
        The plants' ``phi``.
    """

    nominal: LinearModel
    A: np.ndarray
    B: np.ndarray
    D: np.ndarray
    E: np.ndarray
    theta_nl: np.ndarray
    basis: Basis

    @property
    def batch(self) -> int:
        """Number of plants b."""
        return int(self.A.shape[0])

    def plant(self, i: int) -> Plant:
        """Plant ``i`` as a :class:`~adaptive_ies.models.plant.Plant` (the per-run path's object)."""
        model = self.nominal.with_matrices(A=self.A[i], B=self.B[i], D=self.D[i], E=self.E[i])
        return Plant(model, self.nominal, theta_nl=self.theta_nl, basis=self.basis, name="draw")


def perturbed_plants(nominal: LinearModel, targets: Sequence[tuple[str, tuple[int, ...]]], values: np.ndarray, *,
                     theta_nl: Any = None, basis: Basis | None = None) -> PerturbedPlants:
    """The nominal model with entry ``targets[j]`` set to ``values[:, j]`` in plant ``i`` (row ``i``).

    Parameters
    ----------
    nominal : LinearModel
        The nominal model.
    targets : sequence of (matrix, index)
        From :func:`adaptive_ies.studies.montecarlo.parse_coefficient`, e.g. ``("A", (1, 0))``.
    values : ndarray, shape (b, len(targets))
        The drawn values [the entries' units].
    theta_nl : array_like (m, p), optional
        Matched nonlinearity of every plant (zero if omitted).
    basis : Basis, optional
        ``phi`` (``sin`` of every state if omitted).
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or values.shape[1] != len(targets) or values.shape[0] < 1:
        raise ValidationError(f"perturbed_plants: expected values of shape (b >= 1, {len(targets)}), got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValidationError("perturbed_plants: the drawn values contain non-finite numbers")
    b = values.shape[0]
    mats = {name: np.repeat(getattr(nominal, name)[None], b, axis=0) for name in ("A", "B", "D", "E")}
    for (mat, idx), col in zip(targets, values.T):
        mats[mat][(slice(None), *idx)] = col
    n, m = nominal.n_states, nominal.n_inputs
    basis = basis or named_basis("sin", n)
    # one Plant checks the nonlinearity's shape and the basis exactly as the per-run path does
    probe = Plant(nominal, nominal, theta_nl=theta_nl, basis=basis)
    return PerturbedPlants(nominal, mats["A"], mats["B"], mats["D"], mats["E"], np.asarray(probe.theta_nl), basis)


@dataclass(frozen=True)
class Design:
    """One controller design run on every plant: ``settings=None`` is the LQR tracker alone."""

    name: str
    settings: MRACSettings | None = None


def designs_of(names: Sequence[str], preset: Any, basis: Basis) -> list[Design]:
    """The Monte Carlo's designs: ``lqr``, ``mrac`` and ``mrac_explicit_d`` with the preset's
    ``gamma``, ``q_lyap`` and ``sigma`` (:mod:`adaptive_ies.studies.montecarlo`)."""
    out = []
    for name in names:
        if name == "lqr":
            out.append(Design(name))
        else:
            out.append(Design(name, MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma,
                                                 explicit_d=(name == "mrac_explicit_d"), basis=basis)))
    return out


def _checked_inv(name: str, M: np.ndarray) -> np.ndarray:
    """:func:`~adaptive_ies.control.design.pinv_checked` on a stack of square matrices (b, k, k):
    the same test of rank and condition per matrix, then one batched inverse."""
    s = np.linalg.svd(M, compute_uv=False)
    smin, smax = s.min(axis=1), s.max(axis=1)
    with np.errstate(divide="ignore"):
        cond = np.where(smin == 0, np.inf, smax / smin)
    bad = np.flatnonzero((smin <= smax * 1e-14 * max(M.shape[1:])) | (cond > ILL_CONDITIONED))
    if bad.size:
        raise DesignError(f"{name} of draw {int(bad[0])} is singular or ill-conditioned (condition number "
                          f"{cond[bad[0]]:.3g}); the matching condition needs its inverse: check that every input "
                          "acts on the plant")
    return np.linalg.inv(M)


def paper_theta0(s: MRACSettings, plants: PerturbedPlants, proto: Controller) -> np.ndarray:
    """``Theta(0)`` of every plant, (b, m, q), by the rule of ``s.initial``: the paper's Table 2
    (``Lambda_0 = 0.8 Lambda``, 75 % of the ideal nonlinearity and D-error terms, which depend on
    the plant) or a rule that does not depend on the plant (``"nominal"``, given blocks: ``proto``'s).

    The operations are those of :func:`adaptive_ies.control.mrac.mrac_controller`, each applied to
    the stack at once, so each run's ``Theta(0)`` equals the per-run design's exactly.
    """
    b = plants.batch
    if s.initial != "paper":
        return np.repeat(proto.theta0[None], b, axis=0)
    nominal, ref = plants.nominal, proto.reference
    m, n, p = nominal.n_inputs, nominal.n_states, proto.basis.size
    if m != n:  # the per-run path takes pseudo-inverses there; the batched rule covers square B only
        raise ValidationError("perturbed batches: the paper's initial estimates are batched for square B (m = n)")
    Br_inv = np.linalg.inv(nominal.B)  # the nominal design succeeded, so B_r is invertible
    B_inv = _checked_inv("B (plant input matrix)", plants.B)
    del B_inv  # checked as mrac_controller checks it (for the ideal values), not used by Theta(0)
    Lam = Br_inv @ plants.B
    _checked_inv("Lambda = B_r^-1 B", Lam)
    lam0_inv = _checked_inv("Lambda_0", s.lambda0_factor * Lam)
    nominal_theta = np.hstack([Br_inv @ ref.B_m, np.zeros((m, p)), Br_inv @ (ref.A_m - nominal.A), np.zeros((m, 1)),
                               Br_inv @ (ref.E_m - nominal.E)])
    theta_r_nom, theta_x_nom = nominal_theta[:, :m], nominal_theta[:, m + p:m + p + n]
    theta_w_nom = nominal_theta[:, m + p + n + 1:]
    frac = s.initial_fraction
    same_basis = plants.basis.names == proto.basis.names
    theta_phi0 = -lam0_inv @ (frac * plants.theta_nl) if same_basis else np.zeros((b, m, p))
    # ``frac * Br_inv @ v`` is ``(frac Br_inv) @ v`` (left to right), as in the per-run rule;
    # (m, m) @ (b, m, 1) is each run's matrix times its vector
    theta_10 = -lam0_inv @ (frac * Br_inv @ (plants.D - ref.d_m)[:, :, None])
    k = theta_w_nom.shape[1]
    theta = np.concatenate([lam0_inv @ theta_r_nom, theta_phi0, np.broadcast_to(theta_x_nom, (b, m, n)), theta_10,
                            np.broadcast_to(theta_w_nom, (b, m, k))], axis=2)
    # unused blocks stay at zero (the mask before any fixed blocks, as the per-run rule has it)
    used = np.concatenate([np.ones(m), np.full(p, 1.0 if s.use_basis else 0.0), np.ones(n),
                           [1.0 if s.explicit_d else 0.0], np.ones(k)])
    theta[:, :, used == 0] = 0.0
    return theta


def prototypes(plants: PerturbedPlants, designs: Sequence[Design], tracker: LQRTracker
                ) -> list[tuple[Controller, np.ndarray]]:
    """Each design on the first plant (every design check runs there), and its ``Theta(0)`` per plant."""
    plant0 = plants.plant(0)
    out = []
    for d in designs:
        if d.settings is None:
            proto = lqr_controller(tracker, plants.basis)
            theta0 = np.repeat(proto.theta0[None], plants.batch, axis=0)
        else:
            s = d.settings
            # the MRAC design's options that are laws (concurrent learning) are designed on each plant
            options = [law for law in LAWS if law.option and getattr(s, law.option, None) is not None]
            if s.leak_to == "initial" or s.projection is not None or options:
                parts = ", ".join(["leak_to='initial'", "projection"] + [law.title for law in LAWS if law.option])
                raise ValidationError(f"perturbed batches: design {d.name!r} has a part that depends on each plant "
                                      f"({parts}); build its runs one by one")
            proto = mrac_controller(plant0, s, tracker=tracker, name=d.name)
            theta0 = paper_theta0(s, plants, proto)
        if any(law.design(proto) is not None for law in LAWS):
            raise ValidationError(f"perturbed batches: design {d.name!r} has an added law; build its runs one by one")
        out.append((proto, theta0))
    return out


def perturbed_loop(plants: PerturbedPlants, designs: Sequence[Design], tracker: LQRTracker, x_ref: Signal,
                   u_ref: Signal) -> Loop:
    """The :class:`~adaptive_ies.simulation.loop.Loop` of every plant under every design.

    Run ``i * len(designs) + c`` is plant ``i`` under design ``c`` (the order in which the per-run
    path appends them). The arrays equal :func:`~adaptive_ies.simulation.loop.build_loop`'s over one
    Plant and one controller per run. The plants have no exogenous inputs, the initial states are
    ``x_ref(t_0)``.
    """
    nominal, b, C = plants.nominal, plants.batch, len(designs)
    if nominal.n_exogenous:
        raise ValidationError("perturbed_loop: plants with exogenous inputs w are built one by one (build_loop)")
    if x_ref.t is None:
        raise ValidationError("perturbed_loop: give sampled references")
    n, m = nominal.n_states, nominal.n_inputs
    protos = prototypes(plants, designs, tracker)
    q = protos[0][0].theta0.shape[1]
    runs = b * C
    per_draw = lambda arr: np.repeat(arr, C, axis=0)  # noqa: E731  (b, ...) -> (b C, ...): draw-major
    per_design = lambda f: np.tile(np.stack([np.asarray(f(c), dtype=float) for c, _ in protos]),  # noqa: E731
                                   (b,) + (1,) * np.ndim(f(protos[0][0])))
    x_init = np.tile(x_ref.at(float(x_ref.t[0]), 0), (runs, 1))
    theta0 = np.stack([th for _, th in protos], axis=1).reshape(runs, m * q)
    mods = [c.mods for c, _ in protos]
    mod_flags = np.array([[False] * 5 if md is None else
                          [md.has_e_mod, md.has_dead_zone, md.has_projection, md.has_crm, md.augmented] for md in mods])
    packed = np.stack([none_packed(n, m, q) if md is None else md.packed() for md in mods])
    parts = [x_init, x_init, theta0]
    if mod_flags[:, 4].any():  # e_D and K_D start at zero
        parts.append(np.zeros((runs, aug_size(n, m))))
    Br = nominal.B
    w = Signal(0, x_ref.t, np.zeros((x_ref.t.size, 0)))
    has_nl = bool(np.any(plants.theta_nl != 0))
    return Loop(
        n=n, m=m, q=q,
        A=per_draw(plants.A), B=per_draw(plants.B), E=per_draw(plants.E), D=per_draw(plants.D),
        BrTheta=np.repeat((Br @ plants.theta_nl)[None], runs, axis=0), Br=np.repeat(Br[None], runs, axis=0),
        A_m=per_design(lambda c: c.reference.A_m), B_m=per_design(lambda c: c.reference.B_m),
        d_m=per_design(lambda c: c.reference.d_m), E_m=per_design(lambda c: c.reference.E_m),
        K_r=per_design(lambda c: c.reference.K_r), G=per_design(lambda c: c.G),
        sigma=per_design(lambda c: c.sigma), mask=per_design(lambda c: c.adapt_mask),
        plant_basis=plants.basis, basis=protos[0][0].basis, disturbance=None, x_ref=x_ref, u_ref=u_ref, w=w,
        z0=np.concatenate(parts, axis=1), has_nonlinearity=np.full(runs, has_nl),
        adaptive=np.tile(np.array([c.adaptive for c, _ in protos]), b), mods=np.tile(packed, (b, 1)),
        mod_flags=np.tile(mod_flags, (b, 1)), laws=np.zeros((runs, 0)), law_sizes={},
        law_flags=np.zeros((runs, len(LAWS)), dtype=bool),
    )
