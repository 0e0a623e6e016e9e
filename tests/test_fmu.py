"""The scenario's sampled MRAC as an FMI 2.0 co-simulation FMU in C (adaptive-ies export-fmu):
FMPy's validation, command-by-command agreement with OnlineController over the TEDS experiment,
the FMU state, and FMI errors for bad inputs, calls and step sizes."""

import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmpy import calloc, extract, free, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (  # noqa: E402
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.validation import validate_fmu  # noqa: E402

from adaptive_ies.cli import main  # noqa: E402
from adaptive_ies.models.data import load_teds_csv  # noqa: E402
from adaptive_ies.online.controller import OnlineController  # noqa: E402
from adaptive_ies.studies.scenario import load_scenario  # noqa: E402

from conftest import EXPERIMENT_CSV  # noqa: E402
from oracle import GHX_A, GHX_B, lqr_gain  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")

SCENARIOS = {
    # the paper's case: explicit D, matched nonlinearity, sin basis, no leakage
    "explicit_d": """
[nominal]
model = "ghx"
[plant]
multiplier = 1.5
theta_nl = [[1.0, 0.0], [0.0, 1.0]]
[reference]
kind = "lqr"
data = "synthetic"
n_samples = 50
[controller]
kind = "mrac"
gamma = 10.0
q_lyap = 1e-6
explicit_d = true
""",
    # implicit D, sigma leakage towards the nominal gains, measured exogenous inputs, cos/identity basis
    "exogenous": """
[nominal]
A = [[-1.27006037e-03, 0.0], [-1.67511974e+00, -4.89615042e-03]]
B = [[-0.00083076, 0.00462962], [0.51405729, 0.57604899]]
D = [-0.0022987, 0.68611759]
E = [[0.0, 0.0], [0.02, -0.01]]
exogenous = ["T_pump_in", "T_heater_out"]
state_names = ["m_dot_bypass", "Q_ghx"]
input_names = ["PV006", "m_dot_pump_out"]
state_units = ["kg/s", "kW"]
input_units = ["-", "kg/s"]
[plant]
multiplier = 1.5
E = [[0.0, 0.0], [0.03, -0.02]]
[reference]
kind = "lqr"
data = "synthetic"
exogenous = ["T_pump_in", "T_heater_out"]
n_samples = 50
[controller]
kind = "mrac"
gamma = 3.0
q_lyap = 1e-6
sigma = 0.001
leak_to = "nominal"
basis = ["cos(x0)", "x1"]
[simulation]
xm0 = [0.7, -5.0]
""",
}
# the MRAC law's modifications on the paper's case (control.modifications), each acting on the experiment:
# e-modification with leakage towards the nominal gains and a dead-zone about half of the calls lie in
SCENARIOS["emod_deadzone"] = SCENARIOS["explicit_d"].replace("explicit_d = true", """explicit_d = true
sigma = 0.001
e_modification = 0.5
leak_to = "nominal"
dead_zone = [0.03, 1.5]""")
# projection of each block on a ball the estimates reach (x: unprojected they go 8.8 from the centre), and a
# closed-loop reference model
SCENARIOS["projection_crm"] = SCENARIOS["explicit_d"].replace("explicit_d = true", """explicit_d = true
projection = { r = 1.1, phi = 1.8, x = 2.0, bias = 0.81 }
projection_eps = 0.2
crm = -0.05""")
# the augmented error (Karason & Annaswamy), fed an applied input other than the command, with the closed-loop
# reference model (its + L e_D term)
SCENARIOS["augmented"] = SCENARIOS["explicit_d"].replace("explicit_d = true", """explicit_d = true
augmented_error = true
gamma_d = 2.0
crm = -0.05""")


class Logged:
    """An FMU run by FMPy with a logger that keeps the messages."""

    def __init__(self, path, instance="c", params=None):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(str(path))
        self.messages = []

        def log(env, name, status, category, message):
            self.messages.append((status, message.decode()))

        self.cb = fmi2CallbackFunctions()
        self._log = fmi2CallbackLoggerTYPE(log)
        self.cb.logger = self._log
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance)
        self.fmu.instantiate(callbacks=self.cb)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        if params:
            self.fmu.setReal([self.vr[k] for k in params], list(params.values()))
        self.fmu.exitInitializationMode()

    def names(self, prefix):
        return [self.vr[v.name] for v in self.md.modelVariables if v.name.split("[")[0] == prefix]

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = {}
    for name, text in SCENARIOS.items():
        d = tmp_path_factory.mktemp(name)
        (d / "s.toml").write_text(text)
        fmu = d / "controller.fmu"
        assert main(["export-fmu", str(d / "s.toml"), "--out", str(fmu)]) == 0
        out[name] = (load_scenario(d / "s.toml"), fmu)
    return out


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_fmpy_validation_reports_no_problem(exported, name):
    _, fmu = exported[name]
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    assert {"modelDescription.xml", "binaries/linux64/adaptive_ies_mrac.so", "sources/adaptive_ies_mrac.c"} <= names
    md = read_model_description(str(fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["x[1]"].unit == "kg/s" and by_name["x[2]"].unit == "kW" and by_name["u[2]"].unit == "kg/s"
    assert by_name["sample_period"].unit == "s" and float(by_name["sample_period"].start) == 1.0
    assert all(v.description for v in md.modelVariables)

def _closed_loop_equals(controller_fmu, plant_fmu, ref, dt, run):
    """Step the controller FMU and the plant FMU in a loop with FMPy over ``ref`` and hold the
    states and commands to ``run`` (``simulate_sampled`` of the same plant and law) to 1e-10."""
    ctl, pl = Logged(controller_fmu), Logged(plant_fmu, "plant")
    vin = ctl.names("x") + ctl.names("x_ref") + ctl.names("u_ref")
    X, U = [], []
    for k in range(ref.t.size):
        x = pl.fmu.getReal(pl.names("x"))
        ctl.fmu.setReal(vin, x + list(ref.x_ref[k]) + list(ref.u_ref[k]))
        u = ctl.fmu.getReal(ctl.names("u"))
        pl.fmu.setReal(pl.names("u"), u)
        X.append(x)
        U.append(u)
        ctl.fmu.doStep(float(ref.t[k]), dt)
        pl.fmu.doStep(float(ref.t[k]), dt)
    ctl.close()
    pl.close()
    assert np.max(np.abs(np.array(X) - run.x) / np.ptp(run.x, axis=0)) <= 1e-10
    assert np.max(np.abs(np.array(U) - run.u) / np.maximum(1.0, np.abs(run.u))) <= 1e-10



def _replay(run, ctl, exp, ref, w, n=None):
    """Both controllers fed the measured experiment, command by command (with the augmented error, an
    applied input of 0.9 times the last command, as an actuator that falls short); ``run.thetas``: the
    online controller's estimates after each call."""
    n = ref.t.size if n is None else n
    ua = run.names("u_applied")
    vin = run.names("x") + run.names("x_ref") + run.names("u_ref") + run.names("w") + ua
    vout = run.names("u")
    U_fmu, U_py = np.empty((n, 2)), np.empty((n, 2))
    run.thetas = np.empty((n, ctl.theta.size))
    applied = np.zeros(2)
    for k in range(n):
        wk = [] if w is None else list(w[k])
        wk += list(applied) if ua else []
        run.fmu.setReal(vin, list(exp.x[k]) + list(ref.x_ref[k]) + list(ref.u_ref[k]) + wk)
        U_fmu[k] = run.fmu.getReal(vout)
        if k == n - 1:  # the estimates and the reference model of the last call (read before its step)
            run.theta, run.x_r = run.fmu.getReal(run.names("Theta")), run.fmu.getReal(run.names("x_r"))
            run.locals = {name: run.fmu.getReal(run.names(name)) for name in ("e_D", "K_D") if run.names(name)}
        run.fmu.doStep(float(ref.t[k]), 1.0)
        U_py[k] = ctl.step(float(ref.t[k]), exp.x[k], ref.x_ref[k], ref.u_ref[k], w=None if w is None else w[k],
                           u_applied=applied if ua else None)
        run.thetas[k] = ctl.theta.reshape(-1)
        applied = 0.9 * U_py[k]
    return U_fmu, U_py


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_stepped_by_fmpy_over_the_teds_experiment_it_equals_the_online_controller(exported, teds_dir, name):
    sc, fmu = exported[name]
    exo = list(sc.nominal.exogenous)
    exp = load_teds_csv(EXPERIMENT_CSV, exogenous=exo) if exo else load_teds_csv(EXPERIMENT_CSV)
    ref = exp.reference()
    assert ref.t.size == 5251
    run = Logged(fmu)
    ctl = OnlineController(sc.controller, x_r0=sc.xm0)
    U_fmu, U_py = _replay(run, ctl, exp, ref, ref.w if exo else None)
    assert np.all(np.isfinite(U_py))
    assert np.max(np.abs(U_fmu - U_py) / np.maximum(1.0, np.abs(U_py))) <= 1e-10
    theta = np.array(run.theta).reshape(ctl.theta.shape)
    assert np.max(np.abs(theta - ctl.theta) / np.maximum(1.0, np.abs(ctl.theta))) <= 1e-10
    assert np.allclose(run.x_r, ctl.x_r, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(ctl.theta - sc.controller.theta0)) > 1e-3  # it adapted
    assert np.array_equal(U_fmu, U_py)  # measured: bitwise, for every scenario here
    if name == "emod_deadzone":  # inside the dead-zone the estimates stand still, outside they move
        still = np.all(np.diff(run.thetas, axis=0) == 0.0, axis=1)
        assert 0.1 < still.mean() < 0.9
    if name == "projection_crm":  # the projection holds the x block on its ball, which it reaches
        # the ball's centre is the nominal x gain, -K (spec 4.1, Table 2), with K by scipy's Riccati solver;
        # xi = [r (2), sin(x) (2), x (2), 1], so the x block is columns 4 and 5
        centre = -lqr_gain(GHX_A, GHX_B)
        th = run.thetas.reshape(-1, *ctl.theta.shape)[:, :, 4:6] - centre
        dist = np.linalg.norm(th, axis=(1, 2))
        assert 1.9 < dist.max() <= 2.0 * (1 + 1e-12)
    if name == "augmented":  # the FMU's e_D and K_D are the online controller's, and they moved
        st = ctl.state_dict()["state"]
        e_d, k_d = ([float.fromhex(v) for v in st[key]] for key in ("e_d", "k_d"))
        assert run.locals["e_D"] == e_d and run.locals["K_D"] == k_d
        assert np.max(np.abs(k_d)) > 1e-6 and np.max(np.abs(e_d)) > 1e-6
    run.close()


def test_the_fmu_state_carries_the_estimates_and_the_reference_model(exported):
    sc, fmu = exported["explicit_d"]
    ref = sc.reference
    run = Logged(fmu)
    ctl = OnlineController(sc.controller)
    vin = run.names("x") + run.names("x_ref") + run.names("u_ref")
    rng = np.random.default_rng(0)
    xs = ref.x_ref + rng.normal(scale=[0.05, 5.0], size=ref.x_ref.shape)

    def go(ks, fmu_only=False):
        out = []
        for k in ks:
            run.fmu.setReal(vin, list(xs[k]) + list(ref.x_ref[k]) + list(ref.u_ref[k]))
            out.append(run.fmu.getReal(run.names("u") + run.names("x_r") + run.names("Theta")))
            run.fmu.doStep(float(ref.t[k]), 1.0)
            if not fmu_only:
                ctl.step(float(ref.t[k]), xs[k], ref.x_ref[k], ref.u_ref[k])
        return np.array(out)

    theta_then = go(range(20))[-1, 4:]  # the estimates of the call at t = 19 s (read before its step)
    assert np.array_equal(theta_then, ctl.theta.reshape(-1))
    blob = run.fmu.serializeFMUstate(run.fmu.getFMUstate())
    first = go(range(20, 40), fmu_only=True)
    run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(blob))
    again = go(range(20, 40))
    assert not np.array_equal(again[-1, 4:], theta_then)  # it adapted on
    assert np.array_equal(first, again)
    # a second instance resumed from the bytes continues the same run
    other = Logged(fmu, "other")
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(blob))
    for k in range(20, 25):
        vals = list(xs[k]) + list(ref.x_ref[k]) + list(ref.u_ref[k])
        for r in (run, other):
            r.fmu.setReal(vin, vals)
        assert run.fmu.getReal(run.names("u")) == other.fmu.getReal(other.names("u"))
        for r in (run, other):
            r.fmu.doStep(float(ref.t[k]), 1.0)
    with pytest.raises(FMICallException):
        other.fmu.deSerializeFMUstate(blob[:-8])
    assert any("serialised state" in m for _, m in other.messages)
    run.close()
    other.close()


def test_bad_inputs_calls_and_step_sizes_are_fmi_errors_with_a_log_message(exported):
    sc, fmu = exported["explicit_d"]
    ref = sc.reference
    vin = None
    for bad, expect in (("nan", "not finite"), ("step", "sample_period"), ("vr", "unknown value reference"),
                        ("output", "cannot be set"), ("time", "communication point"), ("fixed", "fixed after")):
        run = Logged(fmu)
        vin = run.names("x") + run.names("x_ref") + run.names("u_ref")
        vals = list(ref.x_ref[0]) + list(ref.x_ref[0]) + list(ref.u_ref[0])
        with pytest.raises(FMICallException, match="status 3"):
            if bad == "nan":
                run.fmu.setReal(vin, [np.nan] + vals[1:])
                run.fmu.getReal(run.names("u"))
            elif bad == "step":
                run.fmu.setReal(vin, vals)
                run.fmu.doStep(0.0, 0.5)
            elif bad == "vr":  # an input vector one entry too long
                run.fmu.setReal(vin + [10_000], vals + [0.0])
            elif bad == "output":
                run.fmu.setReal(run.names("u"), [0.0, 0.0])
            elif bad == "fixed":
                run.fmu.setReal([run.vr["sigma"]], [0.1])
            else:
                run.fmu.setReal(vin, vals)
                run.fmu.doStep(3.0, 1.0)
        assert any(status == 3 and expect in m for status, m in run.messages), run.messages
        run.fmu.freeInstance()
        shutil.rmtree(run.dir, ignore_errors=True)


@pytest.mark.parametrize("name", ["exogenous", "emod_deadzone", "projection_crm", "augmented"])
def test_the_included_sources_build_the_same_binary_behaviour(exported, tmp_path, name):
    sc, fmu = exported[name]
    d = Path(extract(str(fmu), unzipdir=str(tmp_path / "x")))
    so = d / "binaries" / "linux64" / "adaptive_ies_mrac.so"
    so.unlink()
    cc = shutil.which("cc") or shutil.which("gcc")
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror",
                    "-o", str(so), str(d / "sources" / "adaptive_ies_mrac.c"), "-lm"], check=True)
    rebuilt = tmp_path / "rebuilt.fmu"
    shutil.make_archive(str(rebuilt.with_suffix("")), "zip", d)
    rebuilt.with_suffix(".zip").rename(rebuilt)
    ref = sc.reference
    a, b = Logged(fmu), Logged(rebuilt)
    for run in (a, b):
        vin = run.names("x") + run.names("x_ref") + run.names("u_ref") + run.names("w") + run.names("u_applied")
        run.u = []
        for k in range(ref.t.size):
            extra = (list(ref.w[k]) if run.names("w") else []) + ([0.5, 1.0] if run.names("u_applied") else [])
            run.fmu.setReal(vin, list(ref.x_ref[k] * 1.01) + list(ref.x_ref[k]) + list(ref.u_ref[k]) + extra)
            run.u.append(run.fmu.getReal(run.names("u")))
            run.fmu.doStep(float(ref.t[k]), 1.0)
    assert a.u == b.u


def test_a_law_the_fmu_does_not_carry_is_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIOS["explicit_d"] + "[controller.concurrent]\nstack_size = 10\n")
    assert main(["export-fmu", str(path), "--out", str(tmp_path / "c.fmu")]) == 2
    err = capsys.readouterr().err.strip()
    assert "concurrent learning" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "c.fmu").exists()


def test_the_fmu_state_carries_the_augmented_errors_states(exported):
    """e_D and K_D travel with the estimates in the FMU state (get, set, serialise)."""
    sc, fmu = exported["augmented"]
    ref = sc.reference
    run = Logged(fmu)
    vin = run.names("x") + run.names("x_ref") + run.names("u_ref") + run.names("u_applied")
    rng = np.random.default_rng(1)
    xs = ref.x_ref + rng.normal(scale=[0.05, 5.0], size=ref.x_ref.shape)

    def go(ks):
        out = []
        for k in ks:
            run.fmu.setReal(vin, list(xs[k]) + list(ref.x_ref[k]) + list(ref.u_ref[k]) + [0.3, 1.0])
            out.append(run.fmu.getReal(run.names("u") + run.names("Theta") + run.names("e_D") + run.names("K_D")))
            run.fmu.doStep(float(ref.t[k]), 1.0)
        return np.array(out)

    go(range(20))
    blob = run.fmu.serializeFMUstate(run.fmu.getFMUstate())
    first = go(range(20, 40))
    assert np.max(np.abs(first[:, -4:])) > 0.0  # K_D moved
    go(range(40, 45))
    run.fmu.setFMUstate(run.fmu.deSerializeFMUstate(blob))
    assert np.array_equal(go(range(20, 40)), first)
    run.close()


def test_a_closed_loop_of_the_controller_fmu_and_a_plant_fmu_equals_simulate_sampled(exported, tmp_path):
    from adaptive_ies.fmu import export_plant_fmu
    from adaptive_ies.online.sampled import simulate_sampled

    from adaptive_ies.models.data import synthetic_experiment

    sc, fmu = exported["explicit_d"]
    ref = synthetic_experiment().reference().truncate(600)
    plant_fmu = export_plant_fmu(sc.plant, tmp_path / "plant.fmu", x0=ref.x_ref[0])
    assert validate_fmu(str(plant_fmu)) == []
    run = simulate_sampled([sc.plant], [sc.controller], ref).runs[0]
    _closed_loop_equals(fmu, plant_fmu, ref, 1.0, run)


def test_parameters_set_before_initialisation_are_the_law_the_fmu_runs(exported):
    """G = 0 makes the law the fixed Theta0: u = Theta0 xi with xi computed here, independently."""
    sc, fmu = exported["explicit_d"]
    ref = sc.reference
    names = [v.name for v in read_model_description(str(fmu)).modelVariables if v.name.startswith("G[")]
    run = Logged(fmu, "p", params={name: 0.0 for name in names})
    theta0 = np.array(run.fmu.getReal(run.names("Theta0"))).reshape(2, -1)
    K = lqr_gain(GHX_A, GHX_B)  # the scenario's LQR (Q = 10 I, R = 1000 I) by scipy, not the package's design
    vin = run.names("x") + run.names("x_ref") + run.names("u_ref")
    for k in range(10):
        x = ref.x_ref[k] + 0.01
        run.fmu.setReal(vin, list(x) + list(ref.x_ref[k]) + list(ref.u_ref[k]))
        xi = np.concatenate([K @ ref.x_ref[k] + ref.u_ref[k], np.sin(x), x, [1.0]])
        assert np.allclose(run.fmu.getReal(run.names("u")), theta0 @ xi, rtol=1e-13, atol=1e-13)
        run.fmu.doStep(float(ref.t[k]), 1.0)
    run.close()


L1_SCENARIOS = {
    # Hovakimyan & Cao's example: projection law, first-order 160 rad/s filter, 1 kHz
    "book": Path(__file__).resolve().parents[1] / "examples" / "l1_book.toml",
    # the GHX at mu = 1.5: piecewise-constant law at 1 s, second-order filter
    "ghx_piecewise": """
[nominal]
model = "ghx"
[plant]
multiplier = 1.5
[reference]
kind = "lqr"
data = "synthetic"
n_samples = 1500
[controller]
kind = "l1"
bandwidth = 0.5
filter_order = 2
law = "piecewise"
sample_period = 1.0
""",
}


@pytest.mark.parametrize("name", list(L1_SCENARIOS))
def test_the_l1_augmentation_in_a_closed_loop_of_fmus_equals_simulate_sampled(name, tmp_path):
    from adaptive_ies.fmu import export_plant_fmu
    from adaptive_ies.online.sampled import simulate_sampled

    src = L1_SCENARIOS[name]
    path = src if isinstance(src, Path) else tmp_path / "s.toml"
    if not isinstance(src, Path):
        path.write_text(src)
    sc = load_scenario(path)
    ref = sc.reference
    dt = float(ref.t[1] - ref.t[0])
    assert main(["export-fmu", str(path), "--out", str(tmp_path / "c.fmu")]) == 0
    assert validate_fmu(str(tmp_path / "c.fmu")) == []
    x0 = ref.x_ref[0] if sc.x0 is None else sc.x0
    export_plant_fmu(sc.plant, tmp_path / "p.fmu", x0=x0)
    run = simulate_sampled([sc.plant], [sc.controller], ref, x0=x0).runs[0]
    _closed_loop_equals(tmp_path / "c.fmu", tmp_path / "p.fmu", ref, dt, run)
    assert np.ptp(run.u) > 0.1  # the L1 input acted
