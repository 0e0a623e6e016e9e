"""The interpreted step (``adaptive_ies.online.interpreted``): the compiled step's own source, run by
the interpreter, for a restarted runtime's first ticks.

The oracle is the compiled step (numba's machine code of the same source): both run from the same
state on the same inputs, with faults, stale and missing measurements and a supervisor among them,
and must agree to rounding; a controller switched to the compiled step mid-run
(:meth:`OnlineController.compile`) must go on as one that was compiled from the start. And a
controller built interpreted has not made numba load anything.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from adaptive_ies.online.controller import OnlineController
from adaptive_ies.online.supervisor import SupervisorSettings

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from runtime_helpers import free_port, write_files  # noqa: E402

from adaptive_ies.runtime.config import load_run_config  # noqa: E402
from adaptive_ies.runtime.loop import fault_settings  # noqa: E402


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """The runtime tests' run file: the GHX's MRAC (explicit d)."""
    return write_files(tmp_path_factory.mktemp("interpreted"), port=free_port(), n_samples=30)[1]


@pytest.fixture(scope="module")
def config(run_file):
    return load_run_config(run_file, insecure=True)


def _controller(config, engine: str, supervisor: bool = False) -> OnlineController:
    sup = SupervisorSettings(max_error=[1.0, 5.0]) if supervisor else None
    return OnlineController(config.scenario.controller, fault_settings(config), engine=engine, supervisor=sup)


def _inputs(k: int, rng: np.random.Generator) -> tuple:
    """Tick ``k``'s measurement (sometimes missing, stale, out of range or non-finite) and reference."""
    xr = np.array([0.4 + 0.05 * np.sin(0.05 * k), 150.0 + 20.0 * np.cos(0.03 * k)])
    ur = np.array([0.598, 0.714])
    x = xr + rng.normal(0.0, [0.02, 3.0])
    t_meas = None
    if k % 37 == 5:
        x = None
    elif k % 41 == 7:
        t_meas = k - 3.0  # stale
    elif k % 43 == 9:
        x = np.array([np.nan, 150.0])
    elif k % 47 == 11:
        x = np.array([9.0, 150.0])  # out of range
    return x, xr, ur, t_meas


def _run(ctl: OnlineController, steps: int, switch_at: int | None = None) -> list[np.ndarray]:
    rng = np.random.default_rng(23)
    out = []
    for k in range(steps):
        if k == switch_at:
            ctl.compile()
        x, xr, ur, t_meas = _inputs(k, rng)
        u = ctl.step(float(k), x, xr, ur, t_meas=t_meas, u_applied=np.array([0.6, 0.7]) if k % 5 else None)
        out.append(np.concatenate([u, ctl.theta.reshape(-1), ctl.x_r, [float(ctl.frozen)]]))
    return out


@pytest.mark.parametrize("supervisor", [False, True])
def test_the_interpreted_step_equals_the_compiled_one(config, supervisor):
    compiled, interpreted = _controller(config, "auto", supervisor), _controller(config, "interpreted", supervisor)
    assert compiled.engine == "numba" and interpreted.engine == "interpreted"
    a, b = _run(compiled, 300), _run(interpreted, 300)
    assert interpreted.engine == "interpreted"  # it never switched by itself
    scale = np.maximum(1.0, np.abs(np.array(a)))
    assert np.max(np.abs(np.array(a) - np.array(b)) / scale) <= 1e-12
    assert compiled.faults == interpreted.faults and sum(compiled.faults.values()) > 0  # the faulty ticks were seen
    np.testing.assert_array_equal(np.isnan(compiled._B), np.isnan(interpreted._B))
    np.testing.assert_allclose(np.nan_to_num(interpreted._B), np.nan_to_num(compiled._B), rtol=1e-12, atol=1e-12)
    if supervisor:  # the safe set was left (a trip), at the same call
        assert compiled.supervisor.tripped and compiled.supervisor.events == interpreted.supervisor.events


def test_switching_to_the_compiled_step_mid_run_goes_on_as_the_compiled_run(config):
    reference = _run(_controller(config, "auto"), 200)
    switched = _controller(config, "interpreted")
    got = _run(switched, 200, switch_at=3)
    assert switched.engine == "numba"
    assert np.max(np.abs(np.array(got) - np.array(reference)) / np.maximum(1.0, np.abs(np.array(reference)))) <= 1e-12


@pytest.mark.parametrize("supervisor", [False, True])
def test_an_interpreted_controller_loads_no_compiled_code(run_file, supervisor):
    """numba's CPU target (its lowering modules, imported when a process first loads or compiles a
    function) is not built by an interpreted controller, its supervisor's check included, and is by
    its switch to the compiled step."""
    script = """
import sys
import numpy as np
from adaptive_ies.online.controller import OnlineController
from adaptive_ies.online.supervisor import SupervisorSettings
from adaptive_ies.runtime.config import load_run_config
cfg = load_run_config(sys.argv[1], insecure=True)
sup = SupervisorSettings(max_error=[1.0, 5.0]) if sys.argv[2] == "1" else None
ctl = OnlineController(cfg.scenario.controller, engine="interpreted", supervisor=sup)
for k in range(3):
    ctl.step(float(k), np.array([0.4, 150.0]), np.array([0.4, 150.0]), np.array([0.598, 0.714]))
checked = "_supervisor_slots" in ctl.__dict__
print("before", "numba.np.npyimpl" in sys.modules, checked)
ctl.compile()
print("after", ctl.engine, "numba.np.npyimpl" in sys.modules)
"""
    proc = subprocess.run([sys.executable, "-c", script, str(run_file), str(int(supervisor))], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["before", "False", str(supervisor), "after", "numba", "True"]
