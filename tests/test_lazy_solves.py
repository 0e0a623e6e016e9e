"""The design's solves handed on (:func:`adaptive_ies._lazy.solve`, ``solves``, ``remember``).

A solution remembered for the same inputs is returned as it was stored (no scipy import, in a fresh
process), one that does not solve its equation is solved again with scipy, and the ordinary path is
scipy's own result; the oracle is scipy.linalg.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import scipy.linalg as sla

from adaptive_ies import _lazy
from adaptive_ies.control.lqr import LQRTracker, lyap
from adaptive_ies.models.linear import ghx_model

SCRIPT = """
import json, sys
from adaptive_ies import _lazy
from adaptive_ies.control.lqr import LQRTracker, lyap
from adaptive_ies.models.linear import ghx_model
_lazy.remember(json.loads(sys.stdin.read()))
t = LQRTracker(ghx_model(), 10.0, 1000.0)
P_l = lyap(t.A_h, 1e-6)
print(json.dumps({"scipy": sorted(m for m in sys.modules if m.split(".")[0] == "scipy"),
                  "P": [float.hex(v) for v in t.P.ravel()], "P_l": [float.hex(v) for v in P_l.ravel()]}))
"""


def _in_fresh_process(entries: list[dict]) -> dict:
    proc = subprocess.run([sys.executable, "-c", SCRIPT], input=json.dumps(entries), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_ordinary_solve_is_scipys_and_a_remembered_one_is_the_same_bytes_without_scipy():
    model = ghx_model()
    t = LQRTracker(model, 10.0, 1000.0)
    P_l = lyap(t.A_h, 1e-6)
    oracle = sla.solve_continuous_are(model.A, model.B, 10.0 * np.eye(model.n_states), 1000.0 * np.eye(model.n_inputs))
    assert np.array_equal(t.P, oracle)
    P = sla.solve_continuous_lyapunov(t.A_h.T, -1e-6 * np.eye(model.n_states))
    assert np.array_equal(P_l, 0.5 * (P + P.T))
    entries = [e for e in _lazy.solves() if e["kind"] in ("care", "lyap")]
    doc = _in_fresh_process(entries)
    assert doc["scipy"] == []
    assert doc["P"] == [float.hex(v) for v in t.P.ravel()] and doc["P_l"] == [float.hex(v) for v in P_l.ravel()]


def test_a_remembered_solution_that_does_not_solve_its_equation_is_solved_again():
    model = ghx_model()
    t = LQRTracker(model, 10.0, 1000.0)
    entries = [dict(e) for e in _lazy.solves() if e["kind"] == "care"]
    for e in entries:  # one entry off by a relative 1e-6: no longer a solution to rounding
        x = [float.fromhex(v) for v in e["x"]]
        x[0] *= 1.0 + 1e-6
        e["x"] = [float.hex(v) for v in x]
    doc = _in_fresh_process(entries)
    assert "scipy.linalg" in doc["scipy"]
    assert doc["P"] == [float.hex(v) for v in t.P.ravel()]
