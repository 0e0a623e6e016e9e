"""``adaptive-ies export-fmu SCENARIO.toml --out controller.fmu``: the scenario's sampled MRAC as an FMI 2.0 FMU."""

from __future__ import annotations

import argparse

from .args import input_file, name, output_file, real


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``export-fmu`` sub-command."""
    p = sub.add_parser("export-fmu", help="export the scenario's sampled MRAC (or L1) as an FMI 2.0 co-simulation FMU (C code)",
                       description="Generate C code for the scenario's sampled direct MRAC or L1 augmentation (its matrices, gains and "
                       "initial estimates as parameters, fixed sizes), compile it for linux64 with the system C "
                       "compiler and write an FMI 2.0 co-simulation FMU with its sources. The importer needs no "
                       "Python. See docs/fmu.md.")
    p.add_argument("scenario", type=input_file(suffixes=(".toml",)), help="scenario TOML file (see examples/)")
    p.add_argument("--out", type=output_file(), default="controller.fmu", help="the FMU to write (default controller.fmu)")
    p.add_argument("--sample-period", type=real(0.0, 86400.0, strict_min=True), default=None,
                   help="communication step the law is designed for [s] (default: the scenario reference's sample "
                   "spacing when uniform, else 1)")
    p.add_argument("--rtol", type=real(0.0, 0.1, strict_min=True, strict_max=True), default=1e-8,
                   help="relative tolerance of the reference model's integration between calls (default 1e-8, the "
                   "online controller's)")
    p.add_argument("--identifier", type=name(64, r"[A-Za-z_][A-Za-z0-9_]*"), default="adaptive_ies_mrac", help="FMI model identifier (a C identifier)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export the FMU; prints its path, size and variables."""
    import numpy as np

    from ..exceptions import ValidationError
    from ..fmu import export_fmu, sampled_law, variables
    from ..studies.scenario import load_scenario

    sc = load_scenario(args.scenario)
    period = args.sample_period
    if period is None:
        dt = np.diff(sc.reference.t)
        period = float(dt[0]) if dt.size and np.allclose(dt, dt[0], rtol=1e-9, atol=0.0) else 1.0
    if not (np.isfinite(period) and period > 0):
        raise ValidationError(f"--sample-period: expected a number > 0 [s], got {args.sample_period}")
    nom = sc.nominal
    law = sampled_law(sc.controller, rtol=args.rtol, x_r0=sc.xm0, state_names=nom.state_names, input_names=nom.input_names,
                      state_units=getattr(nom, "state_units", ()) or (), input_units=getattr(nom, "input_units", ()) or (),
                      exogenous=tuple(nom.exogenous))
    path = export_fmu(law, args.out, sample_period=period, identifier=args.identifier, description=sc.name)
    vs = variables(law, period)
    count = {c: sum(v["causality"] == c for v in vs) for c in ("input", "output", "local", "parameter")}
    print(f"wrote {path} ({path.stat().st_size} bytes): {law.name}, sample period {period:g} s, "
          f"{count['input']} inputs, {count['output']} outputs, {count['local']} locals, {count['parameter']} parameters")
    return 0
