"""Benchmark the simulator on the paper's GHX study: one trajectory, a batch of perturbed plants,
and a straightforward scipy ``solve_ivp`` implementation of the same equations.

Workload: the real TEDS experiment (5,251 samples at 1 s, read from ``../shared/data/teds``; the
embedded synthetic experiment if that folder is missing), MRAC with explicit D on the paper's
perturbed plant (mu = 1.5), the shipped tuned preset. The batch draws plants uniformly within +-50 % of the paper's
four perturbed coefficients (seeded).

Run ``python benchmarks/bench_simulate.py`` (``--quick`` for CI: small batch, short horizon).
The last line printed is one JSON object; no time limit is asserted.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from adaptive_ies.models.data import load_teds_csv, synthetic_experiment
from adaptive_ies.simulation.loop import build_loop
from adaptive_ies.simulation.engine import run_loop
from adaptive_ies.control.lqr import lyap
from adaptive_ies.studies.montecarlo import PAPER_COEFFICIENTS, box_uncertainty, parse_coefficient
from adaptive_ies.control.mrac import MRACSettings, mrac_controller
from adaptive_ies.models.plant import Plant
from adaptive_ies.simulation.perturbed import Design, perturbed_loop, perturbed_plants
from adaptive_ies.simulation.signals import as_signal
from adaptive_ies.simulation.simulate import simulate, simulate_batch
from adaptive_ies.models.actuators import Actuators, ghx_actuators
from adaptive_ies.online.sampled import simulate_sampled
from adaptive_ies.studies.deploy import PROTECTED_SUPERVISOR, protected_settings
from adaptive_ies.studies.study import ghx_case, load_preset

import _results

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds" / "experiment_ghx_formatted.csv"


def reference_solve_ivp(A, B, D, Ar, Br, Dr, K, t, x_ref, u_ref, gamma, P_l, theta0):
    """What a researcher writes first: the equations of spec section 4 in one function, LSODA."""
    n, m = B.shape
    A_h = Ar - Br @ K
    q = theta0.shape[1]

    def f(tt, y):
        x, xm, th = y[:n], y[n:2 * n], y[2 * n:].reshape(m, q)
        xr = np.array([np.interp(tt, t, x_ref[:, j]) for j in range(n)])
        ur = np.array([np.interp(tt, t, u_ref[:, j]) for j in range(m)])
        r = K @ xr + ur
        xi = np.concatenate([r, np.sin(x), x, [1.0]])
        u = th @ xi
        dx = A @ x + B @ u + D
        dxm = A_h @ xm + Br @ r + Dr
        dth = -gamma * np.outer(Br.T @ P_l @ (x - xm), xi)
        return np.concatenate([dx, dxm, dth.ravel()])

    y0 = np.concatenate([x_ref[0], x_ref[0], theta0.ravel()])
    return solve_ivp(f, (t[0], t[-1]), y0, method="LSODA", t_eval=t, rtol=1e-8, atol=1e-10)


def _best(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="CI mode: batch of 200, 600 samples")
    ap.add_argument("--batch", type=int, default=None, help="batch size (default 10000, quick 200)")
    ap.add_argument("--engine", default="auto", choices=("auto", "numba", "python"))
    _results.add_arguments(ap)
    args = ap.parse_args(argv)
    batch = args.batch or (200 if args.quick else 10000)

    if DATA.is_file():
        exp = load_teds_csv(DATA)
    else:
        print(f"note: {DATA.name} not found beside the checkout; using the embedded synthetic experiment")
        exp = synthetic_experiment()
    ref = exp.reference()
    if args.quick:
        ref = ref.truncate(600)
    preset = load_preset("tuned")
    print(f"data: {exp.label()} ({ref.n_samples} samples); preset {preset.name}: gamma={preset.gamma:g}, "
          f"q_lyap={preset.q_lyap:g}, sigma={preset.sigma:g}")

    sc = ghx_case("no_disturbance", 1.5, preset)
    plant, ctl = sc.plants["mrac_explicit_d"], sc.controllers["mrac_explicit_d"]
    t0 = time.perf_counter()
    simulate(plant, ctl, ref, engine=args.engine)  # first call compiles (or loads the numba cache)
    warm = time.perf_counter() - t0
    single, res = _best(lambda: simulate(plant, ctl, ref, engine=args.engine), 5)
    interp_single, res_py = _best(lambda: simulate(plant, ctl, ref, engine="python"), 1)
    # step counts of the same trajectory (reported by the numba engine only)
    loop = build_loop([plant], [ctl], as_signal("x_ref", ref.x_ref, ref.t, plant.n_states),
                      as_signal("u_ref", ref.u_ref, ref.t, plant.n_inputs), None)
    out1 = run_loop(loop, ref.t, engine=args.engine, keep_trajectories=False)
    steps, rejected = int(out1.steps[0]), int(out1.rejected[0])

    # the deployable preset (issue 11): mrac_protected behind the GHX actuators, continuous (magnitude
    # limits) and sampled at the plant's 1 s with the whole actuator model and the supervisor
    act = ghx_actuators()
    dep = mrac_controller(plant, protected_settings(), tracker=sc.tracker, name="mrac_protected")
    limits = Actuators(act.lower, act.upper, names=act.names)
    simulate(plant, dep, ref, engine=args.engine, actuators=limits)  # compile
    dep_cont, _ = _best(lambda: simulate(plant, dep, ref, engine=args.engine, actuators=limits), 5)
    sampled = lambda engine: simulate_sampled([plant], [dep], ref, actuators=act,  # noqa: E731
                                              supervisor=PROTECTED_SUPERVISOR, engine=engine)
    sampled("compiled"), sampled("python")  # compile (or load the cache) both
    dep_1s, _ = _best(lambda: sampled("compiled"), 3)
    dep_1s_step, _ = _best(lambda: sampled("python"), 1)

    nom, pert = sc.nominal, sc.perturbed
    P_l = lyap(sc.tracker.A_h, preset.q_lyap)
    ivp_s, sol = _best(lambda: reference_solve_ivp(pert.A, pert.B, pert.D, nom.A, nom.B, nom.D, sc.tracker.K,
                                                   ref.t, ref.x_ref, ref.u_ref, preset.gamma, P_l, ctl.theta0), 1)
    x_ivp = sol.y[:2].T
    mae_ivp = np.abs(x_ivp - ref.x_ref).mean(axis=0)
    agree = float(np.max(np.abs(res.metrics.mae / mae_ivp - 1)))

    # batch: perturbed plants, each with its own MRAC (explicit D)
    unc = box_uncertainty(nom, PAPER_COEFFICIENTS, 0.5)
    values = unc.sample(np.random.default_rng(2024), batch)
    targets = [parse_coefficient(c, nom) for c in PAPER_COEFFICIENTS]
    settings = MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma, explicit_d=True,
                            basis=plant.basis)
    t0 = time.perf_counter()
    plants, ctrls = [], []
    for row in values:
        mats = {"A": nom.A.copy(), "B": nom.B.copy(), "D": nom.D.copy()}
        for (mat, idx), v in zip(targets, row):
            mats[mat][idx] = v
        p = Plant(nom.with_matrices(**mats), nom, basis=plant.basis)
        plants.append(p)
        ctrls.append(mrac_controller(p, settings, tracker=sc.tracker))
    build_s = time.perf_counter() - t0
    # the same plants and controllers built as arrays (adaptive_ies.simulation.perturbed), A/B
    t0 = time.perf_counter()
    perturbed_loop(perturbed_plants(nom, targets, values, basis=plant.basis), [Design("mrac_explicit_d", settings)],
                   sc.tracker, as_signal("x_ref", ref.x_ref, ref.t, plant.n_states),
                   as_signal("u_ref", ref.u_ref, ref.t, plant.n_inputs))
    build_arrays_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    out = simulate_batch(plants, ctrls, ref, engine=args.engine, keep_trajectories=False)
    batch_s, batch_cpu = time.perf_counter() - t0, time.process_time() - c0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB

    import numba

    threads = str(numba.get_num_threads())
    rows = [
        ("first call (compile or cache load)", f"{warm:.3f} s"),
        (f"single trajectory, engine {args.engine} (best of 5)", f"{single * 1e3:.2f} ms"),
        ("  DOPRI5 steps (of which rejected)", f"{steps} ({rejected})" if steps else "-"),
        ("  time per step", f"{single / steps * 1e6:.3f} us" if steps else "-"),
        ("single trajectory, the same driver interpreted (engine python)", f"{interp_single:.3f} s"),
        ("deployable preset (mrac_protected), continuous, limits (best of 5)", f"{dep_cont * 1e3:.2f} ms"),
        ("deployable preset, sampled at 1 s, GHX actuators, supervisor, compiled loop (best of 3)",
         f"{dep_1s * 1e3:.2f} ms"),
        ("  the same, per-step Python path", f"{dep_1s_step * 1e3:.2f} ms"),
        ("single trajectory, straightforward solve_ivp (LSODA)", f"{ivp_s:.3f} s"),
        ("  speed-up vs solve_ivp", f"{ivp_s / single:.0f}x"),
        ("  max rel. difference of MAE vs solve_ivp", f"{agree:.2e}"),
        (f"batch of {batch}: building plants + controllers (objects)", f"{build_s:.2f} s"),
        (f"batch of {batch}: building them as arrays (Loop included)", f"{build_arrays_s * 1e3:.1f} ms"),
        (f"batch of {batch}: simulation wall ({threads} numba threads)", f"{batch_s:.2f} s"),
        (f"batch of {batch}: simulation CPU", f"{batch_cpu:.2f} s"),
        ("  per trajectory in batch (wall)", f"{batch_s / batch * 1e3:.3f} ms"),
        ("  diverged in batch", f"{int(out.diverged.sum())}"),
        ("peak RSS of this process", f"{rss_mb:.0f} MB"),
    ]
    width = max(len(r[0]) for r in rows)
    print("-" * (width + 16))
    for k, v in rows:
        print(f"{k:<{width}}  {v:>12}")
    print("-" * (width + 16))
    figures = {
        "single_trajectory_s": single,
        "batch_size": batch,
        "batch_s": batch_s,
        "per_trajectory_in_batch_ms": batch_s / batch * 1e3,
        "reference_solve_ivp_s": ivp_s,
        "speedup_vs_solve_ivp": ivp_s / single,
        "peak_rss_mb": rss_mb,
        "interpreted_driver_s": interp_single,
        "deployable_continuous_s": dep_cont,
        "deployable_1s_s": dep_1s,
        "deployable_1s_per_step_s": dep_1s_step,
        "single_steps": steps,
        "single_rejected": rejected,
        "batch_cpu_s": batch_cpu,
        "batch_build_s": build_s,
        "batch_build_arrays_s": build_arrays_s,
        "samples": int(ref.n_samples),
        "preset": preset.name,
        "engine": args.engine,
        "quick": bool(args.quick),
    }
    print(json.dumps(figures))
    _results.write("simulate_quick" if args.quick else "simulate", figures, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
