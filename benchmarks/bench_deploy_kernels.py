"""Cost of the deployment kernels inside a compiled loop (nanoseconds per call), and of the feasibility check.

Run: ``python benchmarks/bench_deploy_kernels.py [--calls N] [--repeats R]``; the last line printed is
one JSON object with the median and the spread (min, max) over the repeats. The machine is shared
and its speed moves between periods: report the spread with that caveat.

- ``actuator_step``: GHX actuators (2 inputs, rate limits, a lag on both), called N times in an
  ``njit`` loop, as the sampled-data loop will;
- ``projection_range``: one block of 2 x 7 gains (the GHX's Theta with explicit D) in a packed
  vector of 14, pushed outward so the correction is active;
- ``feasibility``: the exact-tracking check of the embedded synthetic reference at mu = 1.5 (numpy).
"""

from __future__ import annotations

import argparse
import json
import time

import numba
import numpy as np

from adaptive_ies.control.feasibility import feasibility
from adaptive_ies.control.projection import projection_range
from adaptive_ies.models.actuators import actuator_step, ghx_actuators
from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import perturb

import _results

step_jit = numba.njit(actuator_step)
proj_jit = numba.njit(projection_range)


@numba.njit
def _loop_step(n, u, cmd, lo, hi, rate, tau):
    for k in range(n):
        cmd[0] = 0.5 + 0.6 * ((k % 50) < 25)
        step_jit(u, cmd, lo, hi, rate, tau, 1.0, u)
    return u[0]


@numba.njit
def _loop_proj(n, theta, y, c, out):
    s = 0.0
    for k in range(n):
        y[0] = 1.0 + 1e-9 * k
        proj_jit(theta, y, c, 0, 14, 1.0, 0.1, out)
        s += out[0]
    return s


def _time(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=7)
    _results.add_arguments(ap)
    args = ap.parse_args()
    act = ghx_actuators(tau=[2.0, 5.0])
    lo, hi, rate, tau = act.kernel_arrays()
    u, cmd = np.array([0.5, 0.5]), np.array([0.5, 0.5])
    theta = np.full(14, 0.5)
    y, c, out = np.ones(14), np.zeros(14), np.empty(14)
    _loop_step(10, u, cmd, lo, hi, rate, tau)  # compile
    _loop_proj(10, theta, y, c, out)
    n = args.calls
    ts = _time(lambda: _loop_step(n, u, cmd, lo, hi, rate, tau), args.repeats) / n * 1e9
    tp = _time(lambda: _loop_proj(n, theta, y, c, out), args.repeats) / n * 1e9
    ref = synthetic_experiment().reference()
    plant = perturb(ghx_model(), 1.5)
    tf = _time(lambda: feasibility(plant, ref, act), args.repeats) * 1e3
    res = {
        "actuator_step_ns": {"median": float(np.median(ts)), "min": float(ts.min()), "max": float(ts.max())},
        "projection_range_14_ns": {"median": float(np.median(tp)), "min": float(tp.min()), "max": float(tp.max())},
        "feasibility_5251_samples_ms": {"median": float(np.median(tf)), "min": float(tf.min()), "max": float(tf.max())},
    }
    print(json.dumps(res))
    _results.write("deploy_kernels", res, args)


if __name__ == "__main__":
    main()
