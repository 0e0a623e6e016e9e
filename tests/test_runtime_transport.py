"""The runtime's transport process (``adaptive_ies.runtime.iohost``): the plant's I/O in a child process.

Against a real asyncua plant server on 127.0.0.1 (in a thread of this process): what the child reads
is the simulator's own state, a write through it advances the lockstep plant with that command, a
child that dies is a lost link (and the next connect starts another), the run file the runtime read
wins over the child's early reading of it, the child ends when the runtime is killed (after waiting
for a restarted one that does not come), and a runtime restarted after a ``kill -9`` attaches to the
child its predecessor left, which ends with it.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from runtime_helpers import ServerThread, free_port, write_files  # noqa: E402

from adaptive_ies.runtime.adapter import PlantIOError  # noqa: E402
from adaptive_ies.runtime.config import load_run_config  # noqa: E402
from adaptive_ies.runtime.iohost import ORPHAN_GRACE_S, ProcessIO  # noqa: E402


def _ended(pid: int) -> bool:
    """True when process ``pid`` is gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_reads_and_writes_through_the_child_are_the_plant_servers(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=30)
    cfg = load_run_config(run_file, insecure=True)
    with ServerThread(plant_file) as server:
        sim = server.server.sim
        io = ProcessIO(run_file, insecure=True)
        try:
            io.bind(cfg)

            async def session() -> None:
                await io.connect()
                first = await io.read()
                np.testing.assert_array_equal(first.x, sim.measured)  # the simulator's own values, bit for bit
                assert first.good.all() and first.tick_ack == sim.tick == 0 and first.plant_time == sim.t
                u = np.array([0.55, 0.6])
                await io.write(u, 1)  # lockstep: the tick counter advances the plant one period
                for _ in range(500):
                    if sim.tick == 1:
                        break
                    await asyncio.sleep(0.01)
                second = await io.read()
                assert sim.tick == 1 and second.tick_ack == 1 and second.plant_time == sim.t
                np.testing.assert_array_equal(second.x, sim.measured)
                np.testing.assert_array_equal(second.u_applied, sim.u_applied)
                assert not np.array_equal(second.x, first.x)  # the plant moved
                # the child dies: a lost link; the next connect starts another child
                os.kill(io._proc.pid, signal.SIGKILL)
                with pytest.raises(PlantIOError, match="transport process"):
                    await io.read()
                assert not io.connected
                await io.connect()
                third = await io.read()
                assert third.tick_ack == 1
                np.testing.assert_array_equal(third.x, sim.measured)
                await io.close()

            asyncio.run(session())
        finally:
            io.terminate()


def test_the_run_file_the_runtime_read_wins_over_the_childs_early_reading(tmp_path):
    """The child opens a session early from the file it was given; the runtime's configuration
    (here another endpoint, as if the file had changed) is the one it connects to."""
    port_a, port_b = free_port(), free_port()
    plant_a, run_a = write_files(tmp_path / "a", port=port_a, n_samples=30)
    plant_b, run_b = write_files(tmp_path / "b", port=port_b, n_samples=30)
    with ServerThread(plant_a), ServerThread(plant_b) as server_b:
        io = ProcessIO(run_a, insecure=True)  # its early session: plant a
        try:
            io.bind(load_run_config(run_b, insecure=True))

            async def session() -> None:
                await io.connect()
                await io.write(np.array([0.5, 0.5]), 1)
                for _ in range(500):
                    if server_b.server.sim.tick == 1:
                        break
                    await asyncio.sleep(0.01)
                assert server_b.server.sim.tick == 1  # plant b advanced
                await io.close()

            asyncio.run(session())
        finally:
            io.terminate()


def test_no_server_is_a_plant_io_error_and_the_child_ends_with_the_runtime(tmp_path):
    _, run_file = write_files(tmp_path, port=free_port(), n_samples=30)  # nothing listens on the port
    script = f"""
import asyncio, sys
from adaptive_ies.runtime.adapter import PlantIOError
from adaptive_ies.runtime.config import load_run_config
from adaptive_ies.runtime.iohost import ProcessIO
io = ProcessIO({str(run_file)!r}, insecure=True, timeout=0.5)
io.bind(load_run_config({str(run_file)!r}, insecure=True))
try:
    asyncio.run(io.connect())
except PlantIOError as exc:
    print("refused", exc, flush=True)
print(io._proc.pid, flush=True)
sys.stdin.read()
"""
    proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("refused cannot connect to opc.tcp://127.0.0.1:")
        child = int(proc.stdout.readline())
        assert not _ended(child)
        proc.send_signal(signal.SIGKILL)  # the runtime is killed: its pipe to the child closes
        proc.wait()
        deadline = time.monotonic() + ORPHAN_GRACE_S + 20  # it waits for a restarted runtime first
        while not _ended(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _ended(child)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_child_starts_without_a_run_file_it_can_read(tmp_path):
    """An unreadable run file (the runtime reports it itself) leaves the child waiting for the runtime's
    configuration, not failing."""
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=30)
    cfg = load_run_config(run_file, insecure=True)
    with ServerThread(plant_file) as server:
        io = ProcessIO(Path(tmp_path / "missing.toml"), insecure=True)
        try:
            io.bind(cfg)

            async def session() -> None:
                await io.connect()
                reading = await io.read()
                np.testing.assert_array_equal(reading.x, server.server.sim.measured)
                await io.close()

            asyncio.run(session())
        finally:
            io.terminate()


def _transports(run_file: Path) -> list[int]:
    """The transport processes serving ``run_file`` (from ``/proc``)."""
    out = []
    for entry in Path("/proc").iterdir():
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"adaptive_ies.runtime.iohost" in argv and str(run_file).encode() in argv and not _ended(int(entry.name)):
            out.append(int(entry.name))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the waiting transport listens in Linux's abstract namespace")
def test_a_runtime_restarted_after_kill_9_attaches_to_the_transport_its_predecessor_left(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=60)
    log = tmp_path / "out" / "run.jsonl"
    cmd = [sys.executable, "-m", "adaptive_ies", "run", str(run_file), "--insecure", "--duration"]
    with ServerThread(plant_file):
        first = subprocess.Popen(cmd + ["1e9"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and (not log.exists() or log.read_text().count('"resume"') < 3):
                time.sleep(0.05)
            child = _transports(run_file)
            assert len(child) == 1, child
        finally:
            first.send_signal(signal.SIGKILL)
            first.wait()
        assert not _ended(child[0])  # waiting, session open
        second = subprocess.run(cmd + ["40"], capture_output=True, text=True, timeout=300)
        assert second.returncode == 0, second.stderr[-2000:]
        deadline = time.monotonic() + ORPHAN_GRACE_S / 4  # quit: it ends with the runtime, not after waiting
        while not _ended(child[0]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _ended(child[0]) and _transports(run_file) == []
    records = [json.loads(line) for line in log.read_text().splitlines()]
    phases = [r["startup"] for r in records if r.get("event") == "connected"]
    assert len(phases) == 2 and {"transport_imported", "transport_opened"} <= set(phases[0])
    assert {k for k in phases[1] if k.startswith("transport_")} == {"transport_attached"}
    assert 0 < phases[1]["transport_attached"] < phases[1]["connected"]
    ticks = [r["tick"] for r in records if "event" not in r]
    assert ticks == list(range(len(ticks))) and ticks[-1] == 40  # resumed where the log ended, none twice
