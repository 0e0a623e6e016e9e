"""The paper's GHX study: its cases, controllers and presets, ready to simulate.

Two cases (spec section 4), each at a multiplier mu (1.5 in the paper):

* ``no_disturbance``: the perturbed plant (A[1,0]/mu, B[1,0]/mu, B[1,1]/mu, D[1]*mu);
* ``matched_disturbance``: the same plus ``B_r theta_lr sin(x)`` with ``theta_lr = I``.

Four controllers in each: ``lqr_nominal`` (LQR on the nominal model), ``lqr_perturbed``,
``mrac`` (implicit D) and ``mrac_explicit_d``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..control.lqr import LQRTracker
from ..control.mrac import Controller, MRACSettings, lqr_controller, mrac_controller
from ..exceptions import ValidationError
from ..models.actuators import Actuators, ghx_actuators
from ..models.basis import named_basis
from ..models.data import ReferenceTrajectory
from ..models.linear import LinearModel, ghx_model
from ..models.plant import GHX_PAPER_SCALINGS, EntryScaling, Plant, perturb
from ..simulation.integrate import SolverOptions
from ..simulation.results import BatchResult, SimulationResult
from ..simulation.run_report import actuator_block, feasibility_block, json_safe
from ..simulation.simulate import simulate_batch

__all__ = ["StudyPreset", "load_preset", "CASES", "CONTROLLERS", "StudyCase", "ghx_case", "run_cases",
           "deployment_metrics", "outside_shares"]

CASES = ("no_disturbance", "matched_disturbance")
CONTROLLERS = ("lqr_nominal", "lqr_perturbed", "mrac", "mrac_explicit_d")


@dataclass(frozen=True)
class StudyPreset:
    """Hyper-parameters of the study.

    Parameters
    ----------
    name : str
        ``"paper"``, ``"tuned"`` or a user label.
    Q, R : float
        LQR weights (times identity).
    gamma : float
        Adaptation gain Gamma (times identity).
    q_lyap : float
        Lyapunov weight Q_lyap (times identity).
    sigma : float
        sigma-modification [1/s].
    extra : dict
        Anything else stored with the preset (e.g. the search that found it).
    """

    name: str
    Q: float = 10.0
    R: float = 1000.0
    gamma: float = 1e-4
    q_lyap: float = 1e-6
    sigma: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The hyper-parameters as a JSON-ready mapping."""
        return {"Q": self.Q, "R": self.R, "gamma": self.gamma, "q_lyap": self.q_lyap, "sigma": self.sigma}

    @classmethod
    def from_dict(cls, doc: dict[str, Any], name: str | None = None) -> "StudyPreset":
        """Build from a mapping with the keys of :meth:`to_dict` (others go to ``extra``)."""
        keys = ("Q", "R", "gamma", "q_lyap", "sigma")
        unknown = sorted(set(doc) - set(keys) - PRESET_RECORDS)
        if unknown:
            raise ValidationError(f"preset: unknown key(s) {', '.join(map(repr, unknown))}; a preset takes "
                                  f"{', '.join(keys)} (and {', '.join(sorted(PRESET_RECORDS))} as records)")
        try:
            values = {k: float(doc[k]) for k in keys if k in doc}
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"preset: hyper-parameters must be numbers ({exc})") from None
        extra = {k: v for k, v in doc.items() if k not in keys and k != "name"}
        return cls(name=name or str(doc.get("name", "custom")), extra=extra, **values)


#: Keys a preset file may hold beside its hyper-parameters: what it is and how it was found.
PRESET_RECORDS = frozenset({"name", "description", "search"})


def load_preset(name: str) -> StudyPreset:
    """Load a preset shipped with the package (``paper`` or ``tuned``) or a preset JSON file.

    Parameters
    ----------
    name : str
        ``"paper"``, ``"tuned"``, or the path of a ``.json`` file such as ``adaptive-ies tune`` writes.
    """
    path = Path(name)
    if path.suffix == ".json":
        from ..io import read_json

        doc = read_json(path, "preset file")
        if not isinstance(doc, dict):
            raise ValidationError(f"preset file {path}: expected a JSON object with Q, R, gamma, q_lyap, sigma")
        return StudyPreset.from_dict(doc, name=path.stem)
    try:
        text = resources.files("adaptive_ies").joinpath("presets").joinpath(f"{name}.json").read_text(encoding="utf-8")
    except (FileNotFoundError, OSError):
        raise ValidationError(f"unknown preset {name!r}; use 'paper', 'tuned' or a preset .json file") from None
    return StudyPreset.from_dict(json.loads(text), name=name)


@dataclass(frozen=True, eq=False)
class StudyCase:
    """One case of the study: the plants and the resolved controllers, by controller name."""

    case: str
    multiplier: float
    nominal: LinearModel
    perturbed: LinearModel
    tracker: LQRTracker
    plants: dict[str, Plant]
    controllers: dict[str, Controller]


def ghx_case(
    case: str = "no_disturbance",
    multiplier: float = 1.5,
    preset: StudyPreset | None = None,
    *,
    nominal: LinearModel | None = None,
    scalings: tuple[EntryScaling, ...] = GHX_PAPER_SCALINGS,
    theta_lr: Any = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    tracker: LQRTracker | None = None,
) -> StudyCase:
    """Build one case of the paper's study.

    Parameters
    ----------
    case : {"no_disturbance", "matched_disturbance"}
        Without or with the matched nonlinearity ``B_r theta_lr sin(x)``.
    multiplier : float
        mu of the perturbation.
    preset : StudyPreset, optional
        Hyper-parameters (the paper's if omitted).
    nominal : LinearModel, optional
        The nominal model (the GHX SINDyC model if omitted).
    theta_lr : array_like, optional
        The matched nonlinearity's coefficients for the ``matched_disturbance`` case (identity).
    controllers : tuple of str
        Which of :data:`CONTROLLERS` to build.
    tracker : LQRTracker, optional
        The LQR design on the nominal model with the preset's ``Q`` and ``R``, to share between
        cases (it does not depend on the case or mu; designed here if omitted). Its model is the
        nominal model when ``nominal`` is omitted.
    """
    if case not in CASES:
        raise ValidationError(f"unknown case {case!r}; use one of {', '.join(CASES)}")
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise ValidationError(f"unknown controller(s) {', '.join(unknown)}; use {', '.join(CONTROLLERS)}")
    preset = preset or load_preset("paper")
    if tracker is not None and nominal is not None and tracker.model is not nominal:
        raise ValidationError("ghx_case: the tracker was designed on another model than nominal; give one of them")
    nominal = nominal or (tracker.model if tracker is not None else ghx_model())
    n, m = nominal.n_states, nominal.n_inputs
    basis = named_basis("sin", n)
    tracker = tracker or LQRTracker(nominal, preset.Q, preset.R)
    pert = perturb(nominal, multiplier, scalings)
    theta = np.zeros((m, n)) if case == "no_disturbance" else (np.eye(m, n) if theta_lr is None else theta_lr)
    perturbed_plant = Plant(pert, nominal, theta_nl=theta, basis=basis, name=f"perturbed ({case})")
    plants, ctrls = {}, {}
    for name in controllers:
        if name == "lqr_nominal":
            plants[name], ctrls[name] = Plant.nominal_plant(nominal), lqr_controller(tracker, basis)
            ctrls[name] = _renamed(ctrls[name], name)
        elif name == "lqr_perturbed":
            plants[name], ctrls[name] = perturbed_plant, _renamed(lqr_controller(tracker, basis), name)
        else:
            settings = MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma,
                                    explicit_d=(name == "mrac_explicit_d"), basis=basis)
            plants[name] = perturbed_plant
            ctrls[name] = mrac_controller(perturbed_plant, settings, tracker=tracker, name=name)
    return StudyCase(case, float(multiplier), nominal, pert, tracker, plants, ctrls)


def _renamed(c: Controller, name: str) -> Controller:
    from dataclasses import replace

    return replace(c, name=name)


def run_cases(
    cases: list[StudyCase],
    reference: ReferenceTrajectory,
    *,
    solver: SolverOptions = SolverOptions(),
    keep_trajectories: bool = True,
) -> tuple[list[tuple[StudyCase, str, int]], BatchResult]:
    """Simulate every controller of every case in one batch.

    Returns
    -------
    index : list of (StudyCase, controller name, batch index)
        Where each run stands in ``result``.
    result : BatchResult
        Metrics, divergence flags and (optionally) trajectories.
    """
    index, plants, ctrls = [], [], []
    for c in cases:
        for name, ctrl in c.controllers.items():
            index.append((c, name, len(plants)))
            plants.append(c.plants[name])
            ctrls.append(ctrl)
    result: BatchResult = simulate_batch(plants, ctrls, reference, solver=solver, keep_trajectories=keep_trajectories)
    return index, result


def deployment_metrics(run: SimulationResult, plant: Plant, reference: ReferenceTrajectory,
                       actuators: Actuators | None = None) -> dict[str, Any]:
    """What one controller's run asks of the actuators, and whether its task fits them at all.

    Parameters
    ----------
    run : SimulationResult
        The run (its inputs ``u`` at the samples; the study does not clip them, so
        ``time_at_limit`` is the share of the samples at or beyond a limit).
    plant : Plant
        The plant it ran on (for the exact-tracking input).
    reference : ReferenceTrajectory
        The reference it tracked.
    actuators : Actuators, optional
        The limits; the GHX defaults :func:`~adaptive_ies.models.actuators.ghx_actuators` if omitted.

    Returns
    -------
    dict
        ``actuators`` (per input ``travel``, ``time_at_limit``, ``peak_rate``, ``hf_share``, ``u_min``,
        ``u_max``, ``fraction_outside`` and the limits; ``fraction_outside`` overall) and
        ``feasibility`` (``feasible_fraction``, the exact-tracking input's range per input).
    """
    act, source = (ghx_actuators(), "ghx_actuators()") if actuators is None else (actuators, "given")
    block = actuator_block(run.t, run.u, act, source, run.input_names)
    per_input, overall = outside_shares(run.u, act)
    for name, share in zip(block["inputs"], per_input):
        block["inputs"][name]["fraction_outside"] = share
    block["fraction_outside"] = overall
    return json_safe({"actuators": block, "feasibility": feasibility_block(plant, reference, act)})


#: An input beyond a limit by more than this share of its range counts as outside it.
OUTSIDE_TOL = 1e-9


def outside_shares(u: Any, actuators: Actuators) -> tuple[list[float], float]:
    """Share of the samples whose input lies outside the actuators' magnitude range.

    Parameters
    ----------
    u : array_like (N, m)
        Inputs at the samples [input units] (the paper's study does not clip them).
    actuators : Actuators
        The range ``[lower, upper]`` per input; beyond it by more than :data:`OUTSIDE_TOL` of the
        range (or of 1 where the range is infinite) counts as outside.

    Returns
    -------
    per_input : list of float
        The share per input.
    overall : float
        The share of the samples with at least one input outside.
    """
    u = np.asarray(u, float)
    lo, hi = np.asarray(actuators.lower, float), np.asarray(actuators.upper, float)
    if u.ndim != 2 or u.shape[1] != lo.size:
        raise ValidationError(f"outside_shares: u must have shape (N, {lo.size}), got {u.shape}")
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    out = (u < lo - OUTSIDE_TOL * width) | (u > hi + OUTSIDE_TOL * width)
    return out.mean(axis=0).tolist(), float(np.any(out, axis=1).mean())
