"""Every gain has its own column, named by its block and regressor entry (issue 21 item 3).

In the wing rock example the basis has features ``x0``, ``x1`` and the state-feedback block has
gains on ``x0``, ``x1``: the labels once collided, and ``trajectories.csv`` carried the fixed
feedback gain under the learned weight's name.
"""

import csv

import numpy as np
import pytest

from adaptive_ies.cli import main
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.simulation.metrics import Metrics
from adaptive_ies.simulation.results import SimulationResult
from adaptive_ies.simulation.simulate import simulate_batch
from adaptive_ies.studies.scenario import load_scenario
from conftest import REPO

EXAMPLES = sorted((REPO / "examples").glob("*.toml"))
# Chowdhary & Johnson's wing rock weights W* on [1, x0, x1, |x0| x1, |x1| x1, x0^3]; W = -Theta_phi
W_STAR = np.array([0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214])


def _read_csv(path):
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def _simulate(path):
    sc = load_scenario(path)
    ref = sc.reference
    kw = {"t": ref.t, "u_ref": ref.u_ref, "w": ref.w, "x0": sc.x0, "xm0": sc.xm0, "solver": sc.solver}
    if sc.has_state_reference:
        kw["x_ref"] = ref.x_ref
    return sc, simulate_batch([sc.plant], [sc.controller], **kw).runs[0]


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_the_csv_has_one_column_per_gain_equal_to_the_result(example, tmp_path):
    sc, run = _simulate(example)
    m, q = sc.controller.theta0.shape
    run.to_csv(tmp_path / "trajectories.csv")
    header, data = _read_csv(tmp_path / "trajectories.csv")
    assert len(header) == len(set(header))
    gains = [h for h in header if h.startswith("Theta[")]
    assert len(gains) == m * q
    flat = run.theta.reshape(run.t.size, -1)
    for k, label in enumerate(sc.controller.labels):
        # the CSV keeps 10 significant digits: half a unit of the 10th is 5e-10 relative
        np.testing.assert_allclose(data[:, header.index(label)], flat[:, k], rtol=5.01e-10, atol=1e-300, err_msg=label)


def test_wing_rock_csv_carries_the_learned_weight_not_the_fixed_feedback(tmp_path):
    assert main(["simulate", str(REPO / "examples" / "wing_rock.toml"), "--out", str(tmp_path)]) == 0
    header, data = _read_csv(tmp_path / "trajectories.csv")
    features = ["1", "x0", "x1", "abs(x0)*x1", "abs(x1)*x1", "x0**3"]
    learned = np.array([data[-1, header.index(f"Theta[u0;phi:{f}]")] for f in features])
    assert np.linalg.norm(-learned - W_STAR) <= 0.01  # concurrent learning's published result
    # the state feedback is not adapted: it stays at the matching gain B^+ (A_m - A) of the file's
    # A = [[0, 1], [0, 0]], B = [0, 1], A_m = [[0, 1], [-1, -1]]
    np.testing.assert_array_equal(data[:, header.index("Theta[u0;x:x0]")], -1.0)
    np.testing.assert_array_equal(data[:, header.index("Theta[u0;x:x1]")], -1.0)


def _result(state_names, input_names, labels, q=None):
    t = np.array([0.0, 1.0])
    n, m = len(state_names), len(input_names)
    z = np.zeros((2, n))
    return SimulationResult(t=t, x=z, x_r=z, target=z, u=np.zeros((2, m)), theta=np.zeros((2, m, q or len(labels))),
                            metrics=Metrics(mae=np.zeros(n), itae=np.zeros(n), ce_l1=0.0, ce_l2=0.0),
                            state_names=state_names, input_names=input_names, theta_labels=labels)


def test_a_result_with_two_columns_of_one_name_is_refused(tmp_path):
    with pytest.raises(ValidationError, match="two entries named 'T'"):
        _result(("T", "Q"), ("T",), ("Theta[u0;bias]",)).to_csv(tmp_path / "x.csv")
    assert not (tmp_path / "x.csv").exists()
    with pytest.raises(ValidationError, match="3 gains but 2 gain labels"):
        _result(("T",), ("u",), ("a", "b"), q=3).columns()


def test_a_basis_that_lists_a_feature_twice_is_refused_before_it_runs(tmp_path, capsys):
    text = (REPO / "examples" / "scalar_mrac.toml").read_text()
    text = text.replace('use_basis = false\nbasis = "none"', 'use_basis = true\nbasis = ["x0", "x0"]')
    assert 'basis = ["x0", "x0"]' in text
    path = tmp_path / "twice.toml"
    path.write_text(text)
    assert main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'phi:x0'" in err[0], err
    assert not (tmp_path / "out").exists()
