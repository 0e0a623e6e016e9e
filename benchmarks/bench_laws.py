"""Cost of the L1 and concurrent-learning laws at GHX sizes, compiled by numba (ns per call).

What is timed is the one definition every path runs: the laws' leaves at their slots
(:mod:`adaptive_ies.laws.l1`: ``l1_rhs_at``, ``l1_input_at``, ``l1_sample_at``;
:mod:`adaptive_ies.laws.concurrent`: ``concurrent_rhs_at``, ``nominal_integral_rhs_at``,
``cl_sample_at``, ``cl_flow_at``) and the history stack's kernels (:mod:`adaptive_ies.control.concurrent`). Each is
called N times from inside a numba-compiled loop (so Python call overhead is not counted); the
figure is the median over repeats with the min-max spread. n = 2 states, m = 2 inputs, the sine
basis (q = 7 regressors, the 6 of ``r``, ``sin(x)``, ``x`` adapted), a first-order filter, a full
30-point stack, an 11-sample window. ``l1_rhs_at`` is the whole L1 right-hand side (predictor,
projection law, filter); ``cl_sample_at`` is a sample at which no point is new enough (the ring, the
Savitzky-Golay derivative, the target and the novelty test), ``stack_update`` one at which a point
is swapped in (the replacement scan). Compare with the MRAC right-hand side in
docs/performance.md. Timings depend on the machine and what else runs on it; report them with
that caveat.

Run: ``python benchmarks/bench_laws.py [--calls N] [--repeats R]``; the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit

from adaptive_ies.control import concurrent as cl
from adaptive_ies.control import l1
from adaptive_ies.laws import concurrent as cl_law
from adaptive_ies.laws import l1 as l1_law
from adaptive_ies.laws.base import total
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.simulation import equations as eq

import _results

N, M, P_BASIS = 2, 2, 2
Q = M + P_BASIS + N + 1
ADAPTED = np.array([0, 1, 2, 3, 4, 5])  # r, sin(x), x; the bias column stays fixed
# each law's slots of the layout; its functions take the first (``.z``)
SL_L1, SL_CL = eq.LAW_SLOTS["l1"], eq.LAW_SLOTS["cl"]
LB_L1, LB_CL = SL_L1.z, SL_CL.z


def _driver(kernel, I=None):
    """A compiled loop calling ``kernel(*before, I, *after)`` ``calls`` times (or ``kernel(*before)``
    without ``I``). The layout ``I`` is a constant of the loop, as it is of the compiled drivers
    (:func:`~adaptive_ies.simulation.kernel.compiled_driver`): LLVM then folds every size and offset."""
    k = kernel if hasattr(kernel, "py_func") else njit(kernel)
    if I is None:
        @njit
        def loop(calls, before, after):
            for _ in range(calls):
                k(*before)
    else:
        Ic = np.array(I, dtype=np.int64)

        @njit
        def loop(calls, before, after):
            for _ in range(calls):
                k(*(before + (Ic,) + after))
    return loop


def _cl_samples(I):
    """``cl_sample_at`` at ``calls`` successive samples of the same state (``I`` a constant): the
    window advances and the point is never new enough, the common case once the stack is full."""
    Ic, d0 = np.array(I, dtype=np.int64), int(I[SL_CL.store])

    @njit
    def loop(calls, t0, dt, x, s, xi, th, W):
        changed = 0
        for i in range(calls):
            changed += cl_law.cl_sample_at(t0 + i * dt, x, s, 0, xi, 0, th, 0, Ic, W, W, d0, LB_CL)
        return changed

    return loop


def _hurwitz(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A - (np.abs(np.linalg.eigvals(A).real).max() + 0.5) * np.eye(n)


def _l1_run(rng: np.random.Generator, law: str) -> tuple[np.ndarray, ...]:
    """``(A_m, I, W, z)`` of one run with the L1 augmentation (packed constants in its block)."""
    Am = _hurwitz(rng, N)
    d = l1.l1_design(Am, rng.normal(size=(N, M)), l1.L1Settings(bandwidth=1.0, gain=1e4, theta_max=1.0, law=law))
    I = eq.layout(N, M, P_BASIS, P_BASIS, 0, laws={"l1": (1,)})
    W = rng.normal(size=int(I[eq.W_SIZE]))
    W[I[SL_L1.const["scalars"]]:I[eq.O_STORE]] = d.packed()
    z = rng.normal(size=int(I[SL_L1.z]) + total(l1_law.L1.states, {"n": N, "m": M, "order": 1}))
    return Am, I, W, z


def _cl_run(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """``(I, W, x, xi, th)`` of one run learning concurrently, its stack filled by ``cl_sample_at``."""
    law = cl.resolve_concurrent(cl.ConcurrentSettings(stack_size=30, window=11, record_threshold=0.0),
                                mask=np.isin(np.arange(Q), ADAPTED), A_m=_hurwitz(rng, N), B_m=rng.normal(size=(N, M)),
                                d_m=rng.normal(size=N), E_m=np.zeros((N, 0)),
                                nominal=LinearModel(A=rng.normal(size=(N, N)), B=rng.normal(size=(N, M))))
    I = eq.layout(N, M, P_BASIS, P_BASIS, 0, laws={"cl": tuple(law.sizes)})
    W = np.zeros(int(I[eq.W_SIZE]))
    o_cg, d0 = I[SL_CL.const["scalars"]], I[SL_CL.store]
    W[o_cg:I[eq.O_STORE]] = law.packed()
    th, s = rng.normal(size=M * Q), np.zeros(N)
    for i in range(200):  # random samples: every one new enough, the stack fills and then swaps
        xi = rng.normal(size=Q)
        cl_law.cl_sample_at(0.01 * i, rng.normal(size=N), s, 0, xi, 0, th, 0, I, W, W, d0, LB_CL)
    assert W[d0 + cl_law.COUNT] == 30
    W[o_cg + cl_law.SCALARS.index("record_threshold")] = 1e300  # from now on no point is new enough
    return I, W, rng.normal(size=N), rng.normal(size=Q), th


def cases(rng: np.random.Generator) -> dict[str, tuple]:
    """Name -> (function, arguments) of every timed call."""
    r = lambda *s: rng.normal(size=s)
    Am, I, W, z = _l1_run(rng, "projection")
    Am_p, I_p, W_p, z_p = _l1_run(rng, "piecewise")
    out = np.zeros((1, z.size))
    Ic, Wc, x, xi, th = _cl_run(rng)
    qa = ADAPTED.size
    Z, Y = r(30 * qa), r(30 * M)
    return {
        "l1.l1_rhs_at (projection law)": (l1_law.l1_rhs_at, (Am, z, int(I[SL_L1.z]), W, I, 0.5, out, 0, LB_L1)),
        "l1.l1_rhs_at (piecewise law)": (l1_law.l1_rhs_at, (Am_p, z_p, int(I_p[SL_L1.z]), W_p, I_p, 0.5, out, 0, LB_L1)),
        "l1.l1_input_at": (l1_law.l1_input_at, (z, W, I, LB_L1)),
        "l1.l1_sample_at (piecewise law)": (l1_law.l1_sample_at, (z_p, z_p, int(I_p[SL_L1.z]), I_p, W_p, LB_L1)),
        "concurrent.concurrent_rhs_at": (cl_law.concurrent_rhs_at, (th, 0, Wc, Ic, np.zeros((1, M * Q)), 0, 0, LB_CL)),
        "concurrent.nominal_integral_rhs_at": (cl_law.nominal_integral_rhs_at, (
            Wc, Ic, np.zeros((1, int(Ic[SL_CL.z]) + N)), 0, int(Ic[SL_CL.z]), LB_CL)),
        "concurrent.cl_flow_at": (cl_law.cl_flow_at, (th.copy(), 0, 0.01, Ic, Wc, Wc, int(Ic[SL_CL.store]), LB_CL)),
        "concurrent.cl_sample_at (nothing recorded)": (_cl_samples, (x, np.zeros(N), xi, th, Ic, Wc)),
        "cl.stack_update (full, replacement scan)": (cl.stack_update, (
            Z.copy(), Y, np.array([30.0, 0.0]), np.zeros(qa), r(qa) * 10, r(M), 0.0, 1e-8,
            np.zeros(qa * qa), np.zeros(3 * qa * qa), np.zeros(qa))),
        "cl.stack_moments (30 points)": (cl.stack_moments, (Z, Y, 30, qa, np.zeros(qa * qa), np.zeros(M * qa))),
        "cl.stack_min_singular_value": (cl.stack_min_singular_value, (Z, 30, qa, np.zeros(qa * qa),
                                                                      np.zeros(3 * qa * qa), np.zeros(qa))),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=7)
    _results.add_arguments(ap)
    a = ap.parse_args()
    out = {}
    t0 = 1e3  # the cl_sample_at calls go on in time across repeats
    for name, (kernel, args) in cases(np.random.default_rng(0)).items():
        layouts = [i for i, v in enumerate(args) if isinstance(v, np.ndarray) and v.dtype == np.int64]
        if kernel is _cl_samples:  # the samples move on in time
            loop = _cl_samples(args[4])

            def run(calls, loop=loop, args=args):
                nonlocal t0
                loop(calls, t0, 0.01, *args[:4], args[5])
                t0 += calls * 0.01
        else:
            at = layouts[0] if layouts else len(args)
            loop = _driver(kernel, args[at] if layouts else None)

            def run(calls, loop=loop, before=args[:at], after=args[at + 1:]):
                loop(calls, before, after)
        run(1)  # compile
        times = []
        for _ in range(a.repeats):
            t_start = time.perf_counter_ns()
            run(a.calls)
            times.append((time.perf_counter_ns() - t_start) / a.calls)
        out[name] = {"median_ns": float(np.median(times)), "min_ns": float(min(times)), "max_ns": float(max(times))}
        print(f"{name:45s} {np.median(times):9.1f} ns  [{min(times):.1f}, {max(times):.1f}]")
    print(json.dumps(out))
    _results.write("laws", out, a)


if __name__ == "__main__":
    main()
