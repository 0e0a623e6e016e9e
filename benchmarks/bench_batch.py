"""Benchmark batches of perturbed plants (issue 25 item 3): building them, and what a trajectory
costs in a batch against alone, A/B in one process.

Workload: the real TEDS experiment (5,251 samples at 1 s, from ``../shared/data/teds``; the embedded
synthetic experiment if that folder is missing), the tuned preset, plants drawn uniformly within
+-50 % of the paper's four coefficients (seeded, as ``montecarlo``).

1. Build: ``--build`` plants with their controllers, the per-run objects (one ``Plant`` and one
   controller each, then :func:`~adaptive_ies.simulation.loop.build_loop` or one
   ``OnlineController`` per run) against the arrays of :mod:`adaptive_ies.simulation.perturbed`:
   MRAC with explicit D alone (``bench_simulate``'s batch) and the Monte Carlo's three controllers
   per draw, for the continuous loop and the 1s sampled loop. The per-run objects of the 1s loop
   are timed over ``--build-sampled-old`` draws (an ``OnlineController`` per run is slow) and
   scaled to ``--build``; the scaled figure is marked so.
2. Scaling: ``--batch`` runs of MRAC with explicit D in one batch against the first
   ``--alone`` of them simulated one at a time, continuous (the compiled DOPRI5 driver, threads
   over runs) and at 1 s with the GHX actuators (the compiled sampled loop, a block of runs per
   thread, the applied inputs recorded as the Monte Carlo records them). Also the issue's own
   reference: the paper's perturbed plant (mu = 1.5) alone. Alone and batch alternate
   ``--rounds`` times (A, B, A, B), so that a change of the load falls on both. The share of a
   continuous run spent in Python (holding the GIL) comes from the same batch over two samples;
   with it, Amdahl's law gives the ratio two free cores would reach.

Wall and process CPU times are both recorded, with the load average before and after each
measurement: on a shared machine the CPU time per trajectory is the steadier figure, and a
batch's wall time on two cores can only approach half its CPU time when two cores are free (a
loaded Linux machine with autogroup scheduling gives one session its share, however many threads
it runs). Run ``python benchmarks/bench_batch.py`` (``--quick``: small sizes). The last line
printed is one JSON object; no time limit is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np

from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.control.mrac import MRACSettings, lqr_controller, mrac_controller
from adaptive_ies.models.actuators import ghx_actuators
from adaptive_ies.models.basis import named_basis
from adaptive_ies.models.data import load_teds_csv, synthetic_experiment
from adaptive_ies.models.linear import ghx_model
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.controller import OnlineController
from adaptive_ies.online.sampled import PlantStepper
from adaptive_ies.online.sampled_kernel import _stack, run_arrays
from adaptive_ies.simulation.engine import run_loop
from adaptive_ies.simulation.loop import build_loop
from adaptive_ies.simulation.metrics import MetricAccumulator
from adaptive_ies.online.perturbed import perturbed_online, perturbed_plant_arrays
from adaptive_ies.simulation.perturbed import Design, designs_of, perturbed_loop, perturbed_plants
from adaptive_ies.simulation.signals import as_signal
from adaptive_ies.studies.montecarlo import MC_CONTROLLERS, PAPER_COEFFICIENTS, box_uncertainty, parse_coefficient
from adaptive_ies.studies.study import ghx_case, load_preset

import _results

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds" / "experiment_ghx_formatted.csv"


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _timed(fn):
    """``fn()`` timed: (wall s, process CPU s, load before, load after, result)."""
    l0, t0, c0 = _load(), time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, l0, _load(), out


def _alternating(jobs, rounds):
    """Each ``(prepare, run)`` of ``jobs`` timed in turn, ``rounds`` times over (A, B, A, B, ...), so
    that a change of the machine's load falls on all of them: per job (wall s, CPU s, loads, last result)."""
    out = [[0.0, 0.0, [], None] for _ in jobs]
    for _ in range(rounds):
        for j, (prepare, run) in enumerate(jobs):
            arg = prepare()
            w, c, l0, l1, res = _timed(lambda: run(arg))
            out[j][0] += w
            out[j][1] += c
            out[j][2] += [l0, l1]
            out[j][3] = res
    return [tuple(o) for o in out]


def _objects(nom, targets, values, designs, tracker, basis):
    """One Plant and one controller object per run (the path the arrays replace)."""
    plants, ctrls = [], []
    for row in values:
        mats = {"A": nom.A.copy(), "B": nom.B.copy(), "D": nom.D.copy(), "E": nom.E.copy()}
        for (mat, idx), v in zip(targets, row):
            mats[mat][idx] = v
        plant = Plant(nom.with_matrices(**mats), nom, theta_nl=np.zeros((2, 2)), basis=basis, name="draw")
        for d in designs:
            ctrls.append(lqr_controller(tracker, basis) if d.settings is None
                         else mrac_controller(plant, d.settings, tracker=tracker, name=d.name))
            plants.append(plant)
    return plants, ctrls


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes: build 500, batch 60, 600 samples")
    ap.add_argument("--build", type=int, default=None, help="plants built (default 10000)")
    ap.add_argument("--build-sampled-old", type=int, default=None,
                    help="draws over which the 1s loop's per-run objects are timed (default 1000)")
    ap.add_argument("--batch", type=int, default=None, help="runs in the scaling batch (default 1000)")
    ap.add_argument("--alone", type=int, default=None, help="of them simulated one at a time (default 40)")
    ap.add_argument("--rounds", type=int, default=2, help="alternations of alone and batch (default 2)")
    _results.add_arguments(ap)
    args = ap.parse_args(argv)
    q = args.quick
    n_build = args.build or (500 if q else 10000)
    n_old_1s = min(args.build_sampled_old or (100 if q else 1000), n_build)
    n_batch = args.batch or (60 if q else 1000)
    n_alone = min(args.alone or (6 if q else 40), n_batch)
    rounds = max(1, args.rounds)

    exp = load_teds_csv(DATA) if DATA.is_file() else synthetic_experiment()
    ref = exp.reference()
    if q:
        ref = ref.truncate(600)
    nom, preset = ghx_model(), load_preset("tuned")
    basis = named_basis("sin", 2)
    tracker = LQRTracker(nom, preset.Q, preset.R)
    targets = [parse_coefficient(c, nom) for c in PAPER_COEFFICIENTS]
    values = box_uncertainty(nom, PAPER_COEFFICIENTS, 0.5).sample(np.random.default_rng(2024), max(n_build, n_batch))
    xs, us = as_signal("x_ref", ref.x_ref, ref.t, 2), as_signal("u_ref", ref.u_ref, ref.t, 2)
    mrac_d = [Design("mrac_explicit_d", MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma,
                                                     explicit_d=True, basis=basis))]
    mc = designs_of(MC_CONTROLLERS, preset, basis)
    print(f"data: {exp.label()} ({ref.n_samples} samples); load {_load()}; numba threads {numba.get_num_threads()}",
          flush=True)
    figures: dict = {"samples": int(ref.n_samples), "build_plants": n_build, "numba_threads": numba.get_num_threads()}
    rows = []

    # warm: compile (or load from the cache) the drivers both paths use
    small = perturbed_plants(nom, targets, values[:2], basis=basis)
    run_loop(perturbed_loop(small, mrac_d, tracker, xs, us), ref.t)
    ctl = perturbed_online(small, mrac_d, tracker)
    run_arrays(ctl, perturbed_plant_arrays(small, 1), ref.t, ref.x_ref, ref.u_ref, None, np.tile(ref.x_ref[0], (2, 1)),
               None, ghx_actuators(), MetricAccumulator(2, 2), "u", 1e8)

    # 1. build, A/B back to back
    v = values[:n_build]
    for label, designs in (("mrac_explicit_d", mrac_d), ("montecarlo_3", mc)):
        def old():
            plants, ctrls = _objects(nom, targets, v, designs, tracker, basis)
            return build_loop(plants, ctrls, xs, us)

        def new():
            return perturbed_loop(perturbed_plants(nom, targets, v, basis=basis), designs, tracker, xs, us)

        wo, co, l0, l1, _ = _timed(old)
        wn, cn, l2, l3, _ = _timed(new)
        figures[f"build_continuous_{label}"] = {"old_s": wo, "old_cpu_s": co, "new_s": wn, "new_cpu_s": cn,
                                                "speedup": wo / wn, "load": [l0, l1, l2, l3],
                                                "runs": n_build * len(designs)}
        rows.append((f"build {n_build} plants, {label}, continuous Loop: objects / arrays",
                     f"{wo:.2f} s / {wn * 1e3:.1f} ms"))
        print(rows[-1], flush=True)
    v1 = values[:n_old_1s]

    def old_1s():
        plants, ctrls = _objects(nom, targets, v1, mc, tracker, basis)
        onl = [OnlineController(c) for c in ctrls]
        stepper = PlantStepper(plants)
        return _stack([c._B for c in onl], np.float64), _stack([c._J for c in onl], np.int64), stepper

    def new_1s():
        pp = perturbed_plants(nom, targets, v, basis=basis)
        return perturbed_online(pp, mc, tracker), perturbed_plant_arrays(pp, len(mc))

    wo, co, l0, l1, _ = _timed(old_1s)
    wn, cn, l2, l3, _ = _timed(new_1s)
    scale = n_build / n_old_1s
    figures["build_1s_montecarlo_3"] = {"old_s_measured": wo, "old_draws_measured": n_old_1s,
                                        "old_s_scaled_to_build": wo * scale, "old_cpu_s_measured": co, "new_s": wn,
                                        "new_cpu_s": cn, "speedup": wo * scale / wn, "load": [l0, l1, l2, l3],
                                        "runs": n_build * len(mc)}
    rows.append((f"build {n_build} plants, montecarlo_3, 1s packed controllers: objects (scaled from {n_old_1s}) / arrays",
                 f"{wo * scale:.1f} s / {wn * 1e3:.1f} ms"))
    print(rows[-1], flush=True)

    # 2. scaling: a batch against its first runs alone
    pp = perturbed_plants(nom, targets, values[:n_batch], basis=basis)
    loop = perturbed_loop(pp, mrac_d, tracker, xs, us)

    # each run alone: its own one-run loop, built before the clock starts (as the batch's is)
    ones = [perturbed_loop(perturbed_plants(nom, targets, values[i:i + 1], basis=basis), mrac_d, tracker, xs, us)
            for i in range(n_alone)]

    def alone_cont():
        return [run_loop(one, ref.t) for one in ones]

    (wa, ca, la, alone), (wb, cb, lb, batch) = _alternating(
        [(lambda: None, lambda _: alone_cont()), (lambda: None, lambda _: run_loop(loop, ref.t))], rounds)
    wa, ca, wb, cb = wa / rounds, ca / rounds, wb / rounds, cb / rounds
    # the share of a run its thread spends holding the GIL (the Python around the compiled driver):
    # the same batch over two samples, one thread
    short = perturbed_loop(pp, mrac_d, tracker, as_signal("x_ref", ref.x_ref[:2], ref.t[:2], 2),
                           as_signal("u_ref", ref.u_ref[:2], ref.t[:2], 2))
    numba.set_num_threads(1)
    run_loop(short, ref.t[:2])
    _, c_short, _, _, _ = _timed(lambda: run_loop(short, ref.t[:2]))
    numba.set_num_threads(figures["numba_threads"])
    serial = (c_short / n_batch) / (cb / n_batch)
    steps_alone = float(np.mean([o.steps[0] for o in alone]))
    same = all(np.array_equal(o.mae[0], batch.mae[i]) for i, o in enumerate(alone))
    sc = ghx_case("no_disturbance", 1.5, preset)
    one_paper = build_loop([sc.plants["mrac_explicit_d"]], [sc.controllers["mrac_explicit_d"]], xs, us)
    run_loop(one_paper, ref.t)
    wp = min(_timed(lambda: run_loop(one_paper, ref.t))[0] for _ in range(3))
    per_a, per_b = wa / n_alone, wb / n_batch
    figures["continuous"] = {"alone_ms": per_a * 1e3, "alone_cpu_ms": ca / n_alone * 1e3, "alone_parallelism": ca / wa,
                             "batch": n_batch,
                             "batch_wall_s": wb, "batch_ms_per_trajectory": per_b * 1e3,
                             "batch_cpu_ms_per_trajectory": cb / n_batch * 1e3, "ratio_wall": per_b / per_a,
                             "ratio_cpu": (cb / n_batch) / (ca / n_alone), "parallelism": cb / wb,
                             "steps_alone_mean": steps_alone, "steps_batch_mean": float(batch.steps.mean()),
                             "paper_plant_alone_ms": wp * 1e3, "ratio_wall_vs_paper_plant": per_b / wp,
                             "batch_equals_alone": bool(same), "load_alone": la, "load_batch": lb,
                             "rounds": rounds, "python_share_of_a_run": serial,
                             "two_free_cores_ratio_amdahl": serial + (1 - serial) / 2}
    rows += [(f"continuous: alone ({n_alone} runs) / in a batch of {n_batch}, wall per trajectory",
              f"{per_a * 1e3:.2f} / {per_b * 1e3:.2f} ms"),
             ("  ratio (wall) / ratio (CPU) / CPU over wall alone / of the batch",
              f"{per_b / per_a:.2f} / {figures['continuous']['ratio_cpu']:.2f} / {ca / wa:.2f} / {cb / wb:.2f}")]
    print(rows[-2:], flush=True)

    act = ghx_actuators()
    t, xr, ur = (np.ascontiguousarray(a, dtype=float) for a in (ref.t, ref.x_ref, ref.u_ref))
    pla = perturbed_plant_arrays(pp, 1)

    def packed(rows_):
        """The runs ``rows_`` packed (before the clock starts: the loop mutates its buffers)."""
        ctl = {k: np.ascontiguousarray(a[rows_]) for k, a in perturbed_online(pp, mrac_d, tracker).items()}
        plant = {**pla, **{k: np.ascontiguousarray(pla[k][rows_]) for k in ("A", "B", "E", "D", "BrTh", "F")}}
        return ctl, plant, MetricAccumulator(ctl["B"].shape[0], 2)

    def sampled(job, threads):
        ctl, plant, acc = job
        b = ctl["B"].shape[0]
        run_arrays(ctl, plant, t, xr, ur, None, np.tile(xr[0], (b, 1)), None, act, acc, "u", 1e8, threads=threads)
        return acc.abs_sum.copy()

    (wa, ca, la, alone_s), (wb1, cb1, lb1, _), (wb, cb, lb, batch_s) = _alternating(
        [(lambda: [packed(slice(i, i + 1)) for i in range(n_alone)], lambda jobs: [sampled(j, 1) for j in jobs]),
         (lambda: packed(slice(0, n_batch)), lambda job: sampled(job, 1)),
         (lambda: packed(slice(0, n_batch)), lambda job: sampled(job, None))], rounds)
    wa, ca, wb1, cb1, wb, cb = (v / rounds for v in (wa, ca, wb1, cb1, wb, cb))
    same = all(np.array_equal(a[0], batch_s[i]) for i, a in enumerate(alone_s))
    per_a, per_b = wa / n_alone, wb / n_batch
    figures["sampled_1s"] = {"alone_ms": per_a * 1e3, "alone_cpu_ms": ca / n_alone * 1e3, "alone_parallelism": ca / wa,
                             "batch": n_batch, "batch_one_thread_cpu_ms_per_trajectory": cb1 / n_batch * 1e3,
                             "batch_one_thread_ms_per_trajectory": wb1 / n_batch * 1e3,
                             "batch_wall_s": wb, "batch_ms_per_trajectory": per_b * 1e3,
                             "batch_cpu_ms_per_trajectory": cb / n_batch * 1e3, "ratio_wall": per_b / per_a,
                             "ratio_wall_one_thread": (wb1 / n_batch) / per_a,
                             "ratio_cpu": (cb / n_batch) / (ca / n_alone), "parallelism": cb / wb,
                             "batch_equals_alone": bool(same), "load_alone": la, "load_batch_one_thread": lb1,
                             "load_batch": lb, "rounds": rounds}
    rows += [(f"1s sampled: alone / in a batch of {n_batch} (1 thread) / (threads), wall per trajectory",
              f"{per_a * 1e3:.2f} / {wb1 / n_batch * 1e3:.2f} / {per_b * 1e3:.2f} ms"),
             ("  ratio (wall) / ratio (CPU) / CPU over wall alone / of the batch",
              f"{per_b / per_a:.2f} / {figures['sampled_1s']['ratio_cpu']:.2f} / {ca / wa:.2f} / {cb / wb:.2f}")]
    figures["load_end"] = _load()
    width = max(len(r[0]) for r in rows)
    print("-" * (width + 30))
    for k, val in rows:
        print(f"{k:<{width}}  {val:>26}")
    print("-" * (width + 30))
    print(json.dumps(figures))
    _results.write("batch_quick" if q else "batch", figures, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
