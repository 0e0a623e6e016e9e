"""numba loaded on first compiled use (:func:`adaptive_ies._lazy.load_numba`).

Importing the package's compiled layers imports no numba; the first call of a compiled function
loads it, makes the recorded dispatchers and puts them where the stand-ins were (the defining
module and a module that imported the name), and the call computes what the function's plain
Python source computes. Each case runs in a fresh process, on the deferred pipelines and on the
plain ``numba.njit`` path (``ADAPTIVE_IES_DEFERRED=0``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = """
import json, sys
import numpy as np
import adaptive_ies.simulation.simulate, adaptive_ies.online.controller, adaptive_ies.runtime.loop
from adaptive_ies._lazy import LazyDispatcher
from adaptive_ies.simulation import equations, kernel
before = sorted(m for m in sys.modules if m.split(".")[0] in ("numba", "llvmlite"))
stand_in = isinstance(equations.features, LazyDispatcher) and kernel.features is equations.features
plan, x = np.array([[equations.IDENTITY, 0, 0, 0], [equations.IDENTITY, 1, 0, 0]]), np.array([2.0, -3.5])
plain = np.zeros(2)
equations.features.py_func(plan, x, 0, plain, 0)  # the source, run by the interpreter
out = np.zeros(2)
equations.features(plan, x, 0, out, 0)  # compiled: loads numba
from numba.core.registry import CPUDispatcher
from numba.extending import is_jitted
from adaptive_ies.simulation import deferred
print(json.dumps({"before": before, "stand_in": stand_in, "plain": plain.tolist(), "out": out.tolist(),
                  "rebound": [type(f).__name__ for f in (equations.features, kernel.features)],
                  "is_jitted": is_jitted(kernel.features), "same": kernel.features is equations.features,
                  "enabled": deferred.ENABLED}))
"""


@pytest.mark.parametrize("deferred", ["1", "0"])
def test_numba_is_imported_at_the_first_compiled_call_and_the_dispatchers_replace_the_stand_ins(deferred):
    env = dict(os.environ, ADAPTIVE_IES_DEFERRED=deferred)
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert doc["before"] == [] and doc["stand_in"]
    # IDENTITY features are the state's entries: the oracle is x itself, and the interpreted source agrees
    assert doc["plain"] == [2.0, -3.5] and doc["out"] == [2.0, -3.5]
    assert doc["rebound"] == ["CPUDispatcher", "CPUDispatcher"] and doc["is_jitted"] and doc["same"]
    assert doc["enabled"] is (deferred == "1")


RAW = """
import json, sys
import numpy as np
from adaptive_ies.models.actuators import actuator_rate
assert "numba" not in sys.modules
import numba  # by the user: the package's kernels are registered with it at once
u, cmd = np.array([0.2, 0.9]), np.array([0.8, 0.1])
lo, hi, rate, tau = np.zeros(2), np.ones(2), np.array([0.05, 0.1]), np.array([0.0, 2.0])
plain, out = np.zeros(2), np.zeros(2)
actuator_rate(u, cmd, lo, hi, rate, tau, plain)
numba.njit(actuator_rate)(u, cmd, lo, hi, rate, tau, out)  # calls lag_rate, another kernel
print(json.dumps({"plain": plain.tolist(), "out": out.tolist()}))
"""


def test_a_raw_numba_njit_of_a_kernel_finds_the_kernels_it_calls_registered():
    proc = subprocess.run([sys.executable, "-c", RAW], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert doc["out"] == doc["plain"]  # the same source run by the interpreter
