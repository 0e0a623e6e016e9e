"""The plant as a Gymnasium environment (adaptive_ies.envs): Gymnasium's own checker, an LQR episode
against simulate_sampled with the same actuators, the options and the vectorised form."""

import warnings

import numpy as np
import pytest
import scipy.linalg

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from adaptive_ies import LQRTracker, Plant, ghx_model, lqr_controller, perturb  # noqa: E402
from adaptive_ies.envs import ENV_ID, SCENARIO_ENV_ID, GHXEnv, ScenarioEnv, normalise_action  # noqa: E402
from adaptive_ies.models.actuators import ghx_actuators  # noqa: E402
from adaptive_ies.online.sampled import simulate_sampled  # noqa: E402

N_SAMPLES = 400


def _lqr_gain():
    """K = R^-1 B^T P from scipy's Riccati solver (Q = 10 I, R = 1000 I on the nominal GHX)."""
    nom = ghx_model()
    P = scipy.linalg.solve_continuous_are(nom.A, nom.B, 10.0 * np.eye(2), 1000.0 * np.eye(2))
    return nom.B.T @ P / 1000.0


def _lqr_policy(env):
    K = _lqr_gain()
    lo, hi = env.actuators.lower, env.actuators.upper

    def policy(obs):
        x, x_ref, u_ref = obs[:2], obs[2:4], obs[4:6]
        return normalise_action(-K @ (x - x_ref) + u_ref, lo, hi)
    return policy


def test_gymnasium_env_checker_passes_without_warnings():
    env = gym.make(ENV_ID, n_samples=N_SAMPLES, episode_length=50, noise_std=[0.004, 1.6])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    msgs = [str(w.message) for w in caught if "render" not in str(w.message).lower()]
    assert msgs == []
    assert env.unwrapped.synthetic


@pytest.mark.parametrize("mu, theta", [(1.5, 0.0), (1.0, 0.1)])
def test_an_lqr_episode_equals_simulate_sampled_with_the_same_actuators(mu, theta):
    env = GHXEnv(n_samples=N_SAMPLES)
    obs, _ = env.reset(seed=0, options={"mu": mu, "disturbance": theta})
    policy = _lqr_policy(env)
    xs, us, rewards = [], [], []
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(policy(obs))
        xs.append(info["x"])
        us.append(info["u"])
        rewards.append(r)
        done = term or trunc
    assert not term and len(xs) == N_SAMPLES - 1
    nom = ghx_model()
    plant = Plant(perturb(nom, mu), nom, theta_nl=theta * np.eye(2))
    ref = env.reference
    res = simulate_sampled([plant], [lqr_controller(LQRTracker(nom, 10.0, 1000.0))], ref, actuators=ghx_actuators())
    run = res.runs[0]
    span = ref.x_ref.max(axis=0) - ref.x_ref.min(axis=0)
    assert np.max(np.abs(np.array(xs) - run.x[1:]) / span) < 1e-9
    assert np.max(np.abs(np.array(us) - run.u[:-1])) < 1e-9
    # the actuators acted: the valve sat at a limit somewhere and the rate limit bound
    lo, hi = ghx_actuators().lower, ghx_actuators().upper
    assert np.any(np.isclose(run.u, lo) | np.isclose(run.u, hi))
    # the tracking term of the reward is the span-weighted error of spec section 8
    err = np.sum(np.abs(np.array(xs) - ref.x_ref[1:]) / span, axis=1)
    travel = np.r_[0.0, np.sum(np.abs(np.diff(np.array(us), axis=0)) / (hi - lo), axis=1)]
    assert np.allclose(rewards, -err - 0.1 * travel, rtol=1e-12, atol=1e-15)


def test_options_noise_segments_and_seeds():
    env = GHXEnv(n_samples=N_SAMPLES, episode_length=100)
    o1, i1 = env.reset(seed=3, options={"noise": [0.01, 2.0]})
    o2, i2 = env.reset(seed=3, options={"noise": [0.01, 2.0]})
    assert np.array_equal(o1, o2) and i1["t"] == i2["t"]
    starts = {env.reset(seed=s)[1]["t"] for s in range(8)}
    assert len(starts) > 1  # random segments
    env.reset(seed=5, options={"noise": [0.01, 2.0], "start": 0})
    dev = []
    a = np.zeros(2)
    for _ in range(99):
        obs, *_, info = env.step(a)
        dev.append(obs[:2] - info["x"])
    sd = np.std(dev, axis=0)
    assert np.allclose(sd, [0.01, 2.0], rtol=0.25)
    with pytest.raises(Exception, match="unknown"):
        env.reset(options={"gain": 2})
    with pytest.raises(Exception, match="action"):
        env.step([np.nan, 0.0])


def test_vectorised_rollouts_equal_the_single_environments():
    seeds = [1, 2, 3]
    vec = gym.make_vec(ENV_ID, num_envs=len(seeds), vectorization_mode="sync", n_samples=N_SAMPLES,
                       episode_length=40, noise_std=[0.004, 1.6])
    single = GHXEnv(n_samples=N_SAMPLES, episode_length=40, noise_std=[0.004, 1.6])
    policy = _lqr_policy(single)
    obs, _ = vec.reset(seed=seeds)
    batch = [obs]
    for _ in range(10):
        obs, *_ = vec.step(np.array([policy(o) for o in obs]))
        batch.append(obs)
    for i, s in enumerate(seeds):
        o, _ = single.reset(seed=s)
        assert np.array_equal(o, batch[0][i])
        for k in range(10):
            o, *_ = single.step(policy(o))
            assert np.array_equal(o, batch[k + 1][i])
    vec.close()


def test_a_scenario_file_as_an_environment(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("""
[nominal]
model = "ghx"
[plant]
multiplier = 1.2
[reference]
kind = "lqr"
data = "synthetic"
n_samples = 200
[controller]
kind = "lqr"
[actuators]
preset = "ghx"
""")
    env = ScenarioEnv.from_scenario(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(SCENARIO_ENV_ID, scenario=str(path), episode_length=20).unwrapped)
    assert [str(w.message) for w in caught if "render" not in str(w.message).lower()] == []
    obs, _ = env.reset(seed=0, options={"mu": 1.4})
    obs, r, term, trunc, _ = env.step(np.zeros(2))
    assert obs.shape == (6,) and np.isfinite(r) and not term
    assert env._stepper is not env._plant(1.2, None)[1]
    path.write_text(path.read_text().replace('[actuators]\npreset = "ghx"\n', ""))
    with pytest.raises(Exception, match="actuators"):
        ScenarioEnv.from_scenario(path)


def test_a_model_with_exogenous_inputs_observes_them(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text("""
[nominal]
A = [[-1.27006037e-03, 0.0], [-1.67511974e+00, -4.89615042e-03]]
B = [[-0.00083076, 0.00462962], [0.51405729, 0.57604899]]
D = [-0.0022987, 0.68611759]
E = [[0.0, 0.0], [0.02, -0.01]]
exogenous = ["T_pump_in", "T_heater_out"]
[plant]
multiplier = 1.5
[reference]
kind = "lqr"
data = "synthetic"
exogenous = ["T_pump_in", "T_heater_out"]
n_samples = 100
[controller]
kind = "lqr"
[actuators]
preset = "ghx"
""")
    env = ScenarioEnv.from_scenario(path, episode_length=20)
    obs, info = env.reset(seed=1, options={"start": 10})
    assert obs.shape == (8,) and np.array_equal(obs[6:], env.reference.w[10])
    obs, *_ = env.step(np.zeros(2))
    assert np.array_equal(obs[6:], env.reference.w[11])
