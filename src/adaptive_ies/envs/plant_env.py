"""The plant of a scenario as a Gymnasium environment (``adaptive_ies/GHX-v0`` and any scenario).

One step is one sample period of the reference: the action held over it (zero-order hold), the
actuator model between the action and the plant, the plant integrated by the simulator's
:class:`~adaptive_ies.online.sampled.PlantStepper` (the integrator of
:func:`~adaptive_ies.online.sampled.simulate_sampled`).

Observation ``[x, x_ref, u_ref, w]`` at the current sample (``w`` only when the model has measured
exogenous inputs), in physical units, float64: the measured state (the true state plus the
episode's sensor noise), the state reference, the feed-forward input of the reference and the
exogenous inputs. Action in ``[-1, 1]^m``, mapped affinely onto the actuators' ranges
``u_cmd = lower + (a + 1) / 2 (upper - lower)`` (actions outside are clipped to ``[-1, 1]``).

Reward of the step from sample ``k`` to ``k + 1``::

    r_k = - sum_i |x_{k+1,i} - x_ref_{k+1,i}| / span_i  -  travel_weight * sum_j |u_k,j - u_{k-1},j| / range_j

``span_i``: the range (max - min) of state ``i``'s reference over the whole reference (spec
section 8: the mean of the first term over an episode is the episode's weighted MAE ``wmae``);
``range_j = upper_j - lower_j``; ``u_k`` the applied input (after the actuators; no travel term on
the first step). The true state, not the noisy measurement, is scored.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..exceptions import ValidationError
from ..models.actuators import Actuators, actuator_step, ghx_actuators
from ..models.data import ReferenceTrajectory, load_teds_csv, synthetic_experiment
from ..models.linear import LinearModel, ghx_model
from ..models.plant import GHX_PAPER_SCALINGS, Plant, perturb
from ..online.sampled import PlantStepper
from ..simulation.run_report import state_envelope

__all__ = ["ScenarioEnv", "GHXEnv", "TRAVEL_WEIGHT", "normalise_action", "denormalise_action", "scenario_env"]

#: Default weight of the travel penalty (per full range of an input moved in one step).
TRAVEL_WEIGHT = 0.1

PlantFactory = Callable[[float, Any], Plant]


def denormalise_action(action: Any, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``lower + (a + 1) / 2 (upper - lower)`` of ``a`` clipped to ``[-1, 1]`` [input units]."""
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
    return lower + (a + 1.0) * 0.5 * (upper - lower)


def normalise_action(u: Any, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The action ``2 (u - lower) / (upper - lower) - 1`` that :func:`denormalise_action` maps to ``u``."""
    return 2.0 * (np.asarray(u, dtype=np.float64) - lower) / (upper - lower) - 1.0


class ScenarioEnv(gym.Env):
    """A sampled plant with actuators as a Gymnasium environment (module docstring).

    Parameters
    ----------
    plant_factory : callable ``(mu, theta_nl) -> Plant``
        The plant of an episode for the multiplier ``mu`` (domain randomisation) and the matched
        nonlinearity coefficients ``theta_nl`` (``B_r theta_nl phi(x)``, None: the factory's default).
    reference : ReferenceTrajectory
        Sample times [s] (one step per interval) and references; its ``w`` feeds a model with
        exogenous inputs.
    actuators : Actuators
        Finite magnitude limits (the action's range), rate limits and lags of the inputs.
    mu : float
        Default multiplier of an episode (option ``"mu"`` overrides it).
    episode_length : int, optional
        Steps per episode on a random segment of the reference (seeded by ``reset(seed=...)``);
        None: the whole reference from its first sample.
    noise_std : float or sequence of float
        Default standard deviation of the sensor noise per state [state units] (option ``"noise"``).
    travel_weight : float
        Weight of the travel penalty (module docstring).

    Notes
    -----
    ``reset(options=...)`` takes ``mu`` (float > 0), ``disturbance`` (``theta_nl``: a number times
    the identity, or an (m, p) matrix; 0 removes it), ``noise`` (per-state standard deviation),
    ``start`` (first sample index of the episode) and ``x0`` (initial state, ``x_ref`` at the start
    if omitted). An episode terminates when the state leaves the state envelope
    (:func:`~adaptive_ies.simulation.run_report.state_envelope`; the reward of that step is minus
    the envelope's width in spans, summed over the states) and is truncated at the end of its segment.
    ``info`` holds ``t`` [s], the true state ``x``, the applied input ``u`` and the command ``u_cmd``.
    """

    metadata = {"render_modes": []}

    def __init__(self, plant_factory: PlantFactory, reference: ReferenceTrajectory, actuators: Actuators, *,
                 mu: float = 1.0, episode_length: int | None = None, noise_std: float | Sequence[float] = 0.0,
                 travel_weight: float = TRAVEL_WEIGHT):
        if not isinstance(reference, ReferenceTrajectory):
            raise ValidationError(f"reference: expected a ReferenceTrajectory, got {type(reference).__name__}")
        if not isinstance(actuators, Actuators):
            raise ValidationError(f"actuators: expected Actuators, got {type(actuators).__name__}")
        lo, hi, rate, tau = actuators.kernel_arrays()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValidationError("actuators: the environment needs finite magnitude limits (the action's range)")
        self._factory = plant_factory
        self._plants: dict[tuple[float, bytes], tuple[Plant, PlantStepper]] = {}
        self.reference = reference
        self.actuators = actuators
        self._lo, self._hi, self._rate, self._tau = lo, hi, rate, tau
        self._mu = float(mu)
        plant, _ = self._plant(self._mu, None)
        self.n, self.m, self.k = plant.n_states, plant.n_inputs, plant.n_exogenous
        if reference.x_ref.shape[1] != self.n or reference.u_ref.shape[1] != self.m:
            raise ValidationError(f"reference has {reference.x_ref.shape[1]} states and {reference.u_ref.shape[1]} "
                                  f"inputs; the plant has {self.n} and {self.m}")
        if self.k and getattr(reference, "w", None) is None:
            raise ValidationError(f"reference: the plant has {self.k} exogenous inputs; give a reference with w")
        self._w = None if not self.k else np.asarray(reference.w, dtype=float)
        N = reference.t.size
        if episode_length is not None and not (isinstance(episode_length, int) and 1 <= episode_length <= N - 1):
            raise ValidationError(f"episode_length: expected an integer in [1, {N - 1}], got {episode_length!r}")
        self.episode_length = episode_length
        self.noise_std = self._noise(noise_std)
        if not (np.isfinite(travel_weight) and travel_weight >= 0):
            raise ValidationError(f"travel_weight: expected a number >= 0, got {travel_weight!r}")
        self.travel_weight = float(travel_weight)
        xr = reference.x_ref
        self.spans = np.maximum(xr.max(axis=0) - xr.min(axis=0), 1e-12)
        self.envelope = state_envelope(xr)
        # observation bounds: the envelope for x and x_ref, the references' own ranges widened for u_ref and w
        env_lo, env_hi = self.envelope
        lows, highs = [env_lo, env_lo], [env_hi, env_hi]
        for arr in (reference.u_ref,) + ((self._w,) if self.k else ()):
            a_lo, a_hi = state_envelope(arr)
            lows.append(a_lo)
            highs.append(a_hi)
        self.observation_space = spaces.Box(np.concatenate(lows), np.concatenate(highs), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.m,), dtype=np.float64)
        self._k = self._k_end = 0
        self._x = np.zeros(self.n)
        self._u: np.ndarray | None = None
        self._stepper: PlantStepper | None = None
        self._noise_now = self.noise_std

    @classmethod
    def from_scenario(cls, scenario: Any, **kwargs: Any) -> "ScenarioEnv":
        """The environment of a scenario file (or a parsed :class:`~adaptive_ies.studies.scenario.Scenario`).

        The plant, reference and ``[actuators]`` table (required, with finite limits) are the
        scenario's; the option ``mu`` re-applies the scenario's ``[plant] entries`` (the paper's
        GHX entries by default) to its nominal model, and ``disturbance`` replaces its ``theta_nl``.
        ``kwargs`` go to :class:`ScenarioEnv` (``mu`` defaults to the scenario's multiplier).
        """
        import tomllib
        from pathlib import Path

        from ..models.plant import parse_entry
        from ..studies.scenario import Scenario, load_scenario

        doc: dict[str, Any] = {}
        if not isinstance(scenario, Scenario):
            path = Path(scenario)
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
            scenario = load_scenario(path)
        if scenario.actuators is None:
            raise ValidationError("scenario: the environment needs an [actuators] table with finite limits")
        table = doc.get("plant", {})
        base = scenario.plant
        entries = [parse_entry(e) for e in table["entries"]] if "entries" in table else list(GHX_PAPER_SCALINGS)
        by_multiplier = "multiplier" in table
        mu0 = float(table.get("multiplier", 1.0))

        def make(mu: float, theta: Any) -> Plant:
            if mu == mu0:
                model = base.model
            elif by_multiplier:
                model = perturb(base.nominal, mu, entries)
            else:
                raise ValidationError("mu: this scenario's plant is given by matrices, not by [plant] multiplier")
            return Plant(model, base.nominal, theta_nl=base.theta_nl if theta is None else theta, basis=base.basis,
                         disturbance=base.disturbance, name=base.name)

        kwargs.setdefault("mu", mu0)
        return cls(make, scenario.reference, scenario.actuators, **kwargs)

    # ------------------------------------------------------------------ helpers
    def _noise(self, value: Any) -> np.ndarray:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (self.n,)).copy() if np.ndim(value) == 0 else \
            np.asarray(value, dtype=float).reshape(-1)
        if arr.shape != (self.n,) or not np.all(np.isfinite(arr) & (arr >= 0)):
            raise ValidationError(f"noise: expected {self.n} standard deviations >= 0, got {np.ravel(value).tolist()}")
        return arr

    def _plant(self, mu: float, theta: Any) -> tuple[Plant, PlantStepper]:
        if not (np.isfinite(mu) and mu > 0):
            raise ValidationError(f"mu: expected a multiplier > 0, got {mu!r}")
        key = (float(mu), b"" if theta is None else np.asarray(theta, float).tobytes() + bytes(np.shape(theta)))
        if key not in self._plants:
            plant = self._factory(float(mu), theta)
            self._plants[key] = (plant, PlantStepper([plant]))
        return self._plants[key]

    def _observe(self) -> np.ndarray:
        k = self._k
        x = self._x + (self.np_random.normal(size=self.n) * self._noise_now if np.any(self._noise_now) else 0.0)
        parts = [x, self.reference.x_ref[k], self.reference.u_ref[k]] + ([self._w[k]] if self.k else [])
        obs = np.concatenate(parts).astype(np.float64)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    # ------------------------------------------------------------------ the Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (see the class notes for ``options``); returns ``(obs, info)``."""
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"mu", "disturbance", "noise", "start", "x0"}
        if unknown:
            raise ValidationError(f"reset options: unknown {sorted(unknown)}; use mu, disturbance, noise, start, x0")
        theta = opts.get("disturbance")
        if theta is not None and np.ndim(theta) == 0:
            theta = float(theta) * np.eye(self.m, self._plant(self._mu, None)[0].basis.size)
        _, self._stepper = self._plant(float(opts.get("mu", self._mu)), theta)
        self._noise_now = self._noise(opts["noise"]) if "noise" in opts else self.noise_std
        N = self.reference.t.size
        if "start" in opts:
            start = opts["start"]
            if not (isinstance(start, (int, np.integer)) and 0 <= start < N - 1):
                raise ValidationError(f"start: expected a sample index in [0, {N - 2}], got {start!r}")
            k0 = int(start)
        elif self.episode_length is not None:
            k0 = int(self.np_random.integers(0, N - self.episode_length))
        else:
            k0 = 0
        self._k = k0
        self._k_end = N - 1 if self.episode_length is None else min(N - 1, k0 + self.episode_length)
        x0 = opts.get("x0")
        self._x = self.reference.x_ref[k0].astype(float).copy() if x0 is None else \
            np.asarray(x0, dtype=float).reshape(self.n).copy()
        if not np.all(np.isfinite(self._x)):
            raise ValidationError("x0: give finite numbers")
        self._u = None
        return self._observe(), {"t": float(self.reference.t[k0]), "x": self._x.copy()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the action over one sample period; returns ``(obs, reward, terminated, truncated, info)``."""
        if self._stepper is None:
            raise ValidationError("step: call reset() first")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.m,) or not np.all(np.isfinite(a)):
            raise ValidationError(f"action: expected {self.m} finite numbers, got {np.ravel(action).tolist()}")
        k = self._k
        t = self.reference.t
        u_cmd = denormalise_action(a, self._lo, self._hi)
        if self._u is None:  # the actuator starts where the first command puts it, within its limits
            u = np.clip(u_cmd, self._lo, self._hi)
            travel = 0.0
        else:
            u = np.empty(self.m)
            actuator_step(self._u.copy(), u_cmd.copy(), self._lo, self._hi, self._rate, self._tau,
                          float(t[k + 1] - t[k]), u)
            travel = float(np.sum(np.abs(u - self._u) / (self._hi - self._lo)))
        w0, w1 = (self._w[k], self._w[k + 1]) if self.k else (None, None)
        x_new = self._stepper.advance(float(t[k]), float(t[k + 1]), self._x[None, :], u[None, :], w0, w1)[0]
        self._k = k + 1
        self._x, self._u = x_new, u
        lo, hi = self.envelope
        terminated = bool(not np.all(np.isfinite(x_new)) or np.any(x_new < lo) or np.any(x_new > hi))
        if terminated:
            reward = -float(np.sum((hi - lo) / self.spans))  # the whole envelope's worth of error, once
        else:
            err = float(np.sum(np.abs(x_new - self.reference.x_ref[self._k]) / self.spans))
            reward = -err - self.travel_weight * travel
        truncated = bool(not terminated and self._k >= self._k_end)
        info = {"t": float(t[self._k]), "x": x_new.copy(), "u": u.copy(), "u_cmd": u_cmd}
        return self._observe(), reward, terminated, truncated, info


@functools.lru_cache(maxsize=1)
def _synthetic_reference() -> ReferenceTrajectory:
    """The reference of the embedded synthetic experiment, generated once per process (it is deterministic)."""
    return synthetic_experiment().reference()


def _ghx_factory(nominal: LinearModel, scalings: Sequence[Any]) -> PlantFactory:
    def make(mu: float, theta: Any) -> Plant:
        return Plant(perturb(nominal, mu, scalings), nominal, theta_nl=theta, name=f"GHX (mu={mu:g})")
    return make


class GHXEnv(ScenarioEnv):
    """The TEDS glycol heat exchanger (spec section 2) as ``adaptive_ies/GHX-v0``.

    Parameters
    ----------
    data : str or path, optional
        A TEDS-format CSV (e.g. ``../shared/data/teds/experiment_ghx_formatted.csv``) whose
        Savitzky–Golay reference (spec section 3) the episodes follow; the embedded synthetic
        experiment (labelled synthetic) if omitted.
    mu : float
        Default multiplier of the paper's perturbation (spec section 4); 1.0 is the nominal model.
    n_samples : int, optional
        Use only the first ``n_samples`` samples of the reference.
    actuators : Actuators, optional
        :func:`~adaptive_ies.models.actuators.ghx_actuators` (PV006 in [0, 1], pump in
        [0.15, 0.85] kg/s, rate limits 0.6 /s and 0.1 kg/s per s) if omitted.
    **kwargs
        ``episode_length``, ``noise_std``, ``travel_weight`` of :class:`ScenarioEnv`.
    """

    def __init__(self, data: Any = None, *, mu: float = 1.5, n_samples: int | None = None,
                 actuators: Actuators | None = None, **kwargs: Any):
        ref = _synthetic_reference() if data is None else load_teds_csv(data).reference()
        if n_samples is not None:
            if not (isinstance(n_samples, int) and 2 <= n_samples <= ref.t.size):
                raise ValidationError(f"n_samples: expected an integer in [2, {ref.t.size}], got {n_samples!r}")
            ref = ref.truncate(n_samples)
        self.synthetic = data is None
        self.nominal = ghx_model()
        super().__init__(_ghx_factory(self.nominal, GHX_PAPER_SCALINGS), ref, actuators or ghx_actuators(), mu=mu,
                         **kwargs)


def scenario_env(scenario: Any, **kwargs: Any) -> ScenarioEnv:
    """:meth:`ScenarioEnv.from_scenario`, the entry point of ``adaptive_ies/Scenario-v0``
    (``gymnasium.make("adaptive_ies/Scenario-v0", scenario="path.toml", episode_length=600)``)."""
    return ScenarioEnv.from_scenario(scenario, **kwargs)
