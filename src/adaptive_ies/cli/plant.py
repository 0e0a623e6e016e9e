"""``adaptive-ies plant serve PLANT.toml``: a real OPC UA server simulating a scenario's plant."""

from __future__ import annotations

import argparse
import sys

from . import args as A


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``plant`` sub-command (``plant serve``)."""
    p = subparsers.add_parser("plant", help="serve a simulated plant over OPC UA",
                              description="The plant side of a live run (see docs/runtime.md).")
    sub = p.add_subparsers(dest="plant_command", metavar="ACTION", parser_class=type(p))
    s = sub.add_parser("serve", help="an OPC UA server simulating the plant of PLANT.toml",
                       description="Serve the plant of a scenario file (its [server] table: endpoint, period, speed, "
                       "noise, security) over OPC UA: a Double per measured state and exogenous input, a writable "
                       "<input>_cmd per command, the applied inputs, PlantTime, Tick/TickAck and Status under one "
                       "object. Security: Basic256Sha256 SignAndEncrypt, certificates and a user/password; no "
                       "security only with --insecure and on a loopback address.")
    s.add_argument("plant", metavar="PLANT.toml", type=A.input_file(suffixes=(".toml",)),
                   help="plant file (a scenario with a [server] table)")
    s.add_argument("--endpoint", metavar="URL", type=A.name(pattern=r"opc\.tcp://[^\s]+"),
                   help="opc.tcp://host:port/path (overrides server.endpoint)")
    s.add_argument("--speed", type=A.real(0.0, 1e6, strict_min=True), metavar="S",
                   help="times real time (overrides server.speed)")
    s.add_argument("--lockstep", action="store_true", help="advance one period per Tick write (deterministic runs)")
    s.add_argument("--insecure", action="store_true", help="no security (loopback addresses only)")
    s.add_argument("--duration", type=A.real(0.0, 1e9, strict_min=True), metavar="SECONDS",
                   help="stop after this many wall seconds")
    s.set_defaults(func=run)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def require_plant_extra() -> None:
    """One clear line when the [plant] extra is not installed."""
    from ..exceptions import ValidationError

    import importlib.util

    for name in ("aiohttp", "asyncua"):  # found, not imported: each is imported where it is first used
        if importlib.util.find_spec(name) is None:
            raise ValidationError(f"the live runtime needs the [plant] extra ({name} is missing): "
                                  "pip install 'adaptive-ies[plant]'")


def run(args: argparse.Namespace) -> int:
    """Load the plant file (all checks first), then serve until interrupted or --duration."""
    import asyncio
    import logging

    from ..exceptions import ValidationError

    require_plant_extra()
    from ..runtime.config import load_plant_config
    from ..runtime.plant import serve_plant

    if args.speed is not None and not args.speed > 0:
        raise ValidationError(f"--speed must be > 0, got {args.speed}")
    if args.duration is not None and not args.duration > 0:
        raise ValidationError(f"--duration must be > 0 seconds, got {args.duration}")
    cfg = load_plant_config(args.plant, endpoint=args.endpoint, speed=args.speed, insecure=args.insecure)
    if cfg.security.secure:
        cfg.security.password()  # a missing password fails here, with one line
    logging.getLogger("asyncua").setLevel(logging.ERROR)

    def ready(server: object) -> None:
        print(f"plant: serving {cfg.scenario.name} at {cfg.endpoint} "
              f"({'lockstep' if args.lockstep else f'speed {cfg.speed:g}'}, "
              f"{'no security' if not cfg.security.secure else 'Basic256Sha256 SignAndEncrypt'})",
              file=sys.stderr, flush=True)

    asyncio.run(serve_plant(cfg, lockstep=args.lockstep, duration=args.duration, ready=ready))
    return 0
