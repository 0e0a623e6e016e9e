"""A cold restart of the runtime imports only what its tick needs.

``adaptive-ies run`` after a ``kill -9`` is a new process: every module it imports delays its first
tick while the plant holds the last command. With the package's names imported on first use
(:mod:`adaptive_ies._lazy`) a restart imports neither the MPC (osqp, its jinja2 code generation,
scipy.sparse), nor the optimisers, the plotting or data-frame stacks, the studies or the other
sub-commands (docs/runtime.md, "Resume after kill -9"). Nor numba before its first tick: the
package's compiled functions are made when numba is first needed (:func:`adaptive_ies._lazy.load_numba`),
the first ticks run the step's source interpreted, and numba is imported by the thread that loads
the compiled step after the first tick. Nor, resumed, scipy.linalg: the designs' Riccati and
Lyapunov solves come from the checkpoint (:func:`adaptive_ies._lazy.solve`); a first start solves
them with it.
asyncua is not imported by the runtime's process at all: its transport process
(:mod:`adaptive_ies.runtime.iohost`, started first) imports it and opens the session meanwhile.
The import set is read from ``python -X importtime`` of the real command (the flag is the runtime
process's own: the transport process is another interpreter), and the modules loaded when the
first tick is done from ``sys.modules`` at the runtime's ``run: first tick`` line (printed before
the compiled step's thread starts; ``-X importtime`` does not list a module imported as
``from package import module``).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap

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


#: What a restart must not have imported when its first tick is done: (module prefix, why it was there).
NOT_BEFORE_FIRST_TICK = {
    "numba": "the compiled functions' decorators (numba is loaded for the compiled step, after the first tick)",
    "llvmlite": "numba's",
}
#: ... and what a resumed one must not have imported either.
NOT_ON_RESUME = {"scipy.linalg": "the designs' Riccati and Lyapunov solves (taken from the checkpoint)"}

#: ``adaptive-ies`` that writes ``sorted(sys.modules)`` to the file given first when the runtime prints
#: ``run: first tick`` on stderr.
AT_FIRST_TICK = textwrap.dedent('''
    import json, sys

    out = sys.argv.pop(1)

    class Stderr:
        def __init__(self, stream):
            self.stream = stream

        def write(self, text):
            if text.startswith("run: first tick"):
                with open(out, "w", encoding="utf-8") as f:
                    json.dump(sorted(sys.modules), f)
            return self.stream.write(text)

        def __getattr__(self, name):
            return getattr(self.stream, name)

    sys.stderr = Stderr(sys.stderr)
    sys.argv[0] = "adaptive-ies"
    from adaptive_ies.cli import entry

    entry()
''')


def _imported(stderr: str) -> set[str]:
    """The modules a ``-X importtime`` run imported."""
    return {m.group(1) for m in re.finditer(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)\s*$", stderr, re.M)}


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY))


def test_a_cold_restart_imports_none_of_the_heavy_modules(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=60)
    runs = []
    with ServerThread(plant_file):
        for i, duration in enumerate(("3", "6")):  # a first start, then the restart from its checkpoint
            proc = subprocess.run([sys.executable, "-X", "importtime", "-c", AT_FIRST_TICK, str(tmp_path / f"m{i}.json"),
                                   "run", str(run_file), "--insecure", "--duration", duration],
                                  capture_output=True, text=True, timeout=600)
            assert proc.returncode == 0, proc.stderr[-2000:]
            runs.append(_imported(proc.stderr))
    first, restart = runs
    at_first_tick = [set(json.loads((tmp_path / f"m{i}.json").read_text(encoding="utf-8"))) for i in range(2)]
    # the reading sees a whole import tree (numba, imported by the compiled step's thread, included) and
    # would see a heavy module: the package's eager namespace of before imported the MPC with every command
    assert {"numba", "scipy.linalg", "adaptive_ies.online.kernel", "adaptive_ies.runtime.iohost"} <= first
    # at the first tick (of both starts): the package and the interpreted step, and no numba (which every
    # compiled function's decorator imported with its module before adaptive_ies._lazy.njit); the first
    # start solved its designs with scipy.linalg, the restart took the solves from the checkpoint
    for mods, refused in zip(at_first_tick, (NOT_BEFORE_FIRST_TICK, {**NOT_BEFORE_FIRST_TICK, **NOT_ON_RESUME})):
        assert {"adaptive_ies.online.kernel", "adaptive_ies.online.interpreted", "adaptive_ies.runtime.loop"} <= mods
        early = sorted(m for m in mods if any(m == h or m.startswith(h + ".") for h in refused))
        assert early == [], early[:20]
    assert "scipy.linalg" in at_first_tick[0]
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
