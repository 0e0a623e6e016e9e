"""Step latency of the online controllers on the GHX (median and p99, microseconds).

Run: ``python benchmarks/bench_online.py [--steps N] [--engine numba|python ...] [--only mrac|mpc]``;
the last line printed is one JSON object. Timings depend on the machine and on what else runs on
it; report them with that caveat.

The MPC rows time :meth:`~adaptive_ies.control.mpc.MPCController.step` (observer, targets, vector
updates, one warm-started OSQP solve) for N = 60 at Ts = 1 s in closed loop with the mu = 1.5 GHX on
the TEDS reference (the real experiment when ``../shared/data/teds`` is there, else the embedded
synthetic one), with the GHX actuator envelope (valve [0, 1], pump [0.15, 0.85] kg/s, rates 0.02 and
0.01 per s) and without limits. Targets (issue 13): median <= 1 ms, p99 <= 5 ms.

The online rows time :meth:`~adaptive_ies.online.controller.OnlineController.step` at 1 s calls
on noisy GHX measurements: the LQR, the paper's MRAC (implicit and explicit D), and the added laws
``mrac_cl`` (concurrent learning) and ``l1`` (piecewise L1). Target (issue 14): the L1 and CL
steps at most 2x the MRAC step.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from adaptive_ies.control.discrete import zoh
from adaptive_ies.control.concurrent import ConcurrentSettings
from adaptive_ies.control.l1 import L1Settings
from adaptive_ies.control.mpc import MPCController, MPCSettings
from adaptive_ies.control.mrac import Controller, MRACSettings, l1_controller, mrac_controller
from adaptive_ies.control.pid import PIDController, ghx_pid_settings
from adaptive_ies.models.data import load_teds_csv, synthetic_experiment
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import perturb
from adaptive_ies.online.controller import ENGINES, FaultSettings, OnlineController
from adaptive_ies.studies.study import StudyPreset, ghx_case

import _results

EXPERIMENT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds" / "experiment_ghx_formatted.csv"
GHX_LIMITS = {"lower": [0.0, 0.15], "upper": [1.0, 0.85], "rate": [0.02, 0.01]}


def _controller(name: str) -> Controller:
    """The paper preset's GHX controller ``name`` at mu = 1.5 (matched case), or one of the added laws:
    ``mrac_cl`` (the paper's MRAC plus concurrent learning, a 30-point stack) and ``l1`` (the LQR
    with the piecewise-constant L1 law at the 1 s period of the calls, a 0.1 rad/s filter)."""
    base = "mrac" if name in ("mrac_cl", "l1") else name
    preset = StudyPreset("paper")
    study = ghx_case("matched_disturbance", 1.5, preset, controllers=(base,))
    if name == "mrac_cl":
        s = MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma, basis=named_basis("sin", 2),
                         concurrent=ConcurrentSettings(stack_size=30, record_threshold=0.05, window=11))
        return mrac_controller(study.plants[base], s, tracker=study.tracker, name=name)
    if name == "l1":
        return l1_controller(study.plants[base], L1Settings(bandwidth=0.1, law="piecewise", sample_period=1.0,
                                                            theta_max=1.0, sigma_max=1.0), tracker=study.tracker)
    return study.controllers[name]


def bench(steps: int, controller: str, faults: FaultSettings, engine: str) -> dict[str, float]:
    ctl = OnlineController(_controller(controller), faults, engine=engine)
    rng = np.random.default_rng(0)
    xs = np.array([0.5, 20.0]) + rng.normal(0, [0.01, 1.0], (steps, 2))
    xr, ur = np.array([0.5, 20.0]), np.array([0.5, 0.7])
    clock = time.perf_counter_ns
    lat = np.empty(steps)
    for k in range(steps):
        c0 = clock()
        ctl.step(float(k), xs[k], xr, ur)
        lat[k] = clock() - c0
    lat = lat[100:] / 1000.0
    return {"median_us": float(np.median(lat)), "p99_us": float(np.percentile(lat, 99)), "max_us": float(lat.max())}


def bench_baseline(kind: str, limits: bool, steps: int, horizon: int = 60) -> dict[str, float]:
    """Closed-loop step latency of the MPC (N = ``horizon``) or the PID against the mu = 1.5 GHX."""
    m = ghx_model()
    exp = load_teds_csv(EXPERIMENT) if EXPERIMENT.is_file() else synthetic_experiment(seed=0)
    ref = exp.reference()
    T = min(steps, ref.t.size - horizon - 1)
    lim = GHX_LIMITS if limits else {}
    if kind == "mpc":
        ctl = MPCController(m, MPCSettings(horizon=horizon, **lim), u0=ref.u_ref[0])
    else:
        ctl = PIDController(m, ghx_pid_settings(**lim), u0=ref.u_ref[0])
    z = zoh(perturb(m, 1.5), 1.0)
    plant = perturb(m, 1.5)
    x = ref.x_ref[0].copy()
    clock = time.perf_counter_ns
    lat, iters = np.empty(T), np.zeros(T)
    for k in range(T):
        if kind == "mpc":
            xr, ur = ref.x_ref[k:k + horizon + 1], ref.u_ref[k:k + horizon]
        else:
            xr, ur = ref.x_ref[k], ref.u_ref[k]
        c0 = clock()
        u = ctl.step(float(ref.t[k]), x, xr, ur)
        lat[k] = clock() - c0
        if kind == "mpc":
            iters[k] = ctl.last_iterations
        x = z.Ad @ x + z.Bd @ u + z.Gamma @ plant.D
    lat = lat[100:] / 1000.0
    out = {"median_us": float(np.median(lat)), "p99_us": float(np.percentile(lat, 99)), "max_us": float(lat.max()),
           "steps": int(lat.size), "data": exp.label()}
    if kind == "mpc":
        out.update(iter_median=float(np.median(iters)), iter_p99=float(np.percentile(iters, 99)),
                   counts=ctl.counts)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--engine", action="append", choices=ENGINES,
                    help="engine(s) to time (default: numba; the step is always compiled)")
    ap.add_argument("--only", choices=("mrac", "mpc"), help="time only the MRAC/LQR online controller or only "
                    "the MPC and PID baselines")
    ap.add_argument("--mpc-steps", type=int, default=5000, help="closed-loop samples for the MPC and PID rows")
    _results.add_arguments(ap)
    a = ap.parse_args()
    engines = a.engine or ["numba"]
    results = {}
    if a.only != "mrac":
        for kind in ("mpc", "pid"):
            for limits in (True, False):
                label = "limits" if limits else "no limits"
                r = bench_baseline(kind, limits, a.mpc_steps)
                results[f"{kind}/N60/{label}" if kind == "mpc" else f"{kind}/{label}"] = r
                extra = (f"  iterations median {r['iter_median']:.0f} p99 {r['iter_p99']:.0f}  {r['counts']}"
                         if kind == "mpc" else "")
                print(f"{kind:6s} {label:10s} median {r['median_us']:7.1f} us  p99 {r['p99_us']:7.1f} us  "
                      f"max {r['max_us']:8.1f} us{extra}")
    if a.only == "mpc":
        print(json.dumps(results))
        _results.write("online_mpc", results, a)
        return
    for engine in engines:
        for name in ("lqr_perturbed", "mrac", "mrac_explicit_d", "mrac_cl", "l1"):
            for label, fs in (("no bounds", FaultSettings()),
                              ("bounds+rate", FaultSettings(lower=[-5, -500], upper=[5, 1500], rate_limit=0.05))):
                r = bench(a.steps, name, fs, engine)
                results[f"{engine}/{name}/{label}"] = r
                print(f"{engine:6s} {name:16s} {label:12s} median {r['median_us']:6.1f} us  p99 {r['p99_us']:6.1f} us  "
                      f"max {r['max_us']:7.1f} us")
    print(json.dumps(results))
    _results.write("online" if a.only is None else "online_mrac", results, a)


if __name__ == "__main__":
    main()
