"""The measurement-noise model (issue 22, item 4) against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_toeplitz
from scipy.signal import lfilter, welch

from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.data import Experiment, synthetic_experiment
from adaptive_ies.models.noise import NoiseModel, estimate_noise, estimate_noise_details, fit_ar

#: A smooth AR(2) (a resonance near 0.02 Hz) and a rough AR(1), the kinds the experiment shows.
AR2 = np.array([1.9, -0.92])
AR1 = np.array([0.6])


def _model() -> NoiseModel:
    return NoiseModel((AR2, AR1), np.array([0.01, 0.5]), dt=1.0, state_names=("a", "b"))


def _ar_variance(a: np.ndarray, s: float) -> float:
    """gamma_0 of an AR(p) by the impulse response: sum_k h_k^2 s^2 (independent of the Lyapunov form)."""
    h = lfilter([1.0], np.concatenate([[1.0], -a]), np.r_[1.0, np.zeros(20000)])
    return float(s ** 2 * np.sum(h ** 2))


def test_draw_has_the_model_psd_by_welch():
    m = _model()
    z = m.sample(2 ** 17, np.random.default_rng(1), runs=4)
    f, p = welch(z, fs=1.0, nperseg=2048, axis=1)
    p = p.mean(axis=0)  # (F, n)
    band = (f > 4 / 2048) & (f < 0.49)  # the lowest bins carry Welch's leakage bias
    ratio = p[band] / m.psd(f[band])
    # 4 x 127 averaged segments: each bin's relative standard error is about 4 %; the band's mean is tighter
    assert np.all(np.abs(np.log(ratio)) < 0.25)
    assert np.all(np.abs(np.mean(ratio, axis=0) - 1.0) < 0.02)


def test_psd_integrates_to_the_variance_of_the_impulse_response():
    m = _model()
    f = np.linspace(0.0, 0.5, 400001)
    var = np.trapezoid(m.psd(f), f, axis=0)
    ref = [_ar_variance(AR2, 0.01), _ar_variance(AR1, 0.5)]
    np.testing.assert_allclose(var, ref, rtol=1e-3)
    np.testing.assert_allclose(m.std ** 2, ref, rtol=1e-8)


def test_sample_variance_within_its_confidence_band_and_stationary_from_the_start():
    m = _model()
    z = m.sample(4000, np.random.default_rng(7), runs=300)
    ref = np.array([_ar_variance(AR2, 0.01), _ar_variance(AR1, 0.5)])
    v = z.var(axis=1)  # (runs, n): independent draws, so their spread gives the band
    se = v.std(axis=0, ddof=1) / np.sqrt(v.shape[0])
    assert np.all(np.abs(v.mean(axis=0) - ref) < 4 * se)
    # started in the stationary law: the first samples already have the stationary variance
    first = z[:, 0, :]
    assert np.all(np.abs(first.var(axis=0) / ref - 1.0) < 4 * np.sqrt(2 / first.shape[0]))


def test_fit_recovers_ar_coefficients_and_independent_yule_walker_agrees():
    m = _model()
    z = m.sample(200_000, np.random.default_rng(3))
    for i, (a_true, s_true) in enumerate(zip((AR2, AR1), (0.01, 0.5))):
        a, s, info = fit_ar(z[:, i])
        assert info["order"] >= a_true.size
        np.testing.assert_allclose(a[:a_true.size], a_true, atol=0.02)
        assert abs(s / s_true - 1) < 0.01
        # Yule-Walker with scipy's Toeplitz solver on the same draw, at the true order
        y = z[:, i] - z[:, i].mean()
        p = a_true.size
        c = np.array([y[:y.size - k] @ y[k:] for k in range(p + 1)]) / y.size
        np.testing.assert_allclose(solve_toeplitz(c[:p], c[1:]), a_true, atol=0.02)


def test_same_seed_same_bytes_and_another_seed_differs():
    m = _model()
    a = m.sample(500, np.random.default_rng(11), runs=2)
    b = m.sample(500, np.random.default_rng(11), runs=2)
    c = m.sample(500, np.random.default_rng(12), runs=2)
    assert a.tobytes() == b.tobytes() and not np.array_equal(a, c)
    assert a.shape == (2, 500, 2) and m.sample(5, np.random.default_rng(0)).shape == (5, 2)


def test_estimate_on_an_experiment_of_known_noise():
    """An experiment whose states are slow smooth curves plus AR noise: the estimate finds the noise."""
    t = np.arange(20000.0)
    truth = _model()
    noise = truth.sample(t.size, np.random.default_rng(5))
    smooth = np.column_stack([0.3 + 0.1 * np.sin(2 * np.pi * t / 20000), 50 + 20 * np.cos(2 * np.pi * t / 15000)])
    exp = Experiment(t=t, x=smooth + noise, u=np.zeros((t.size, 2)), source="test")
    m, details = estimate_noise_details(exp)
    f = np.linspace(0.005, 0.49, 200)
    # the filter (window 501) removes a little of the lowest frequencies; above them the spectra agree
    assert np.all(np.abs(np.log(m.psd(f) / truth.psd(f))) < 0.35)
    np.testing.assert_allclose(m.std, truth.std, rtol=0.1)
    assert abs(details["cross_correlation"][0][1]) < 0.05


def test_embedded_default_data_gives_a_model():
    """Without ../shared the deploy study estimates from the embedded synthetic experiment."""
    exp = synthetic_experiment()
    m = estimate_noise(exp)
    r = exp.x - exp.reference().x_ref
    np.testing.assert_allclose(m.residual_std, r.std(axis=0))
    assert np.all(np.abs(m.std / r.std(axis=0) - 1) < 0.5) and "synthetic" in m.source


@pytest.mark.parametrize("kwargs, words", [
    ({"ar": (np.array([1.01]),), "innovation_std": [1.0]}, "not stationary"),
    ({"ar": (np.array([0.5]),), "innovation_std": [-1.0]}, ">= 0"),
    ({"ar": (np.array([0.5]),), "innovation_std": [1.0, 2.0]}, "one innovation_std per state"),
    ({"ar": (np.array([0.5]),), "innovation_std": [1.0], "dt": 0.0}, "dt must be"),
])
def test_bad_models_say_what_is_wrong(kwargs, words):
    with pytest.raises(ValidationError, match=words):
        NoiseModel(**kwargs)


def test_sample_refuses_a_legacy_seed():
    with pytest.raises(ValidationError, match="numpy.random.Generator"):
        _model().sample(10, 42)  # type: ignore[arg-type]
