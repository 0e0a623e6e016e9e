"""The compile machinery behind one call (issue 21 item 2).

* The plain ``numba.njit`` path (``ADAPTIVE_IES_DEFERRED=0``, the fallback when numba's internals
  change) computes what the deferred layers compute, to 1e-12: the paper study's ``metrics.json``,
  the L1 and concurrent-learning examples, the online step of every law, and the compiled
  sampled-data loop (its driver is built over the IR-only layers in the deferred mode).
* A warm second run of the main job compiles nothing: a second process counts numba's compile
  events (``numba:compile``, emitted on every cache miss) and finds none.

Each mode runs in a process of its own with a numba cache of its own: numba keys a cache entry on the
function and its types, not on the pipeline, so the two modes must not share a cache folder.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import REPO

# what a run computes in one mode, written to an npz: the examples of the added laws through the
# continuous simulator, and the online step of direct MRAC (with the augmented error), L1 and
# concurrent learning over a GHX schedule
LAWS = textwrap.dedent('''
    import sys
    import numpy as np
    from adaptive_ies.simulation.deferred import ENABLED
    from adaptive_ies.simulation.simulate import simulate_batch
    from adaptive_ies.studies.scenario import load_scenario
    from adaptive_ies.studies.study import StudyPreset, ghx_case
    from adaptive_ies.online.controller import FaultSettings, OnlineController
    from adaptive_ies.online.sampled import PlantStepper
    from adaptive_ies.control.mrac import l1_controller, mrac_controller
    from adaptive_ies.studies.deploy import l1_settings, mrac_cl_settings

    out = {"enabled": np.array(ENABLED)}
    for name in ("l1_book", "wing_rock"):
        sc = load_scenario(sys.argv[2] + "/" + name + ".toml")
        ref = sc.reference
        kw = dict(t=ref.t, u_ref=ref.u_ref, w=ref.w, x0=sc.x0, xm0=sc.xm0, solver=sc.solver)
        if sc.has_state_reference:
            kw["x_ref"] = ref.x_ref
        run = simulate_batch([sc.plant], [sc.controller], **kw).runs[0]
        out[name + "_x"], out[name + "_theta"], out[name + "_u"] = run.x, run.theta, run.u
    t = np.arange(300.0)
    xref = np.column_stack([0.5 + 0.2 * np.sin(t / 50), 20 + 10 * np.sin(t / 80)])
    uref = np.column_stack([0.5 + 0.3 * (t > 150), 0.7 + 0.0 * t])
    study = ghx_case("matched_disturbance", 1.5, StudyPreset("p", gamma=10.0, q_lyap=1e-6),
                     controllers=("mrac_explicit_d",))
    plant = study.plants["mrac_explicit_d"]
    laws = {"mrac_explicit_d": study.controllers["mrac_explicit_d"],
            "l1": l1_controller(plant, l1_settings(), tracker=study.tracker, name="l1"),
            "mrac_cl": mrac_controller(plant, mrac_cl_settings(), tracker=study.tracker, name="mrac_cl")}
    for name, law in laws.items():
        ctl = OnlineController(law, FaultSettings(rate_limit=0.05))
        stepper = PlantStepper([plant])
        x, us = xref[0].copy(), []
        for k in range(t.size):
            us.append(ctl.step(t[k], x, xref[k], uref[k]))
            x = stepper.advance(t[k], t[k] + 1.0, x[None], us[-1][None])[0]
        out["online_" + name] = np.array(us)
    # the compiled sampled loop (its driver over the IR-only layers in the deferred mode), with the
    # actuators and a supervisor that trips some runs
    from adaptive_ies.models.actuators import ghx_actuators
    from adaptive_ies.models.data import synthetic_experiment
    from adaptive_ies.online.sampled import simulate_sampled
    from adaptive_ies.online.supervisor import SupervisorSettings
    ref = synthetic_experiment().reference().truncate(600)
    res = simulate_sampled([plant] * len(laws), list(laws.values()), ref, engine="compiled",
                           actuators=ghx_actuators(), supervisor=SupervisorSettings(max_theta=0.05))
    for name, r in zip(laws, res.runs):
        out["sampled_" + name + "_x"], out["sampled_" + name + "_u"] = r.x, r.u
        out["sampled_" + name + "_theta"] = r.theta
    out["sampled_tripped"] = np.array([bool(r.extra["supervisor"]["events"]) for r in res.runs])
    np.savez(sys.argv[1], **out)
''')

COUNT = textwrap.dedent('''
    import json, sys
    from numba.core import event
    from adaptive_ies.cli import main

    compiled = []

    class Count(event.Listener):
        def on_start(self, ev):
            compiled.append(str(ev.data.get("dispatcher", "")))

        def on_end(self, ev):
            pass

    event.register("numba:compile", Count())
    status = main(["reproduce", "--out", sys.argv[1]])
    print(json.dumps({"status": status, "compiled": compiled}))
''')


def _run(args, cache=None, deferred="1", timeout=900):
    env = dict(os.environ, ADAPTIVE_IES_DEFERRED=deferred)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    proc = subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def _numbers(doc, path=""):
    """Every number of a JSON document by its path, CPU times left out (they differ run to run)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            if "cpu" not in k and "wall" not in k:
                yield from _numbers(v, f"{path}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        yield path, float(doc)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """The plain path's results in a process with a fresh cache of its own."""
    d = tmp_path_factory.mktemp("plain")
    _run(["-c", LAWS, str(d / "laws.npz"), str(REPO / "examples")], cache=d / "cache", deferred="0")
    _run(["-m", "adaptive_ies", "reproduce", "--out", str(d / "reproduce")], cache=d / "cache", deferred="0")
    return d


@pytest.fixture(scope="module")
def deferred(tmp_path_factory):
    d = tmp_path_factory.mktemp("deferred")
    _run(["-c", LAWS, str(d / "laws.npz"), str(REPO / "examples")])
    _run(["-m", "adaptive_ies", "reproduce", "--out", str(d / "reproduce")])
    return d


def test_the_plain_njit_path_equals_the_deferred_layers_on_the_laws(plain, deferred):
    a, b = np.load(plain / "laws.npz"), np.load(deferred / "laws.npz")
    assert not bool(a["enabled"]) and bool(b["enabled"])  # each process ran the mode it was asked for
    assert set(a.files) == set(b.files)
    for key in a.files:
        if key != "enabled":
            np.testing.assert_allclose(a[key], b[key], rtol=1e-12, atol=1e-12, err_msg=key)


def test_the_plain_njit_path_equals_the_deferred_layers_on_the_paper_study(plain, deferred):
    pa = dict(_numbers(json.loads((plain / "reproduce" / "metrics.json").read_text())))
    pb = dict(_numbers(json.loads((deferred / "reproduce" / "metrics.json").read_text())))
    assert set(pa) == set(pb) and len(pa) > 50
    bad = [k for k in pa if not (math.isclose(pa[k], pb[k], rel_tol=1e-12, abs_tol=1e-12)
                                 or (math.isnan(pa[k]) and math.isnan(pb[k])))]
    assert not bad, [(k, pa[k], pb[k]) for k in bad[:10]]


def test_a_warm_second_run_of_the_main_job_compiles_nothing(deferred, tmp_path):
    # the fixture ran the main job once with the package's own cache: this run finds everything there
    doc = json.loads(_run(["-c", COUNT, str(tmp_path / "again")]).strip().splitlines()[-1])
    assert doc["status"] == 0
    assert doc["compiled"] == [], f"{len(doc['compiled'])} functions compiled: {doc['compiled'][:5]}"
