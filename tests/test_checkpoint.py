"""Checkpoints: restoring mid-run continues bit for bit; incompatible checkpoints are refused."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from adaptive_ies.online.checkpoint import load_checkpoint, save_checkpoint
from adaptive_ies.exceptions import CheckpointError
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.control.lqr import LQRTracker
from adaptive_ies.control.mrac import MRACSettings, mrac_controller
from adaptive_ies.online.controller import FaultSettings, OnlineController
from adaptive_ies.models.plant import Plant
from adaptive_ies.online.sampled import PlantStepper
from adaptive_ies.studies.study import StudyPreset, ghx_case


def _schedule(N=400):
    t = np.arange(N) * 1.0
    xref = np.column_stack([0.5 + 0.2 * np.sin(t / 50), 20 + 10 * np.sin(t / 80)])
    uref = np.column_stack([0.5 + 0.3 * (t > 150), 0.7 + 0.0 * t])
    return t, xref, uref


def _run(ctl, stepper, t, xref, uref, x, k0, k1, faults=()):
    us = []
    for k in range(k0, k1):
        meas = None if k in faults else x
        u = ctl.step(t[k], meas, xref[k], uref[k])
        us.append(u)
        x = stepper.advance(t[k], t[k] + 1.0, x[None], u[None])[0]
    return x, np.array(us)


@pytest.fixture
def ghx():
    study = ghx_case("matched_disturbance", 1.5, StudyPreset("f", gamma=10.0, q_lyap=1e-6), controllers=("mrac_explicit_d",))
    return study.plants["mrac_explicit_d"], study.controllers["mrac_explicit_d"]


@pytest.mark.parametrize("stop, mode", [(121, "fault"), (124, "recover"), (300, "ok")])
def test_restore_mid_run_is_bitwise_identical(ghx, tmp_path, stop, mode):
    engine = "numba"
    plant, design = ghx
    t, xref, uref = _schedule()
    fs = FaultSettings(rate_limit=0.05)
    faults = {120, 121, 122, 250}
    stepper = PlantStepper([plant])
    full = OnlineController(design, fs, engine=engine)
    _, u_full = _run(full, stepper, t, xref, uref, xref[0].copy(), 0, 400, faults)

    first = OnlineController(design, fs, engine=engine)
    x_mid, u_a = _run(first, stepper, t, xref, uref, xref[0].copy(), 0, stop, faults)
    assert first.mode == mode  # inside a fault, blending back after it, and in normal operation
    path = save_checkpoint(tmp_path / "ckpt.json", first)
    resumed = load_checkpoint(path, design, fs, engine=engine)
    assert resumed.engine == engine
    _, u_b = _run(resumed, stepper, t, xref, uref, x_mid, stop, 400, faults)
    u_split = np.vstack([u_a, u_b])
    assert u_split.tobytes() == u_full.tobytes()
    assert resumed.theta.tobytes() == full.theta.tobytes()
    assert resumed.faults == full.faults


def test_checkpoint_resumes_under_the_former_python_engine_name(ghx, tmp_path):
    # "python" was the interpreted engine; the name is still accepted and runs the compiled step
    plant, design = ghx
    t, xref, uref = _schedule()
    fs = FaultSettings(rate_limit=0.05)
    stepper = PlantStepper([plant])
    full = OnlineController(design, fs, engine="numba")
    _, u_full = _run(full, stepper, t, xref, uref, xref[0].copy(), 0, 400, {120, 121})
    first = OnlineController(design, fs, engine="numba")
    x_mid, u_a = _run(first, stepper, t, xref, uref, xref[0].copy(), 0, 200, {120, 121})
    resumed = load_checkpoint(save_checkpoint(tmp_path / "c.json", first), design, fs, engine="python")
    _, u_b = _run(resumed, stepper, t, xref, uref, x_mid, 200, 400, {120, 121})
    np.testing.assert_allclose(np.vstack([u_a, u_b]), u_full, rtol=1e-12)


def test_checkpoint_is_plain_json_with_version(ghx, tmp_path):
    plant, design = ghx
    ctl = OnlineController(design)
    ctl.step(0.0, [0.5, 20.0], [0.5, 20.0], [0.5, 0.7])
    doc = json.loads(save_checkpoint(tmp_path / "c.json", ctl).read_text())
    assert doc["version"] == 1 and doc["sizes"] == {"n": 2, "m": 2, "q": 7}
    assert float.fromhex(doc["state"]["theta"][0]) == ctl.theta[0, 0]


def _doc(design):
    ctl = OnlineController(design)
    ctl.step(0.0, [0.5, 20.0], [0.5, 20.0], [0.5, 0.7])
    return ctl.state_dict()


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.update(version=2), "version 2 is not supported"),
    (lambda d: d.update(format="something"), "not an online-controller checkpoint"),
    (lambda d: d["sizes"].update(n=3), "sizes"),
    (lambda d: d["design"].update(sigma=float.hex(0.5)), "sigma differs"),
    (lambda d: d["state"].update(theta=["zz"] * 14), "hex floats"),
    (lambda d: d["state"].update(theta=[float.hex(float("nan"))] * 14), "non-finite"),
    (lambda d: d["state"].update(mode="weird"), "mode"),
    (lambda d: d["state"]["faults"].pop("stale"), "faults"),
    (lambda d: d["state"].update(x_r=["0x1p+0"]), "x_r"),
])
def test_incompatible_checkpoints_are_refused(ghx, edit, match):
    _, design = ghx
    doc = _doc(design)
    edit(doc)
    with pytest.raises(CheckpointError, match=match):
        OnlineController.from_state_dict(design, doc)


def test_checkpoint_of_other_plant_size_is_refused(ghx):
    _, design = ghx
    A = -np.eye(3)
    B = np.eye(3)
    nominal = LinearModel(A, B)
    plant = Plant(nominal, nominal)
    other = mrac_controller(plant, MRACSettings(gamma=1.0, q_lyap=1.0), tracker=LQRTracker(nominal, 1.0, 1.0))
    with pytest.raises(CheckpointError, match="sizes"):
        OnlineController.from_state_dict(other, _doc(design))


def test_unreadable_checkpoint_file(ghx, tmp_path):
    _, design = ghx
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CheckpointError, match="not a readable JSON"):
        load_checkpoint(bad, design)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.json", design)


def test_a_checkpoint_names_its_gains_and_refuses_another_controllers(ghx, tmp_path):
    _, design = ghx
    ctl = OnlineController(design, FaultSettings(rate_limit=0.05))
    doc = ctl.state_dict()
    m, q = design.theta0.shape
    assert len(doc["theta_labels"]) == len(doc["state"]["theta"]) == m * q == len(set(doc["theta_labels"]))
    assert doc["theta_labels"][0] == "Theta[u0;r:r0]" and doc["theta_labels"][-1] == "Theta[u1;bias]"
    other = dict(doc, theta_labels=list(reversed(doc["theta_labels"])))
    with pytest.raises(CheckpointError, match="gains"):
        OnlineController(design, FaultSettings(rate_limit=0.05)).load_state_dict(other)
