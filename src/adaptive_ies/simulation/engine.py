"""Run a :class:`~adaptive_ies.simulation.loop.Loop` on its sample grid, with one of three drivers.

:func:`run_loop` returns the streamed metrics of every run as arrays (:class:`BatchOutput`), with
the sampled trajectories only when asked (memory is then O(batch x samples), otherwise O(batch)).
Every driver evaluates the same compiled equations (:mod:`adaptive_ies.simulation.equations`):

* ``"numba"``: the compiled DOPRI5 driver (:mod:`adaptive_ies.simulation.kernel`) specialised for
  the problem size, runs spread over threads. It needs the loop's bases to be compiled features
  (``sin``, ``cos``, ``x_i``, ``1``), sampled references and no disturbance function;
* ``"python"``: the same driver's source run by CPython, which evaluates expression bases,
  references given as functions of time and a disturbance ``d(t)`` before each right-hand side;
* ``"auto"``: numba where it applies, python otherwise.

``SolverOptions(method="LSODA" | "Radau" | "BDF")`` integrates each run with scipy over the same
right-hand side instead. ``"numpy"`` is accepted as the former name of ``"python"``.
"""

from __future__ import annotations

import time as _time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._lazy import load_numba
from ..exceptions import ValidationError
from ..models.basis import Basis
from . import kernel as kn
from ..laws.registry import LAWS
from .equations import ACC_SIZE, EX_W, EXTERNAL, LAW_FLAG, LAW_NAMES, O_LO, W_SIZE, acc_layout, flags, layout, run_constants
from .integrate import SolverOptions, divergence_cause, state_scale
from .loop import Loop, basis_plan
from .metrics import Metrics

__all__ = ["ENGINES", "BatchOutput", "run_loop", "numba_available", "unsupported_reason", "resolve_engine"]

ENGINES = ("auto", "numba", "python")


@dataclass(frozen=True, eq=False)
class BatchOutput:
    """Streamed metrics of a batch, as arrays (run index first).

    Attributes
    ----------
    mae, itae : ndarray, shape (b, n)
        Mean absolute error [state units] and ITAE [state units s^2] per state.
    ce_l1, ce_l2 : ndarray, shape (b,)
        Control effort, trapezoid of ``||u||_1`` / ``||u||_2`` [input units s].
    u_min, u_max : ndarray, shape (b, m)
        Smallest and largest input at the samples (for actuator-bound checks).
    diverged : ndarray of bool, shape (b,)
    divergence_time : ndarray, shape (b,)
        [s], NaN for runs that did not diverge.
    causes : list of str
    cpu_s : float
        Process CPU seconds of the integration.
    engine : str
        ``"numba"``, ``"python"`` or the scipy method's name.
    trajectories : dict of ndarray, optional
        ``x``, ``x_r``, ``target`` (b, N, n), ``u`` (b, N, m), ``theta`` (b, N, m, q), and with
        actuator limits ``u_cmd`` (b, N, m), the command before them; with the added laws
        ``laws`` (b, N, w): the history stack's rank, minimum singular value and size, then the
        L1 states (:func:`~adaptive_ies.simulation.laws.law_sample`).
    steps, rejected : ndarray of int, shape (b,), optional
        DOPRI5 steps (accepted and rejected) and rejected steps of each run.
    """

    mae: np.ndarray
    itae: np.ndarray
    ce_l1: np.ndarray
    ce_l2: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    diverged: np.ndarray
    divergence_time: np.ndarray
    causes: list[str]
    cpu_s: float
    engine: str
    trajectories: dict[str, np.ndarray] | None = None
    steps: np.ndarray | None = None
    rejected: np.ndarray | None = None

    def metrics(self, duration_s: float) -> list[Metrics]:
        """One :class:`~adaptive_ies.simulation.metrics.Metrics` per run (CPU time shared equally)."""
        b = self.ce_l1.size
        return [Metrics(self.mae[i].copy(), self.itae[i].copy(), float(self.ce_l1[i]), float(self.ce_l2[i]),
                        self.cpu_s / max(b, 1), duration_s) for i in range(b)]


def numba_available() -> bool:
    """True: numba is a dependency of the package (kept for code that asked)."""
    return True


def basis_code(basis: Basis) -> int | None:
    """Whether the compiled equations evaluate every feature of ``basis`` (1) or not (None)."""
    return None if np.any(basis_plan(basis)[:, 0] == EXTERNAL) else 1


def unsupported_reason(loop: Loop, solver: SolverOptions = SolverOptions()) -> str | None:
    """Why the compiled driver cannot run ``loop`` (None when it can)."""
    if solver.method != "dopri5":
        return f"method {solver.method!r} (the compiled driver implements dopri5)"
    if loop.disturbance is not None:
        return "a disturbance function d(t)"
    if any(s.function is not None for s in (loop.x_ref, loop.u_ref, loop.w)):
        return "references given as functions of time"
    for what, basis in (("controller", loop.basis), ("plant", loop.plant_basis)):
        if basis_code(basis) is None:
            return f"the {what} basis {basis.describe()} (compiled features: sin(xi), cos(xi), xi, 1)"
    if loop.x_ref.t.size < 2:
        return "a grid of fewer than 2 samples"
    return None


def _check_added_laws(loop: Loop, solver: SolverOptions) -> None:
    """Refuse scipy's solvers for the added laws: they act at the samples, which one ``solve_ivp``
    over the whole span does not stop at."""
    lf = loop.law_flags
    sampling = [j for j, law in enumerate(LAWS) if law.samples]
    if lf is not None and lf[:, sampling].any() and solver.method != "dopri5":
        titles = [LAWS[j].title for j in sampling if lf[:, j].any()]
        raise ValidationError(f"method {solver.method!r}: {' and '.join(titles)} {'act' if len(titles) > 1 else 'acts'} "
                              "at the samples, which only the "
                              "package's DOPRI5 driver stops at; use method='dopri5'")


def resolve_engine(engine: str, loop: Loop, solver: SolverOptions) -> str:
    """Turn ``"auto"`` into ``"numba"`` or ``"python"``; check an explicit choice."""
    if engine == "numpy":
        engine = "python"
    if engine not in ENGINES:
        raise ValidationError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    reason = unsupported_reason(loop, solver)
    if engine == "numba" and reason:
        raise ValidationError(f"engine 'numba' does not support {reason}; use engine='python'")
    if engine == "auto":
        return "python" if reason else "numba"
    return engine


def run_loop(loop: Loop, t: np.ndarray, *, target_is_ref: bool = True, keep_trajectories: bool = False,
             solver: SolverOptions = SolverOptions(), engine: str = "auto", limits: Any = None) -> BatchOutput:
    """Integrate ``loop`` over the grid ``t`` and stream its metrics.

    Parameters
    ----------
    loop : Loop
        From :func:`~adaptive_ies.simulation.loop.build_loop` (its references sampled on ``t``).
    t : ndarray, shape (N,)
        Sample times [s].
    target_is_ref : bool
        Metrics against ``x_ref`` (True) or against the reference model state ``x_r``.
    keep_trajectories : bool
        Also return the sampled trajectories.
    solver : SolverOptions
        Method and tolerances.
    engine : {"auto", "numba", "python"}
        See the module docstring.
    limits : tuple of two or four arrays (m,), optional
        Actuators ``(lower, upper[, rate, tau])``: the applied input is ``clip(Theta xi, lower, upper)``
        in the plant, the metrics and the stored ``u``, or for inputs with a lag ``tau > 0`` the
        actuator's state, ``du/dt = clamp((u_cmd - u) / tau, -rate, rate)`` within the limits.
    """
    which = resolve_engine(engine, loop, solver)
    _check_added_laws(loop, solver)
    return _Run(loop, t, target_is_ref, keep_trajectories, solver, limits).go(which)


class _Run:
    """The arrays one call of :func:`run_loop` fills, and the three ways to fill them."""

    def __init__(self, loop: Loop, t: np.ndarray, target_is_ref: bool, keep: bool, solver: SolverOptions,
                 limits: Any = None):
        self.loop, self.t, self.target_is_ref, self.keep, self.solver = loop, np.ascontiguousarray(t, float), \
            bool(target_is_ref), bool(keep), solver
        b, n, m, q, N = loop.batch, loop.n, loop.m, loop.q, self.t.size
        self.span = float(self.t[-1] - self.t[0])
        self.bound = np.full(b, solver.divergence_bound * state_scale(loop))
        self.max_steps = float(int(solver.max_steps_per_second * max(self.span, 1.0)) + 10 * N)
        self.acc = np.zeros((b, ACC_SIZE(n, m)))
        self.status = np.zeros((b, 4))
        shape = (b, N) if keep else (1, 1)
        self.I = layout(n, m, loop.basis.size, loop.BrTheta.shape[2], loop.E.shape[2], aug=loop.augmented,
                        laws=loop.law_sizes)
        self.outs = (np.zeros(shape + (n,)), np.zeros(shape + (n,)), np.zeros(shape + (n,)), np.zeros(shape + (m,)),
                     np.zeros(shape + (m * q,)), np.zeros(shape + (m,)), np.zeros(shape + (int(self.I[EX_W]),)))
        self.plan, self.pplan = loop.plan, loop.plant_plan
        has_d = loop.disturbance is not None
        self.clip = limits is not None
        if limits is None:
            limits = (np.full(m, -np.inf), np.full(m, np.inf))
        lo, hi = (np.broadcast_to(np.asarray(v, dtype=float), (m,)) for v in limits[:2])
        rate, tau = ((np.broadcast_to(np.asarray(v, dtype=float), (m,)) for v in limits[2:]) if len(limits) > 2
                     else (np.full(m, np.inf), np.zeros(m)))
        self.lag = bool(np.any(tau > 0))
        # the run constants of the work vector: actuators, then the law's modifications
        laws = np.zeros((b, 0)) if loop.laws is None else loop.laws  # the added laws' run constants
        # every run's row at once: the actuators' part is shared, the modifications and laws are per run
        shared = run_constants(lo, hi, rate, tau, np.zeros(0))
        self.lim = np.concatenate([np.broadcast_to(shared, (b, shared.size)), np.asarray(loop.mods, dtype=float),
                                   laws], axis=1)
        self.z0 = np.hstack([loop.z0, np.zeros((b, m))]) if self.lag else loop.z0  # lagged actuators' states
        mf = loop.mod_flags
        lf = np.zeros((b, len(LAW_NAMES)), bool) if loop.law_flags is None else loop.law_flags
        # one flags() call per distinct kind of run (a batch has few), then a row per run
        kinds = np.column_stack([np.asarray(loop.has_nonlinearity, bool), np.asarray(loop.adaptive, bool),
                                 mf[:, :4], lf]).astype(bool)
        distinct, which = np.unique(kinds, axis=0, return_inverse=True)
        rows = np.stack([flags(has_nl=bool(k[0]), adaptive=bool(k[1]), same_basis=loop.same_basis, has_d=has_d,
                               clip=self.clip, emod=bool(k[2]), deadzone=bool(k[3]), proj=bool(k[4]), crm=bool(k[5]),
                               aug=loop.augmented, lag=self.lag,
                               **{name: bool(k[6 + j]) for j, name in enumerate(LAW_NAMES)}) for k in distinct])
        self.F = np.ascontiguousarray(rows[np.ravel(which)])

    def signals(self) -> tuple[np.ndarray, ...]:
        """``(t, x_ref, slopes, u_ref, slopes, w, slopes)`` on the grid (functions give zeros: hooks evaluate them)."""
        t, dt = self.t, np.diff(self.t)[:, None]
        out = [t]
        for s in (self.loop.x_ref, self.loop.u_ref, self.loop.w):
            v = np.zeros((t.size, s.size)) if s.values is None else np.ascontiguousarray(s.values, float)
            out += [v, np.diff(v, axis=0) / dt]
        return tuple(out)

    def constants(self, i: int) -> tuple:
        """The constant tuple ``P`` of run ``i`` (see :func:`~adaptive_ies.simulation.kernel.dopri5_interval`)."""
        lp = self.loop
        return (lp.A[i], lp.B[i], lp.E[i], lp.D[i], lp.BrTheta[i], lp.A_m[i], lp.G[i], lp.mask[i], float(lp.sigma[i]),
                self.plan, self.pplan)

    def hooks(self, i: int) -> kn.Hooks:
        lp = self.loop
        return kn.Hooks(lp.x_ref, lp.u_ref, lp.w, lp.K_r[i], lp.B_m[i], lp.d_m[i], lp.E_m[i], lp.basis, lp.plant_basis,
                        self.plan, self.pplan, lp.disturbance, lp.Br[i], self.t, self.I)

    def outs_of(self, i: int) -> tuple[np.ndarray, ...]:
        slot = i if self.keep else 0
        return tuple(o[slot] for o in self.outs)

    def go(self, which: str) -> BatchOutput:
        cpu0 = _time.process_time()
        if which == "numba":
            self._numba()
        elif self.solver.method == "dopri5":
            for i in range(self.loop.batch):
                self._python(i)
        else:
            for i in range(self.loop.batch):
                self._scipy(i)
            which = self.solver.method
        return self._output(which, _time.process_time() - cpu0)

    def _numba(self) -> None:
        lp = self.loop
        f = np.ascontiguousarray
        mods = dict(zip(("emod", "deadzone", "proj", "crm", "aug"), lp.mod_flags.any(axis=0)))
        key = kn.driver_key(same_basis=lp.same_basis, has_nl=np.any(lp.has_nonlinearity),
                            leaky=np.any(np.asarray(lp.sigma) != 0), clip=self.clip, lag=self.lag, **mods,
                            **{name: self.F[:, LAW_FLAG[name]].any() for name in LAW_NAMES})
        plans = (tuple(int(v) for v in self.plan.ravel()), tuple(int(v) for v in self.pplan.ravel()))
        run_one = kn.compiled_driver(tuple(int(v) for v in self.I) + key, plans)
        # the compiled driver adapts every run: a fixed controller's G and sigma are zero there
        fixed = ~np.asarray(lp.adaptive, dtype=bool)
        G = f(np.where(fixed[:, None, None], 0.0, lp.G))
        sigma = np.where(fixed, 0.0, np.asarray(lp.sigma, dtype=float))
        sig = self.signals()
        A, B, E, D, BrTh, Am = f(lp.A), f(lp.B), f(lp.E), f(lp.D), f(lp.BrTheta), f(lp.A_m)
        mask, Kr, Bm, dm, Em, z0 = f(lp.mask), f(lp.K_r), f(lp.B_m), f(lp.d_m), f(lp.E_m), f(self.z0)
        rtol, atol = float(self.solver.rtol), float(self.solver.atol)

        def one(i: int) -> None:
            P = (A[i], B[i], E[i], D[i], BrTh[i], Am[i], G[i], mask[i], float(sigma[i]), self.plan, self.pplan)
            run_one(sig, P, Kr[i], Bm[i], dm[i], Em[i], z0[i], self.I, self.F[i], float(self.bound[i]), rtol, atol,
                    self.max_steps, self.span, self.target_is_ref, self.acc[i], self.status[i], self.keep,
                    self.outs_of(i), np.zeros(lp.n), self.lim[i])

        threads = min(load_numba().get_num_threads(), lp.batch)
        if threads > 1:  # the compiled driver releases the GIL: runs go on in parallel threads
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(one, range(lp.batch)))
        else:
            for i in range(lp.batch):
                one(i)

    def _python(self, i: int) -> None:
        lp = self.loop
        hooks = self.hooks(i)
        drv = kn.Interpreted(hooks)
        drv.run(self.signals(), self.constants(i), lp.K_r[i], lp.B_m[i], lp.d_m[i], lp.E_m[i], self.z0[i].copy(),
                self.I, self.F[i], float(self.bound[i]), float(self.solver.rtol), float(self.solver.atol), self.max_steps,
                self.span, self.target_is_ref, self.acc[i], self.status[i], self.keep, self.outs_of(i),
                np.zeros(lp.n), self.lim[i])

    def _scipy(self, i: int) -> None:
        """Run ``i`` with scipy's ``solve_ivp`` over the same right-hand side, then its samples."""
        lp, t, opt = self.loop, self.t, self.solver
        hooks = self.hooks(i)
        drv = kn.Interpreted(hooks)
        P, sig, I, F = self.constants(i), self.signals(), self.I, self.F[i]
        W = np.zeros(int(I[W_SIZE]))
        W[int(I[O_LO]):] = self.lim[i]
        size, nt = self.z0.shape[1], t.size
        Brd, out = np.zeros(lp.n), np.empty((1, size))
        bound = float(self.bound[i])

        def fun(tt: float, y: np.ndarray) -> np.ndarray:
            k = min(max(int(np.searchsorted(t, tt, side="right")) - 1, 0), nt - 2)
            hooks.k, hooks.tk = k, float(t[k])
            drv.rhs(kn.LOOP, y, tt - hooks.tk, P, I, F, W, Brd, out, 0)
            return out[0].copy()

        def blowup(tt: float, y: np.ndarray) -> float:
            return bound - float(np.max(np.abs(y))) if np.all(np.isfinite(y)) else -1.0

        blowup.terminal = True  # type: ignore[attr-defined]
        from scipy.integrate import solve_ivp  # imported when used: scipy.integrate slows the package's import

        with np.errstate(all="ignore"):
            sol = solve_ivp(fun, (float(t[0]), float(t[-1])), self.z0[i], method=opt.method, t_eval=t, rtol=opt.rtol,
                            atol=opt.atol, events=blowup)
        got = sol.y.shape[1] if sol.y.size else 0
        Z = np.empty((nt, size))
        Z[:got] = sol.y.T
        if got < nt or sol.status != 0:
            self.status[i, 0], self.status[i, 3] = -1, float(sol.t[-1]) if sol.t.size else float(t[0])
            self._scipy_message = f"{opt.method} stopped ({sol.message})"
            Z[got:] = Z[got - 1] if got else self.z0[i]
        outs = self.outs_of(i)
        for k in range(nt):
            z = np.ascontiguousarray(Z[k])
            drv.sample(k, z, sig, lp.K_r[i], lp.B_m[i], lp.d_m[i], lp.E_m[i], I, W, self.target_is_ref)
            kn.record(k, z, t, self.plan, I, F, W, self.acc[i], self.keep, *outs[:6])

    def _output(self, which: str, cpu: float) -> BatchOutput:
        lp, N, b = self.loop, self.t.size, self.loop.batch
        lay = acc_layout(lp.n, lp.m)
        acc = self.acc
        why = {
            kn.BOUND: f"state left the bound {self.bound[0] if b else 0:.3g} or became non-finite",
            kn.TINY_STEP: "the step size fell below 1e-12 s (the loop is stiff or diverging; try method='LSODA')",
            kn.TOO_MANY_STEPS: f"more than {self.solver.max_steps_per_second:g} steps per simulated second "
                               "(the loop is stiff or diverging; try method='LSODA')",
            -1: getattr(self, "_scipy_message", ""),
        }
        code = self.status[:, 0].astype(int)
        diverged = code != kn.OK
        m = lp.m
        at_limit = (np.any(acc[:, lay["u_min"]] <= self.lim[:, :m], axis=1)
                    | np.any(acc[:, lay["u_max"]] >= self.lim[:, m:2 * m], axis=1)) if self.clip else np.zeros(b, bool)
        causes = [divergence_cause(lp, why[int(c)], bool(at_limit[i])) if c != kn.OK else ""
                  for i, c in enumerate(code)]
        traj = None
        if self.keep:
            ox, oxr, otg, ou, oth, ouc, oex = self.outs
            traj = {"x": ox, "x_r": oxr, "target": otg, "u": ou, "theta": oth.reshape(b, N, lp.m, lp.q)}
            if self.clip or self.lag:
                traj["u_cmd"] = ouc
            if oex.shape[2]:
                traj["laws"] = oex
        ce = acc[:, lay["ce"]]
        return BatchOutput(acc[:, lay["abs_sum"]] / N, acc[:, lay["itae"]].copy(), ce[:, 0].copy(), ce[:, 1].copy(),
                           acc[:, lay["u_min"]].copy(), acc[:, lay["u_max"]].copy(), diverged,
                           np.where(diverged, self.status[:, 3], np.nan), causes, cpu, which, traj,
                           steps=self.status[:, 1].astype(np.int64), rejected=self.status[:, 2].astype(np.int64))
