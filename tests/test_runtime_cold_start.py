"""A cold restart of the runtime imports only what its tick needs.

``adaptive-ies run`` after a ``kill -9`` is a new process: every module it imports delays its first
tick while the plant holds the last command. With the package's names imported on first use
(:mod:`adaptive_ies._lazy`) a restart imports neither the MPC (osqp, its jinja2 code generation,
scipy.sparse), nor the optimisers, the plotting or data-frame stacks, the studies or the other
sub-commands (docs/runtime.md, "Resume after kill -9"). scipy.linalg (and numpy.f2py through scipy's
array-API layer) is still imported, by numba itself: loading any compiled function loads numba's
CPU target, whose ``numba.np.arraymath`` checks for BLAS with ``import scipy.linalg.cython_blas``.
asyncua is not imported by the runtime's process at all: its transport process
(:mod:`adaptive_ies.runtime.iohost`, started first) imports it and opens the session meanwhile.
The import set is read from ``python -X importtime`` of the real command (the flag is the runtime
process's own: the transport process is another interpreter).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from runtime_helpers import ServerThread, free_port, write_files  # noqa: E402

#: What a restart must not import: (module prefix, why it was there).
HEAVY = {
    "scipy.sparse": "the MPC and the optimal-control baselines",
    "scipy.optimize": "identification and the optimal baseline",
    "scipy.integrate": "the L1 design condition",
    "osqp": "the MPC baseline",
    "matplotlib": "the figures",
    "pandas": "the data frames",
    "jinja2": "osqp's code generation",
    "markupsafe": "jinja2's",
    "adaptive_ies.control.mpc": "the MPC baseline",
    "adaptive_ies.studies.study": "the studies",
    "adaptive_ies.studies.deploy": "the deployment study",
    "adaptive_ies.cli.reproduce": "another sub-command",
}


def _imported(stderr: str) -> set[str]:
    """The modules a ``-X importtime`` run imported."""
    return {m.group(1) for m in re.finditer(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)\s*$", stderr, re.M)}


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY))


def test_a_cold_restart_imports_none_of_the_heavy_modules(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=60)
    runs = []
    with ServerThread(plant_file):
        for duration in ("3", "6"):  # a first start, then the restart from its checkpoint
            proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "adaptive_ies", "run", str(run_file),
                                   "--insecure", "--duration", duration], capture_output=True, text=True, timeout=600)
            assert proc.returncode == 0, proc.stderr[-2000:]
            runs.append(_imported(proc.stderr))
    first, restart = runs
    # the reading sees a whole import tree (numba's own import of scipy.linalg included) and would see
    # a heavy module: the package's eager namespace of before imported the MPC with every command
    assert {"scipy.linalg", "adaptive_ies.online.kernel", "adaptive_ies.runtime.iohost"} <= first
    eager = subprocess.run([sys.executable, "-X", "importtime", "-c", "import adaptive_ies.control.mpc"],
                           capture_output=True, text=True, timeout=300)
    assert {"osqp", "jinja2", "scipy.sparse", "adaptive_ies.control.mpc"} <= set(_heavy(_imported(eager.stderr)))
    events = [r for r in map(json.loads, (tmp_path / "out" / "run.jsonl").read_text().splitlines()) if "event" in r]
    assert [e["resumed"] for e in events if e["event"] == "start"] == [False, True]
    phases = [e["startup"] for e in events if e["event"] == "connected"]
    chain = ["entered", "imported", "configured", "built", "connected"]  # the runtime's, one after the other
    assert len(phases) == 2 and all(set(p) == {*chain, "transport_imported", "transport_opened"} for p in phases)
    for p in phases:  # the transport process's own two, meanwhile: done before the session is used
        assert [p[k] for k in chain] == sorted(p[k] for k in chain)
        assert 0 < p["transport_imported"] < p["transport_opened"] < p["connected"]
    assert "adaptive_ies.runtime.loop" in restart
    # the OPC UA stack is the transport process's: the runtime's own process never imports it
    assert not any(m == "asyncua" or m.startswith("asyncua.") for m in first | restart)
    assert _heavy(restart) == [], {m: HEAVY[next(h for h in HEAVY if m == h or m.startswith(h + "."))]
                                   for m in _heavy(restart)}
