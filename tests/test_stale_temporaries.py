"""A run killed mid-write leaves its temporary beside the output; the next run writing the same
output removes it, and never the temporary of a run still going."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from adaptive_ies.io import atomic_folder, write_text

CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from adaptive_ies.io import atomic_folder, atomic_write

    def fill(tmp):
        (tmp / "metrics.json").write_text("{}")
        Path(sys.argv[2]).write_text("ready")
        time.sleep(120)  # killed here

    if sys.argv[3] == "folder":
        atomic_folder(sys.argv[1], fill)
    else:
        def writer(p):
            Path(p).write_text("half")
            Path(sys.argv[2]).write_text("ready")
            time.sleep(120)
        atomic_write(sys.argv[1], writer)
""")


def _start(tmp_path, target, kind):
    flag = tmp_path / f"ready-{kind}"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(target), str(flag), kind])
    deadline = time.monotonic() + 60
    while not flag.exists():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    return proc


def _temporaries(folder, name):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}."))


def test_the_next_run_removes_a_killed_runs_temporary_folder_but_not_a_live_ones(tmp_path):
    out = tmp_path / "r"
    live = _start(tmp_path, out, "folder")
    try:
        (held,) = _temporaries(tmp_path, "r")
        assert len(held) == len(".r.") + 8
        # a run beside a live one leaves the live one's temporary alone
        atomic_folder(out, lambda d: (d / "a.txt").write_text("1"))
        assert _temporaries(tmp_path, "r") == [held] and (out / "a.txt").read_text() == "1"
    finally:
        os.kill(live.pid, signal.SIGKILL)
        live.wait(30)
    assert _temporaries(tmp_path, "r") == [held]  # what kill -9 leaves behind
    other = tmp_path / "rr"
    atomic_folder(other, lambda d: (d / "b.txt").write_text("2"))
    assert _temporaries(tmp_path, "r") == [held]  # another output's run does not touch it
    atomic_folder(out, lambda d: (d / "a.txt").write_text("3"))
    assert _temporaries(tmp_path, "r") == [] and (out / "a.txt").read_text() == "3"
    assert not (out / "metrics.json").exists()  # the killed run's half output never reached the folder


def test_the_next_write_of_a_file_removes_a_killed_writers_temporary(tmp_path):
    target = tmp_path / "metrics.json"
    proc = _start(tmp_path, target, "file")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(30)
    (left,) = _temporaries(tmp_path, "metrics.json")
    assert left.endswith(".json") and not target.exists()
    write_text(target, "{}")
    assert _temporaries(tmp_path, "metrics.json") == [] and target.read_text() == "{}"
