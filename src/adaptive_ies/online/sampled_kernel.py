"""The compiled sampled-data loop: a batch of online controllers against their plants, in one call.

:func:`run_compiled` runs what :func:`adaptive_ies.online.sampled.simulate_sampled` runs sample by
sample in Python, for every run of a batch whose controllers are
:class:`~adaptive_ies.control.mrac.Controller` objects, in one numba-compiled loop over the runs
and their samples. Each sample of a run is, in order:

1. the controller's call on the measured state (the plant state plus the measurement noise, if
   any): :data:`adaptive_ies.online.kernel.step_packed` over the run's
   :class:`~adaptive_ies.online.controller.OnlineController` buffers (fault classification and
   ride-through, reference model, adaptive law, added laws, control law);
2. the supervisor after a good call in the ``ok`` mode
   (:func:`adaptive_ies.online.supervisor.supervise`);
3. the actuators: the first command clipped to the limits
   (:func:`~adaptive_ies.models.actuators.actuator_clip`), then lag, rate and magnitude limits over
   each sample period (:func:`~adaptive_ies.models.actuators.actuator_step`);
4. the metrics against the reference at the sample
   (:func:`adaptive_ies.simulation.equations.accumulate`, through the accumulator's own sample
   function :func:`~adaptive_ies.simulation.metrics.add_sample`) and, if kept, the sample;
5. the plant over the interval to the next sample with the input held
   (:func:`_advance_plant`: the exact step of a linear plant,
   :func:`adaptive_ies.simulation.kernel.zoh_coefficients`, computed once per plant and interval
   length and kept for the next run when its plant is the same, else the simulator's DOPRI5 over the
   plant's equations, :data:`adaptive_ies.simulation.kernel.dopri5_plant`), and the divergence check.

Every step is the same compiled function the per-step path calls, so the two agree to rounding
(``tests/test_sampled_kernel.py`` holds them to 1e-12). The controllers' buffers are stacked
into one float and one int array (rows padded to the longest) and written back into the
controllers afterwards, so every :class:`OnlineController` ends in the state the per-step path
leaves it in.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from .._lazy import load_numba, njit
from ..exceptions import ValidationError
from ..laws.registry import LAWS
from ..models.actuators import actuator_clip, actuator_step
from ..simulation.equations import HAS_D, HAS_NL
from ..simulation.deferred import driver_jit
from ..simulation.kernel import (ZOH_HEAD, _layers, _rebind, dopri5_plant, first_plant, start_step_control,
                                 zoh_coefficients, zoh_size, zoh_step)
from ..simulation.metrics import MetricAccumulator, add_sample
from .kernel import HAS_E, MODE, _unpacked_step, step_packed
from .supervisor import AT_M, AT_OUT, AT_Q, AT_TH, AT_XR, INSIDE, event, supervise, supervisor_slots

__all__ = ["run_compiled", "run_arrays", "plant_arrays"]

#: The actuator functions, compiled for the loop (their one definition is the kernel-style
#: source in :mod:`adaptive_ies.models.actuators`; the per-step path calls these too).
clip_jit = njit(cache=True)(actuator_clip)
step_jit = njit(cache=True)(actuator_step)


@njit(cache=True)
def _advance_plant(z, ks, ztmp, dt, P, I, F, W, Brd, rtol, atol, Z):
    """``z`` (the plant state) over ``dt`` with the input held in ``W``: the exact step of a linear
    plant (no nonlinearity, no ``d(t)``), its coefficients cached in ``Z`` for the last ``dt``
    (:func:`~adaptive_ies.simulation.kernel.zoh_coefficients`), else the simulator's DOPRI5 over
    the plant's equations, its step-size controller's state in ``Z`` too (no allocation per sample)."""
    if F[HAS_NL] == 0 and F[HAS_D] == 0:
        if Z[0] != dt:  # a new interval length (NaN: none yet)
            zoh_coefficients(P[0], P[1], P[2], P[3], dt, Z)
        zoh_step(z, ztmp, Z, W, I)
        return
    first_plant(z, ks, P, I, F, W, Brd)
    ctl = Z[1:ZOH_HEAD]
    start_step_control(ctl, z, ks[0], dt, rtol, atol)
    dopri5_plant(z, ks, ztmp, 0.0, dt, dt, ctl, *P, I, F, W, Brd, rtol, atol, 1e300, 1e12)


def _loop(t, xref, uref, w, noise, x0, B, J, at, io, sup_on, max_error, max_theta, theta_nom, adapted,
          PA, PB, PE, PD, PBrTh, PF, Am0, G0, mask0, none, pplan, PI, PW, PO, act_on, lo, hi, rate, tau,
          bound, rtol, atol, acc, accI, accW, keep, keep_u, X, U, UC, XR, TH, hist, hist_row, diverged, div_time,
          trip):
    """The batch's runs over the samples ``t`` (module docstring); returns the first run whose
    reference was refused by the controller's step (-1: none). ``keep`` records every trajectory,
    ``keep_u`` the applied input ``U`` alone (what a Monte Carlo's actuator metrics read).

    ``io[i] = (w, u_applied)``: where run ``i``'s controller reads the measured exogenous inputs
    and the applied input in its float buffer; ``at[i]``: :func:`supervisor_slots`. ``PO`` holds
    the plant's work-vector slots ``(u, w0, w slope)``. ``noise`` is (0 | 1 | b, N, n); ``trip[i]``
    receives the sample, code and ``info`` of the supervisor's trip (sample -1: none).
    """
    b, N, n = B.shape[0], t.shape[0], xref.shape[1]
    m, kw = uref.shape[1], w.shape[1]
    nb = noise.shape[0]
    x, xm, z = np.empty(n), np.empty(n), np.empty(n)
    # the sample's references and error in vectors of their own: a view of a row (xref[k]) would
    # cost an atomic reference count increment and decrement per sample
    xr_k, ur_k, e_k = np.empty(n), np.empty(m), np.empty(n)
    ucmd, uapp = np.empty(m), np.zeros(m)
    ks, ztmp, Brd = np.zeros((7, n)), np.zeros(n), np.zeros(n)
    Z = np.empty(zoh_size(n, m, kw))  # the plant's step cache, one run at a time
    info = np.zeros(3)
    for i in range(b):
        Bi, Ji, acc_i = B[i], J[i], acc[i]
        at_i, theta_nom_i, adapted_i = at[i], theta_nom[i], adapted[i]
        o_w, o_ua, o_out = io[i, 0], io[i, 1], at[i, AT_OUT]
        mq = at[i, AT_M] * at[i, AT_Q]
        for j in range(n):
            x[j] = x0[i, j]
        P = (PA[i], PB[i], PE[i], PD[i], PBrTh[i], Am0, G0, mask0, 0.0, none, pplan)
        Fi = PF[i]
        linear = Fi[HAS_NL] == 0 and Fi[HAS_D] == 0
        if i == 0 or not _same_plant(PA, PB, PE, PD, i):
            Z[0] = np.nan  # another plant: its step's coefficients are computed at its first interval
        tripped = False
        for k in range(N):
            tk = t[k]
            for j in range(n):
                xr_k[j] = xref[k, j]
            for a in range(m):
                ur_k[a] = uref[k, a]
            if not diverged[i]:
                for j in range(n):
                    xm[j] = x[j] + noise[i if nb > 1 else 0, k, j] if nb else x[j]
                for j in range(kw):
                    Bi[o_w + j] = w[k, j]
                # the controller is told what the actuators applied over the interval just ended
                if k > 0:
                    for a in range(m):
                        Bi[o_ua + a] = uapp[a]
                code = step_packed(Bi, Ji, tk, xm, True, xr_k, ur_k, tk, False, k > 0)
                if code != 0:
                    return i
                if sup_on and not tripped and Bi[HAS_E] != 0.0 and Bi[MODE] == 0.0:
                    why = supervise(Bi, Ji, at_i, max_error, max_theta, theta_nom_i, adapted_i, info)
                    if why != INSIDE:
                        tripped = True
                        trip[i, 0], trip[i, 1] = k, why
                        for c in range(3):
                            trip[i, 2 + c] = info[c]
                for a in range(m):
                    ucmd[a] = Bi[o_out + a]
            else:  # a frozen run: its last input stays
                for a in range(m):
                    ucmd[a] = uapp[a]
            if act_on:
                if k == 0:  # the actuator starts where the first command puts it, within its limits
                    clip_jit(ucmd, lo, hi, uapp)
                else:
                    step_jit(uapp, ucmd, lo, hi, rate, tau, t[k] - t[k - 1], uapp)
            else:
                for a in range(m):
                    uapp[a] = ucmd[a]
            for j in range(n):
                e_k[j] = x[j] - xr_k[j]
            add_sample(acc_i, k, tk, t[k - 1] if k > 0 else tk, e_k, uapp, accI, accW)
            if keep_u:
                for a in range(m):
                    U[i, k, a] = uapp[a]
            if keep:
                for j in range(n):
                    X[i, k, j] = x[j]
                    XR[i, k, j] = Bi[at[i, AT_XR] + j]
                for a in range(m):
                    UC[i, k, a] = ucmd[a]
                for c in range(mq):
                    TH[i, k, c] = Bi[at[i, AT_TH] + c]
                if hist_row[i] >= 0:
                    for c in range(hist.shape[2]):
                        hist[hist_row[i], k, c] = Bi[c]
            if k + 1 < N and not diverged[i]:
                dt = t[k + 1] - tk
                for a in range(m):
                    PW[PO[0] + a] = uapp[a]
                for j in range(kw):
                    PW[PO[1] + j] = w[k, j]
                    PW[PO[2] + j] = (w[k + 1, j] - w[k, j]) / dt
                for j in range(n):
                    z[j] = x[j]
                if linear:  # the exact step, as _advance_plant takes it
                    if Z[0] != dt:
                        zoh_coefficients(PA[i], PB[i], PE[i], PD[i], dt, Z)
                    zoh_step(z, ztmp, Z, PW, PI)
                else:
                    _advance_plant(z, ks, ztmp, dt, P, PI, Fi, PW, Brd, rtol, atol, Z)
                bad = False
                for j in range(n):
                    if not (np.isfinite(z[j]) and abs(z[j]) <= bound):
                        bad = True
                if bad:
                    diverged[i] = True
                    div_time[i] = t[k + 1]
                else:
                    for j in range(n):
                        x[j] = z[j]
    return -1


@njit(cache=True)
def _same_row(M, i):
    """Whether ``M[i]`` equals ``M[i - 1]`` entry by entry."""
    a, c = M[i].ravel(), M[i - 1].ravel()
    for j in range(a.shape[0]):
        if a[j] != c[j]:
            return False
    return True


@njit(cache=True)
def _same_plant(A, B, E, D, i):
    """Whether run ``i``'s plant matrices equal run ``i - 1``'s (a Monte Carlo's controllers of one
    draw run one after the other): its exact step's coefficients are then the last run's."""
    return _same_row(A, i) and _same_row(B, i) and _same_row(E, i) and _same_row(D, i)


# The loop compiled as the online step is (adaptive_ies.online.kernel): what it calls at every sample
# (the step, the supervisor, the actuators, the metrics, the exact plant step) as IR-only layers without
# numba's reference counts, so that their array arguments cost no atomic increment and decrement per
# call; the driver keeps what allocates (the step's coefficients, the DOPRI5 of a nonlinear plant).
_loop = _rebind(_loop, step_packed=_layers(_unpacked_step, {}, "online", {})[0],
                **{name: _layers(fn, {}, "online", {})[0] for name, fn in
                   (("supervise", supervise), ("clip_jit", actuator_clip), ("step_jit", actuator_step),
                    ("add_sample", add_sample), ("zoh_step", zoh_step))})
_loop.__name__ = _loop.__qualname__ = "_loop"
_loop = driver_jit(cache=True, nogil=True)(_loop)


def _stack(rows: list[np.ndarray], dtype: Any) -> np.ndarray:
    """The 1-D ``rows`` as one C-contiguous 2-D array, each padded with zeros to the longest."""
    out = np.zeros((len(rows), max(r.size for r in rows)), dtype=dtype)
    for i, r in enumerate(rows):
        out[i, :r.size] = r
    return out


def _at(view: np.ndarray, base: np.ndarray) -> int:
    return (view.__array_interface__["data"][0] - base.__array_interface__["data"][0]) // view.itemsize


def compilable(ctls: list[Any], stepper: Any) -> bool:
    """Whether :func:`run_compiled` runs this batch: every run an online controller whose basis the
    kernel evaluates, and plants whose equations are compiled (no Python basis, no ``d(t)``)."""
    from .controller import OnlineController

    return not stepper._python and all(isinstance(c, OnlineController) and c._basis is None and c.k == stepper.k
                                       for c in ctls)


def run_compiled(ctls: list[Any], stepper: Any, t: np.ndarray, xref: np.ndarray, uref: np.ndarray, w: Any,
                 x: np.ndarray, noise: np.ndarray | None, act: Any, acc: MetricAccumulator, keep: bool,
                 bound: float) -> dict[str, Any]:
    """Run the batch in the compiled loop (module docstring).

    Parameters
    ----------
    ctls : list of OnlineController
        One per run (:func:`compilable`); left in their final state.
    stepper : PlantStepper
        The runs' plants.
    t, xref, uref : ndarray
        Sample times [s] (N,), references (N, n), (N, m).
    w : ndarray (N, k) or None
        Measured exogenous inputs at the samples.
    x : ndarray (b, n)
        Initial plant states.
    noise : ndarray (N, n) or (b, N, n), optional
        Measurement noise [state units], added to the state each controller sees.
    act : Actuators or None
    acc : MetricAccumulator
        Receives the metrics of every sample.
    keep : bool
        Return the trajectories.
    bound : float
        Divergence bound on ``|x|``.

    Returns
    -------
    dict
        ``diverged``, ``div_time`` (b,), the supervisor's events per run, and with ``keep`` the
        trajectories ``X``, ``U``, ``U_cmd``, ``XR``, ``TH`` (list of (N, m, q)) and the added laws'
        states per run (``laws``), as the per-step path records them.
    """
    mq = max(c.m * c.q for c in ctls)
    packed = {"B": _stack([c._B for c in ctls], np.float64), "J": _stack([c._J for c in ctls], np.int64),
              "at": np.stack([supervisor_slots(c) for c in ctls]),
              "io": np.array([[_at(c._w, c._B), _at(c._ua, c._B)] for c in ctls], dtype=np.int64),
              "theta_nom": _stack([c._theta_nominal for c in ctls], np.float64),
              "adapted": _stack([c._adapted for c in ctls], np.bool_),
              "laws": np.array([bool(c._law_blocks) for c in ctls], dtype=bool)}
    out = run_arrays(packed, plant_arrays(stepper), t, xref, uref, w, x, noise, act, acc, keep, bound,
                     ctls[0]._sup, mq, threads=1)
    B, J, trip = packed["B"], packed["J"], out.pop("trip")
    N = t.size
    for i, c in enumerate(ctls):  # the controllers' final state, as the per-step path leaves them
        c._B[:] = B[i, :c._B.size]
        c._J[:] = J[i, :c._J.size]
        if trip[i, 0] >= 0:
            c.supervisor.tripped = True
            c.supervisor.events.append(event(float(t[int(trip[i, 0])]), int(trip[i, 1]), trip[i, 2:]))
    if keep:
        TH, hist, hist_row = out.pop("TH"), out.pop("hist"), out.pop("hist_row")
        out["TH"] = [TH[i, :, :c.m * c.q].reshape(N, c.m, c.q) for i, c in enumerate(ctls)]
        records: list[dict[str, list[Any]]] = [{} for _ in ctls]
        for i, c in enumerate(ctls):
            if hist_row[i] >= 0:  # the added laws' states per sample, read as the controller reads them
                final = c._B.copy()
                for k in range(N):
                    c._B[:] = hist[hist_row[i], k, :c._B.size]
                    _record_laws(c, records[i])
                c._B[:] = final
        out["laws"] = records
    return out


def plant_arrays(stepper: Any) -> dict[str, Any]:
    """The plants of a :class:`~adaptive_ies.online.sampled.PlantStepper` as :func:`run_arrays` takes them."""
    P = stepper._P
    A, B, E, D, BrTh = (np.ascontiguousarray(np.stack([p[j] for p in P]), dtype=float) for j in range(5))
    return {"A": A, "B": B, "E": E, "D": D, "BrTh": BrTh, "F": np.ascontiguousarray(np.stack(stepper._F), dtype=np.int64),
            "spare": P[0][5:11], "I": stepper._I, "W": stepper._W, "rtol": stepper.rtol, "atol": stepper.atol,
            "k": stepper.k}


def run_arrays(ctl: dict[str, np.ndarray], plant: dict[str, Any], t: np.ndarray, xref: np.ndarray, uref: np.ndarray,
               w: Any, x: np.ndarray, noise: np.ndarray | None, act: Any, acc: MetricAccumulator, keep: bool | str,
               bound: float, sup: Any = None, mq: int | None = None, threads: int | None = None) -> dict[str, Any]:
    """The compiled loop over packed controllers and plant arrays (:func:`run_compiled` packs them
    from objects, :func:`adaptive_ies.online.perturbed.perturbed_online` builds them directly).

    Parameters
    ----------
    ctl : dict
        ``B``, ``J`` (b, ...) the controllers' float and int buffers (updated in place to their final
        state), ``at`` (b, AT_INPUTS + input laws) :func:`supervisor_slots`, ``io`` (b, 2), ``theta_nom`` and
        ``adapted`` (b, m q) the supervisor's nominal gains and adapted entries, ``laws`` (b,) bool
        optional: runs with an added law's states.
    plant : dict
        :func:`plant_arrays`.
    keep : bool or "u"
        Record every trajectory (True), only the applied inputs ``U`` (``"u"``), or nothing.
    sup : tuple, optional
        The resolved supervisor (``SupervisorSettings.resolved``), None without.
    mq : int, optional
        Columns of the recorded ``Theta`` (default: ``theta_nom``'s).
    threads : int, optional
        Split the runs into this many contiguous blocks, one per thread (the loop releases the
        GIL); default numba's thread count. Each run's arithmetic is the same whatever the split
        (each block has its own work vectors). Runs with an added law's states run in one block.

    Returns
    -------
    dict
        ``diverged``, ``div_time`` (b,), ``trip`` (b, 5); with ``keep`` also ``X``, ``XR``, ``U``,
        ``U_cmd``, ``TH`` (b, N, mq), ``hist``, ``hist_row``; with ``keep="u"`` ``U``.
    """
    B, J, at, io = ctl["B"], ctl["J"], ctl["at"], ctl["io"]
    theta_nom, adapted = ctl["theta_nom"], ctl["adapted"]
    b, N, n, m = B.shape[0], t.size, xref.shape[1], uref.shape[1]
    keep_u, keep = bool(keep), keep is True
    sup_on = sup is not None
    max_error, max_theta = sup if sup_on else (np.full(n, np.inf), np.inf)
    Am0, G0, mask0, _, none, pplan = plant["spare"]
    from ..simulation.equations import O_U, O_W0, O_WS

    PI = plant["I"]
    PO = np.array([PI[O_U], PI[O_W0], PI[O_WS]], dtype=np.int64)
    kw = plant["k"]
    wv = np.zeros((N, 0)) if not kw else np.ascontiguousarray(w, dtype=float)
    nz = np.zeros((0, N, n)) if noise is None else np.ascontiguousarray(noise.reshape(-1, N, n), dtype=float)
    act_on = act is not None
    lo, hi, rate, tau = act.kernel_arrays() if act_on else (np.zeros(m),) * 4
    accA, accI, accW = acc.buffers(m)
    laws = ctl.get("laws", np.zeros(b, dtype=bool))  # an added law with states: its record is kept per sample
    hist_row = np.cumsum(laws) - 1
    hist_row[~np.asarray(laws)] = -1
    mq = theta_nom.shape[1] if mq is None else mq
    shape = (b, N) if keep else (0, 0)
    X, XR, UC = np.empty(shape + (n,)), np.empty(shape + (n,)), np.empty(shape + (m,))
    U = np.empty(((b, N) if keep_u else (0, 0)) + (m,))
    TH = np.empty(shape + (mq,))
    hist = np.empty((int(np.sum(laws)) if keep else 0, N, B.shape[1]))
    diverged, div_time = np.zeros(b, dtype=bool), np.full(b, np.nan)
    trip = np.full((b, 5), -1.0)
    x = np.ascontiguousarray(x, dtype=float)
    max_error = np.ascontiguousarray(max_error, dtype=float)
    per_run = nz.shape[0] > 1
    T = max(1, min(int(load_numba().get_num_threads() if threads is None else threads), b))
    if np.any(laws):
        T = 1
    edges = np.linspace(0, b, T + 1).astype(int)

    def block(j: int) -> int:
        r = slice(int(edges[j]), int(edges[j + 1]))
        # a block's own work vectors: the plant's and the accumulator's scratch
        PW, aW = (plant["W"], accW) if T == 1 else (plant["W"].copy(), accW.copy())
        kept = (lambda a: a[r]) if keep else (lambda a: a)  # noqa: E731
        bad = _loop(t, xref, uref, wv, nz[r] if per_run else nz, x[r], B[r], J[r], at[r], io[r], sup_on, max_error,
                    float(max_theta), theta_nom[r], adapted[r], plant["A"][r], plant["B"][r], plant["E"][r],
                    plant["D"][r], plant["BrTh"][r], plant["F"][r], Am0, G0, mask0, none, pplan, PI, PW, PO, act_on,
                    lo, hi, rate, tau, float(bound), plant["rtol"], plant["atol"], accA[r], accI, aW, keep, keep_u,
                    kept(X), U[r] if keep_u else U, kept(UC), kept(XR), kept(TH), hist, hist_row[r], diverged[r],
                    div_time[r], trip[r])
        return -1 if bad < 0 else int(edges[j]) + bad

    if T == 1:
        results = [block(0)]
    else:
        with ThreadPoolExecutor(T) as pool:
            results = list(pool.map(block, range(T)))
    if any(bad >= 0 for bad in results):
        raise ValidationError("x_ref / u_ref: contain a non-finite value; give finite numbers")
    acc.mark(t)
    out: dict[str, Any] = {"diverged": diverged, "div_time": div_time, "trip": trip}
    if keep:
        out.update(X=X, XR=XR, U=U, U_cmd=UC if act_on else None, TH=TH, hist=hist, hist_row=hist_row)
    elif keep_u:
        out["U"] = U
    return out


def _record_laws(ctl: Any, into: dict[str, list[Any]]) -> None:
    """Append the added laws' states of ``ctl`` after its call, under the continuous loop's names
    (:func:`adaptive_ies.simulation.simulate.law_outputs`): each registered law's
    :meth:`~adaptive_ies.online.controller.OnlineController.law_states` under its ``output_prefix``
    (the history stack's ``stack_rank``, ..., the L1 states' ``l1_xhat``, ...)."""
    law_states = getattr(ctl, "law_states", None)
    if law_states is None:
        return
    for law in LAWS:
        states = law_states(law.name)
        if states is not None:
            for key, value in states.items():
                into.setdefault(law.output_prefix + key, []).append(value)
