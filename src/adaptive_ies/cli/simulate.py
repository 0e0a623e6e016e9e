"""``adaptive-ies simulate SCENARIO.toml --out DIR``: trajectories, metrics and a plot."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .args import input_file, output_dir


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` sub-command."""
    p = sub.add_parser("simulate", help="simulate a scenario file",
                       description="Simulate the scenario and write trajectories.csv, metrics.json and plot.png into DIR. "
                       "metrics.json flags a diverged run (diverged, divergence_time, cause) and holds the per-input "
                       "actuator metrics and the feasibility of the task; the exit status is 3 when the loop diverged.")
    p.add_argument("scenario", type=input_file(suffixes=(".toml",)), help="scenario TOML file (see examples/)")
    p.add_argument("--out", type=output_dir(), default="out/simulate", help="output folder (default out/simulate)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Simulate, then write the outputs atomically; exit status 3 when the loop diverged."""
    import sys

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import atomic_write, write_json
    from ..models.actuators import Actuators
    from ..simulation.run_report import (
        DIVERGED_EXIT_STATUS,
        actuator_block,
        diverged_line,
        feasibility_block,
        json_safe,
        run_status,
    )
    from ..simulation.simulate import simulate_batch
    from ..studies.scenario import load_scenario

    sc = load_scenario(args.scenario)
    ref = sc.reference
    kwargs = {"t": ref.t, "u_ref": ref.u_ref, "w": ref.w, "x0": sc.x0, "xm0": sc.xm0, "solver": sc.solver}
    if sc.has_state_reference:
        kwargs["x_ref"] = ref.x_ref
    act = sc.actuators
    applied = "none (no [actuators] table)"
    if act is not None:
        # the continuous simulator applies the magnitude limits; rate limits and lags need the sampled loop
        kwargs["actuators"] = Actuators(act.lower, act.upper, names=act.names)
        applied = "magnitude limits" + (" (rate limits and lags are not applied by the continuous simulator)"
                                        if act.has_rate_limit or act.has_lag else "")
    if sc.sampled is not None:
        # [one_step], [mpc_adaptive] or [governor]: a sampled-data controller at the reference's
        # samples, behind the whole actuator model (rate limits and lags too); the LQR beside it
        from ..online.sampled import simulate_sampled

        skw = {"x0": sc.x0, "actuators": act}
        res = simulate_sampled([sc.plant], [sc.sampled.make()], ref, **skw)
        lqr = sc.baseline if sc.baseline is not None else sc.controller
        base = simulate_sampled([sc.plant], [lqr], ref, **skw)
        applied = f"the whole actuator model, sampled every {sc.sampled.sample_time:g} s ({sc.sampled.kind})"
        name = sc.sampled.name
    else:
        res = simulate_batch([sc.plant], [sc.controller], **kwargs)
        base = simulate_batch([sc.plant], [sc.baseline], **kwargs) if sc.baseline is not None else None
        name = sc.controller.name
    result = res.runs[0]
    status = run_status(res.diverged[0], res.divergence_time[0], res.causes[0], result.extra)
    baseline = base.runs[0] if base is not None else None
    limits = act if act is not None else Actuators.unlimited(sc.plant.n_inputs)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = {
        "scenario": sc.name,
        "source": sc.source,
        "synthetic": sc.synthetic,
        "controller": name,
        "state_names": list(sc.plant.model.state_names),
        **status,
        "metrics": result.metrics.to_dict(baseline.metrics if baseline else None),
        "actuators": {"applied": applied,
                      **actuator_block(result.t, result.u, limits, "[actuators]" if act is not None else "none",
                                       result.input_names)},
    }
    if sc.has_state_reference:
        metrics["feasibility"] = feasibility_block(sc.plant, ref, limits)
    if baseline is not None:
        metrics["lqr_baseline"] = {**run_status(base.diverged[0], base.divergence_time[0], base.causes[0]),
                                   **baseline.metrics.to_dict()}
        metrics["normalised_by"] = "lqr_baseline (LQR alone on the same plant)"
    metrics = json_safe(metrics)
    n, m = result.x.shape[1], result.u.shape[1]
    fig, axes = plt.subplots(n + m, 1, sharex=True, figsize=(8, 2.2 * (n + m)), squeeze=False)
    axes = list(axes[:, 0])
    if baseline is not None:
        baseline.plot(axes[:n], label="LQR alone", show_target=False)
    result.plot(axes[:n], label=result.controller)
    result.plot_inputs(axes[n:], label=result.controller)
    title = sc.name + (" (synthetic data)" if sc.synthetic else "")
    fig.suptitle(title)
    fig.tight_layout()
    result.to_csv(out / "trajectories.csv")
    write_json(out / "metrics.json", metrics)
    atomic_write(out / "plot.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)
    m = result.metrics
    print(f"{sc.name}: {name}, MAE {', '.join(f'{v:.4g}' for v in m.mae)}, "
          f"CE {m.ce_l1:.4g}, CPU {m.cpu_s:.3g} s -> {out}")
    print(json.dumps(metrics["metrics"]))
    if status["diverged"]:
        hint = ("a smaller adaptation gain (gamma, q_lyap) or sigma > 0 under [controller]"
                if sc.sampled is None and sc.controller.settings is not None else "the plant and the LQR weights Q, R under [controller]")
        print(diverged_line("simulate", status, f"{hint}; trajectories.csv holds the run up to the divergence"),
              file=sys.stderr)
        return DIVERGED_EXIT_STATUS
    return 0
