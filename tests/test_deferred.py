"""Layers compiled to IR only (:mod:`adaptive_ies.simulation.deferred`): the driver that inlines
them computes what the same functions compiled the usual way compute, bit for bit, also when the
layers come from numba's disk cache in a new process (their IR, no machine code)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

MODULE = '''
import math
import numpy as np
from numba import njit
from adaptive_ies.simulation.deferred import ENABLED, deferred_jit, driver_jit

@deferred_jit
def leaf(x, i, c):
    return c * x[i] + math.sin(x[i])

@deferred_jit
def middle(x, out, c):
    s = 0.0
    for i in range(x.shape[0]):
        out[i] = leaf(x, i, c)
        s += out[i] * out[i]
    return math.sqrt(s)

@driver_jit(cache=True, nogil=True)
def top(x, out):
    return middle(x, out, 0.5) + leaf(x, 0, 2.0)

@driver_jit(cache=True)
def other_top(x, out):  # another caller of the cached layers: they are loaded, not compiled
    return 3.0 * middle(x, out, -1.25) - leaf(x, 1, 0.75)
'''

RUN = '''
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import layers
x = np.linspace(-2.0, 3.0, 7)
out = np.empty(7)
r = layers.top(x, out) if sys.argv[2] == "top" else layers.other_top(x, out)
print(json.dumps({"enabled": layers.ENABLED, "r": r.hex(), "out": [v.hex() for v in out],
                  "loaded": [len(layers.middle.stats.cache_hits)]}))
'''


def _run(tmp_path: Path, which: str, cache: str, deferred: str = "1") -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / cache), ADAPTIVE_IES_DEFERRED=deferred)
    out = subprocess.run([sys.executable, str(tmp_path / "run.py"), str(tmp_path), which], env=env, check=True,
                         capture_output=True, text=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def layers_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("deferred")
    (d / "layers.py").write_text(textwrap.dedent(MODULE))
    (d / "run.py").write_text(textwrap.dedent(RUN))
    return d


def _oracle(which: str) -> tuple[float, list[float]]:
    """The same arithmetic in plain Python (libm's sin, the same order of operations)."""
    x = [float(v) for v in np.linspace(-2.0, 3.0, 7)]

    def leaf(i: int, c: float) -> float:
        return c * x[i] + math.sin(x[i])

    c_mid = 0.5 if which == "top" else -1.25
    out = [leaf(i, c_mid) for i in range(7)]
    s = 0.0
    for v in out:
        s += v * v
    r = math.sqrt(s) + leaf(0, 2.0) if which == "top" else 3.0 * math.sqrt(s) - leaf(1, 0.75)
    return r, out


def test_a_driver_over_deferred_layers_computes_what_python_computes(layers_dir: Path) -> None:
    got = _run(layers_dir, "top", "cache-a")
    assert got["enabled"]
    r, out = _oracle("top")
    assert float.fromhex(got["r"]) == r
    assert [float.fromhex(v) for v in got["out"]] == out


def test_layers_from_the_disk_cache_serve_a_new_driver(layers_dir: Path) -> None:
    _run(layers_dir, "top", "cache-b")  # compiles and caches the layers
    got = _run(layers_dir, "other", "cache-b")  # a new process, a new driver, the same layers
    assert got["loaded"][0] == 1, "the layer was compiled again instead of loaded from the cache"
    r, out = _oracle("other")
    assert float.fromhex(got["r"]) == r
    assert [float.fromhex(v) for v in got["out"]] == out


def test_switched_off_it_compiles_the_usual_way_to_the_same_bits(layers_dir: Path) -> None:
    on = _run(layers_dir, "top", "cache-c")
    off = _run(layers_dir, "top", "cache-d", deferred="0")
    assert not off["enabled"]
    assert (on["r"], on["out"]) == (off["r"], off["out"])


PRIMED = '''
import json
import numpy as np
import numba.core.event as ev
from adaptive_ies.models.data import ReferenceTrajectory
from adaptive_ies.simulation.kernel import priming
from adaptive_ies.studies.reproduce import _first_batch
from adaptive_ies.studies.study import load_preset, run_cases

t = np.arange(3.0)
tiny = ReferenceTrajectory(t, np.zeros((3, 2)), np.zeros((3, 2)))
_, cases, side, _, first = _first_batch(load_preset("tuned"), (1.0,), 1)
runs = [*cases, side, *first]
for share in ("rhs", "rest"):
    with priming(share):
        run_cases(runs, tiny)
with ev.install_recorder("numba:compile") as rec:
    _, res = run_cases(runs, tiny)
names = sorted({e.data["dispatcher"].py_func.__name__ for _, e in rec.buffer
                if e.is_start and e.data["dispatcher"].py_func.__module__.startswith("adaptive_ies")})
print(json.dumps({"compiled": names, "mae": res.metrics[0].mae.tolist()}))
'''


def test_the_two_primed_shares_leave_the_driver_only_its_top_to_compile(tmp_path: Path) -> None:
    """The shares call the layers with the argument types the driver gives them: compiling the
    driver afterwards compiles its own two levels and no layer again."""
    (tmp_path / "primed.py").write_text(PRIMED)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, str(tmp_path / "primed.py")], env=env, check=True, capture_output=True,
                         text=True, timeout=900)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["compiled"] == ["run_continuous_without_cl_l1_proj_aug_crm_lag_deadzone_laws", "run_one"]
    assert np.all(np.isfinite(got["mae"]))
