"""The soak's tick cost and missed deadlines, A/B: this tree against another copy of the package.

Run: ``python benchmarks/bench_runtime_soak.py --plant-seconds 20000 --speed 200 --src-b OLD/src
--label-b COMMIT``. Each variant runs the soak of ``benchmarks/soak_runtime.py`` (plant server and
runtime as two processes over OPC UA on loopback, faults injected, the server stopped for ten periods
and killed and restarted mid-run) with ``PYTHONPATH`` pointing at its ``src``, one after the other on
the same machine. Figures per variant (``steady_*``: the same over the first quarter, before the
server is first stopped, where no outage shortens the ticks): the share of periods missed (skipped because the previous
tick ran past its deadline), the whole tick's p50/p99 (read, both controller steps, the log record
made durable, the checkpoint, the command write), the lateness p50/p99, and the soak's checks
(exit status, torn or duplicated records, every tick accounted for). Then, for this tree only, the
tick without OPC UA: the runtime in this process against a transport that answers at once, for
``--fake-ticks`` periods at the same speed, once per ``[files] sync`` mode (the tick's own work: the
controller steps, the record, the journal's flush), and what one flush to this disk costs (an
appended record's fdatasync; an atomic checkpoint's fsync and rename). The last line printed is one JSON object, also
written to ``benchmarks/results/runtime_soak.json`` (with ``--skip-soak``, the run without OPC UA
alone, to ``runtime_tick.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _results  # noqa: E402
import soak_runtime  # noqa: E402

KEYS = ("exit_status", "tick_records", "missed_deadlines", "torn_last_line", "duplicated_ticks", "ticks_accounted",
        "late_p50_ms", "late_p99_ms", "compute_p50_ms", "compute_p99_ms", "tick_p50_ms", "tick_p99_ms", "wall_s",
        "restart_took_wall_s", "steady_periods", "steady_ticks", "steady_missed_share", "steady_tick_p50_ms",
        "steady_tick_p99_ms")


def _variant(src: Path, plant_seconds: float, speed: float) -> dict:
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(src)
    try:
        with tempfile.TemporaryDirectory(prefix="aies-soak-") as folder:
            res = soak_runtime.soak(Path(folder), plant_seconds, speed)
            log_mb = (Path(folder) / "run.jsonl").stat().st_size / 1e6
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old
    out = {k: res[k] for k in KEYS}
    periods = res["tick_records"] + res["missed_deadlines"]
    out["missed_share"] = round(res["missed_deadlines"] / periods, 4) if periods else None
    out["log_mb"] = round(log_mb, 1)
    return out


class _AtOnce:
    """A transport that answers at once: a fixed good reading, writes taken."""

    connected = True

    def __init__(self) -> None:
        self.t = 0.0

    async def connect(self) -> None:
        pass

    async def close(self) -> None:
        pass

    async def read(self):
        import numpy as np

        from adaptive_ies.runtime.adapter import Reading

        self.t += 1.0
        return Reading(x=np.array([0.4, 150.0]), good=np.ones(2, bool), age=np.zeros(2), w=np.zeros(0),
                       u_applied=np.array([0.5, 0.5]), plant_time=self.t, tick_ack=0)

    async def write(self, u_cmd, tick) -> None:
        pass


def _flush_cost(rounds: int = 200) -> dict:
    """What one flush to the disk costs here [ms]: an appended record's fdatasync, and an atomic
    checkpoint (temporary file, fsync, rename), p50 and p99, in a folder beside this script."""
    import numpy as np

    from adaptive_ies.runtime.journal import write_durable_json

    out = {}
    with tempfile.TemporaryDirectory(prefix=".aies-flush-", dir=HERE) as folder:
        fd = os.open(Path(folder) / "log", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        times = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            os.write(fd, b"x" * 3300 + b"\n")
            (getattr(os, "fdatasync", None) or os.fsync)(fd)
            times.append((time.perf_counter() - t0) * 1e3)
        os.close(fd)
        out["append_fdatasync_p50_ms"], out["append_fdatasync_p99_ms"] = np.percentile(times, [50, 99]).tolist()
        times = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            write_durable_json(Path(folder) / "checkpoint.json", {"x": "y" * 4000})
            times.append((time.perf_counter() - t0) * 1e3)
        out["atomic_checkpoint_p50_ms"], out["atomic_checkpoint_p99_ms"] = np.percentile(times, [50, 99]).tolist()
    return out


def _fake_transport(ticks: int, speed: float, sync: str) -> dict:
    """The tick's cost without OPC UA (this tree, in this process)."""
    import asyncio
    import dataclasses

    from adaptive_ies.runtime.config import load_run_config
    from adaptive_ies.runtime.loop import Runtime

    with tempfile.TemporaryDirectory(prefix="aies-tick-") as folder:
        url = "opc.tcp://127.0.0.1:4840/adaptive-ies/"
        (Path(folder) / "plant.toml").write_text(soak_runtime.PLANT.format(url=url, speed=speed, inject=""),
                                                 encoding="utf-8")
        (Path(folder) / "run.toml").write_text(soak_runtime.RUN.format(url=url, speed=speed), encoding="utf-8")
        cfg = dataclasses.replace(load_run_config(Path(folder) / "run.toml", insecure=True), sync=sync)
        rt = Runtime(cfg, io=_AtOnce())
        asyncio.run(rt.run(ticks - 1.0, resume=False))
    j = rt.jitter()
    return {"tick_p50_ms": j["tick_p50_ms"], "tick_p99_ms": j["tick_p99_ms"], "late_p99_ms": j["late_p99_ms"],
            "missed_share": round(rt.missed / rt.tick, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant-seconds", type=float, default=20000.0)
    ap.add_argument("--speed", type=float, default=200.0)
    ap.add_argument("--src-b", type=Path, default=None, help="another copy of the package's src folder (B)")
    ap.add_argument("--label-b", default="B", help="what B is, for the figures (e.g. its commit)")
    ap.add_argument("--fake-ticks", type=int, default=2000, help="periods of the run without OPC UA (0: none)")
    ap.add_argument("--skip-soak", action="store_true", help="only the run without OPC UA")
    _results.add_arguments(ap)
    opts = ap.parse_args()
    variants = {"A": HERE.parent / "src"}
    if opts.src_b is not None:
        variants[f"B ({opts.label_b})"] = opts.src_b.resolve()
    summary = {}
    for name, src in ({} if opts.skip_soak else variants).items():
        summary[name] = _variant(src, opts.plant_seconds, opts.speed)
        print(name, json.dumps(summary[name]), flush=True)
    if opts.fake_ticks:
        summary["disk"] = _flush_cost()
        print("disk", json.dumps(summary["disk"]), flush=True)
    for sync in ("overlapped", "before_command") if opts.fake_ticks else ():
        summary[f"A without OPC UA, sync {sync}"] = _fake_transport(opts.fake_ticks, opts.speed, sync)
        print(sync, json.dumps(summary[f"A without OPC UA, sync {sync}"]), flush=True)
    print(json.dumps(summary))
    recorded = argparse.Namespace(**{**vars(opts), "src_b": None if opts.src_b is None else "given"})  # no paths
    _results.write("runtime_tick" if opts.skip_soak else "runtime_soak", summary, recorded)


if __name__ == "__main__":
    main()
