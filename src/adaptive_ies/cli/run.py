"""``adaptive-ies run RUN.toml``: the controller on a live plant (OPC UA runtime with dashboard)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from . import args as A


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``run`` sub-command."""
    p = subparsers.add_parser("run", help="run the controller on a live plant over OPC UA",
                              description="Tick the online controller against the plant of RUN.toml: read every "
                              "measurement in one request, refuse bad, stale or non-finite values, step the "
                              "controller, log one JSON line per tick (fsync'd), write the checkpoint atomically and "
                              "the commands. Resumes from the checkpoint after a crash. See docs/runtime.md.")
    p.add_argument("run_file", metavar="RUN.toml", type=A.input_file(suffixes=(".toml",)),
                   help="run file (endpoint, nodes, controller, reference, files)")
    p.add_argument("--duration", type=A.real(0.0, 1e12, strict_min=True), metavar="SECONDS",
                   help="stop after this many seconds of plant time (from the run's start), exit status 0")
    p.add_argument("--insecure", action="store_true", help="no security (loopback addresses only)")
    p.add_argument("--fresh", action="store_true", help="ignore the checkpoint and start afresh")
    p.add_argument("--standby", action="store_true",
                   help="start everything, connect, then wait until the runtime running on the same files ends "
                   "(a kill -9 included) and take over from its last record at once")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load the run file (all checks first), then run until --duration or an interrupt."""
    from ..exceptions import ValidationError
    from .plant import require_plant_extra

    require_plant_extra()
    from ..runtime.journal import since_process_start  # light: before the heavy imports

    startup = {"entered": since_process_start()}  # the phases of a (re)start, logged when it has connected
    if args.standby and args.fresh:
        raise ValidationError("--standby takes over a running runtime's files; it cannot start afresh (--fresh)")
    from ..runtime.iohost import ProcessIO

    # first: the transport process imports asyncua and opens the session while this one imports numba
    io = ProcessIO(args.run_file, args.insecure)
    try:
        return _run(args, io, startup)
    finally:
        io.terminate()


def _run(args: argparse.Namespace, io: Any, startup: dict[str, float | None]) -> int:
    """:func:`run` once the transport process is started."""
    import asyncio
    import logging

    from ..exceptions import ValidationError
    from ..runtime.config import load_run_config
    from ..runtime.journal import since_process_start
    from ..runtime.loop import Runtime, run_runtime

    startup["imported"] = since_process_start()

    if args.duration is not None and not args.duration > 0:
        raise ValidationError(f"--duration must be > 0 seconds, got {args.duration}")
    cfg = load_run_config(args.run_file, insecure=args.insecure, resume=not args.fresh)
    startup["configured"] = since_process_start()
    for sec in (cfg.security, cfg.control_security):
        if sec is not None and sec.secure:
            sec.password()
    if cfg.dashboard and cfg.token() is None:
        print("run: no dashboard token configured (dashboard.token_env / token_file): the page is read-only",
              file=sys.stderr)
    logging.getLogger("asyncua").setLevel(logging.CRITICAL)
    io.bind(cfg)
    # a (re)start ticks first with the interpreted step and loads the compiled one after its first tick;
    # a standby has the time to load it before it waits
    rt = Runtime(cfg, io, interpreted_start=not args.standby)
    if args.standby:  # checked now, loaded again (newer) when the lock is free
        doc = rt.newest_checkpoint()
        if doc is not None:
            rt.load_checkpoint(doc)
    else:
        rt.prepare_resume(not args.fresh)  # a corrupt checkpoint or one of another design fails here, before any I/O
        startup["built"] = since_process_start()  # the controllers (the interpreted step) and the checkpoint
        rt.startup = {k: round(v, 4) for k, v in startup.items() if v is not None}

    async def main() -> int:
        code = await run_runtime(cfg, args.duration, resume=not args.fresh, runtime=rt, standby=args.standby,
                                 announce=lambda what, where: print(f"run: {what} at {where}", file=sys.stderr,
                                                                    flush=True))
        j = rt.jitter()
        print(f"run: {rt.tick} ticks, lateness p50 {j['late_p50_ms']:.2f} ms p99 {j['late_p99_ms']:.2f} ms, tick "
              f"p50 {j['tick_p50_ms']:.2f} ms p99 {j['tick_p99_ms']:.2f} ms, {j['missed']} missed", file=sys.stderr)
        return code

    return asyncio.run(main())
