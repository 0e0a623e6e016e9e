"""The search behind the ``tuned`` preset: a log grid over Gamma, Q_lyap and sigma.

Objective and constraint (on the experiment, both cases of the study, mu = 1.5):

* minimise the mean normalised MAE over both states, both cases and both MRAC variants
  (``mrac``, ``mrac_explicit_d``);
* subject to a normalised CE of each MRAC run of at most ``ce_bounds[case]`` (the paper's
  trade-off: 2.6 without and 4.0 with the matched disturbance);
* and, optionally (:class:`EffortLimits`), to a largest actuator travel and peak rate per input of
  each MRAC run, measured on its inputs at the data samples
  (:mod:`~adaptive_ies.simulation.actuator_metrics`): CE, an integral of ``||u||_1``, cannot tell a
  chattering valve from a still one; travel and peak rate can. A candidate over a limit is
  infeasible (its ``violations`` say where) and never chosen.

Why the grid collapses: with scalar weights, ``P_l`` is linear in ``Q_lyap`` and the adaptive law
uses only ``G = Gamma B_r^T P_l``, so two points with the same product ``Gamma * Q_lyap`` give the
same closed loop. Each distinct product (with each sigma) is simulated once, and every
``(Gamma, Q_lyap)`` pair is reported with its product's result. Candidates sharing a product are
batched together (they have about the same stiffness, so the shared step size suits them all).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from ..models.data import Experiment
from ..simulation.actuator_metrics import peak_rate, travel
from .study import CASES, StudyPreset, ghx_case, run_cases

__all__ = ["CE_BOUNDS", "DEFAULT_GRID", "PAPER_NMAE", "EffortLimits", "TuneGrid", "TuneResult", "pareto_front", "tune"]

ADAPTIVE = ("mrac", "mrac_explicit_d")
#: The paper's trade-off: normalised CE of the adaptive controllers.
CE_BOUNDS = {"no_disturbance": 2.6, "matched_disturbance": 4.0}
#: The paper's normalised MAE (m_dot_bypass, Q_ghx) of the adaptive controllers: the target.
PAPER_NMAE = {
    "no_disturbance": {"mrac": (1.208, 4.239), "mrac_explicit_d": (1.134, 2.915)},
    "matched_disturbance": {"mrac": (1.311, 4.525), "mrac_explicit_d": (1.194, 3.0178)},
}


@dataclass(frozen=True)
class TuneGrid:
    """Log grids of the search.

    Parameters
    ----------
    gammas : sequence of float
        Adaptation gains Gamma (times identity).
    q_lyaps : sequence of float
        Lyapunov weights Q_lyap (times identity).
    sigmas : sequence of float
        sigma-modification values [1/s] (0 allowed).
    Q, R : float
        LQR weights, fixed (the paper's).
    """

    gammas: tuple[float, ...] = (1.0, 10.0, 100.0)
    q_lyaps: tuple[float, ...] = (1e-7, 3.16e-7, 1e-6, 3.16e-6)
    sigmas: tuple[float, ...] = (0.0, 1e-5, 1e-4, 1e-3)
    Q: float = 10.0
    R: float = 1000.0

    def __post_init__(self) -> None:
        for name in ("gammas", "q_lyaps", "sigmas"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.ndim != 1 or v.size == 0 or not np.all(np.isfinite(v)):
                raise ValidationError(f"tune grid {name}: give a non-empty list of finite numbers")
            if name != "sigmas" and np.any(v <= 0):
                raise ValidationError(f"tune grid {name}: values must be positive")
            if name == "sigmas" and np.any(v < 0):
                raise ValidationError("tune grid sigmas: values must be >= 0")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping."""
        return {"gammas": list(map(float, self.gammas)), "q_lyaps": list(map(float, self.q_lyaps)),
                "sigmas": list(map(float, self.sigmas)), "Q": self.Q, "R": self.R}


DEFAULT_GRID = TuneGrid()


def _limit(name: str, v: Any) -> tuple[float, ...] | None:
    if v is None:
        return None
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.ndim != 1 or a.size == 0 or not np.all(a > 0) or np.any(np.isnan(a)):
        raise ValidationError(f"tune {name}: give one positive number, or one per input (inf for none); got {v!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class EffortLimits:
    """Limits on what each adaptive run of the search may ask of the actuators.

    Parameters
    ----------
    max_travel : float or sequence of float, optional
        Largest total variation ``sum |u[k+1] - u[k]|`` of each input over the run [input units]; one
        number for every input or one per input (``inf``: no limit).
    max_peak_rate : float or sequence of float, optional
        Largest ``max |u[k+1] - u[k]| / dt`` of each input [input units / s], likewise.
    """

    max_travel: Any = None
    max_peak_rate: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_travel", _limit("max_travel", self.max_travel))
        object.__setattr__(self, "max_peak_rate", _limit("max_peak_rate", self.max_peak_rate))

    @property
    def active(self) -> bool:
        """True when a limit is given."""
        return self.max_travel is not None or self.max_peak_rate is not None

    def violations(self, run: dict[str, Any], names: Sequence[str]) -> list[str]:
        """Where ``run`` (with ``travel`` and ``peak_rate`` per input) exceeds a limit, in words."""
        out = []
        for key, lim, unit in (("travel", self.max_travel, ""), ("peak_rate", self.max_peak_rate, " per s")):
            if lim is None:
                continue
            values = run[key]
            if len(lim) not in (1, len(values)):
                raise ValidationError(f"tune max_{key}: {len(lim)} limits for {len(values)} inputs; give one or one per input")
            for j, v in enumerate(values):
                cap = lim[0] if len(lim) == 1 else lim[j]
                if v > cap:
                    out.append(f"{names[j]} {key.replace('_', ' ')} {v:.4g}{unit} > {cap:g}")
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (None: no limit; infinite limits as null)."""
        def enc(v):
            return None if v is None else [x if np.isfinite(x) else None for x in v]
        return {"max_travel": enc(self.max_travel), "max_peak_rate": enc(self.max_peak_rate)}


@dataclass(frozen=True)
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    candidates : list of dict
        Every grid point: ``gamma``, ``q_lyap``, ``sigma``, ``product``, per case and variant the
        ``nmae``/``nce``/``diverged``, the ``objective`` and whether it is ``feasible``.
    best : dict or None
        The feasible candidate with the lowest objective (None if none is feasible).
    pareto : list of dict
        The trade-off curve: candidates not beaten on both objective and worst CE ratio.
    meets_target : dict
        Per case and variant, whether the best point meets the paper's nMAE and CE bound.
    """

    candidates: list[dict[str, Any]]
    best: dict[str, Any] | None
    pareto: list[dict[str, Any]]
    meets_target: dict[str, Any]
    grid: TuneGrid
    data: dict[str, Any]
    cpu_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    def preset(self, name: str = "tuned") -> StudyPreset:
        """The best point as a :class:`~adaptive_ies.studies.study.StudyPreset` (the search stored in ``extra``)."""
        if self.best is None:
            raise ValidationError("no grid point met the CE bound and the travel / peak-rate limits; widen the grid "
                                  "or relax the bounds")
        b = self.best
        return StudyPreset(name, Q=self.grid.Q, R=self.grid.R, gamma=b["gamma"], q_lyap=b["q_lyap"],
                           sigma=b["sigma"], extra={"search": self.to_dict()})

    def to_dict(self) -> dict[str, Any]:
        """The record of the search (grid, data, objective, constraint, best point, trade-off curve)."""
        return {
            "method": "exhaustive log-grid search; points with equal Gamma*Q_lyap share one simulation",
            "objective": "minimise the mean normalised MAE over both states, both cases, mrac and mrac_explicit_d",
            "constraint": {"nce_at_most": dict(CE_BOUNDS), **self.extra.get("effort_limits", {})},
            "target_nmae_at_most": {c: {k: list(v) for k, v in d.items()} for c, d in PAPER_NMAE.items()},
            "data": self.data,
            "grid": self.grid.to_dict(),
            "best": self.best,
            "meets_target": self.meets_target,
            "pareto": [{k: p[k] for k in ("gamma", "q_lyap", "sigma", "objective", "worst_nce_ratio")} for p in self.pareto],
            "candidates": self.candidates,
            "cpu_s": self.cpu_s,
        }


def _evaluate(groups: dict[tuple[float, float], list[tuple[float, float, float]]], reference: Any,
              grid: TuneGrid, progress: bool) -> dict[tuple[float, float], dict[str, Any]]:
    """Simulate each distinct (product, sigma) once, batched per product."""
    from tqdm.auto import tqdm

    by_product: dict[float, list[float]] = {}
    for product, sigma in groups:
        by_product.setdefault(product, []).append(sigma)
    out: dict[tuple[float, float], dict[str, Any]] = {}
    with tqdm(total=len(groups), desc="tune", unit="point", disable=not progress) as bar:
        for product, sigmas in sorted(by_product.items()):
            cases, keys = [], []
            for sigma in sigmas:
                gamma, q_lyap, _ = groups[(product, sigma)][0]
                preset = StudyPreset("candidate", Q=grid.Q, R=grid.R, gamma=gamma, q_lyap=q_lyap, sigma=sigma)
                for case in CASES:
                    cases.append(ghx_case(case, 1.5, preset, controllers=ADAPTIVE))
                    keys.append((sigma, case))
            # one lqr_nominal per case normalises the whole batch (it does not depend on the preset)
            nominal = StudyPreset("nominal", Q=grid.Q, R=grid.R)
            base_cases = [ghx_case(case, 1.5, nominal, controllers=("lqr_nominal",)) for case in CASES]
            # trajectories kept for the inputs' travel and peak rate (EffortLimits)
            index, res = run_cases([*base_cases, *cases], reference, keep_trajectories=True)
            base = {c.case: res.metrics[i] for c, _, i in index[:len(CASES)]}
            for c, name, i in index[len(CASES):]:
                sigma = keys[cases.index(c)][0]
                entry = out.setdefault((product, sigma), {})
                m = res.metrics[i]
                nm = m.normalised(base[c.case])
                run = res.runs[i]
                entry.setdefault(c.case, {})[name] = {
                    "nmae": None if res.diverged[i] else [float(v) for v in nm["nmae"]],
                    "nce": None if res.diverged[i] else float(nm["nce"]),
                    "diverged": bool(res.diverged[i]),
                    "travel": None if res.diverged[i] else travel(run.u).tolist(),
                    "peak_rate": None if res.diverged[i] else peak_rate(run.t, run.u).tolist(),
                }
            bar.update(len(sigmas))
    return out


def _score(entry: dict[str, Any], limits: EffortLimits, names: Sequence[str]) -> tuple[float, float, bool, list[str]]:
    """(objective, worst CE ratio, feasible, violations of ``limits``) of one candidate's runs."""
    maes, ratios, violations = [], [], []
    for case in CASES:
        for name in ADAPTIVE:
            r = entry[case][name]
            if r["diverged"]:
                return float("inf"), float("inf"), False, [f"{case}/{name} diverged"]
            maes += r["nmae"]
            ratios.append(r["nce"] / CE_BOUNDS[case])
            violations += [f"{case}/{name}: {v}" for v in limits.violations(r, names)]
    worst = max(ratios)
    return float(np.mean(maes)), float(worst), bool(worst <= 1.0 and not violations), violations


def pareto_front(points: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Points not dominated in (``objective``, ``worst_nce_ratio``), sorted by CE ratio.

    A point is dominated when another is no worse on both and better on one.
    """
    finite = [p for p in points if np.isfinite(p["objective"])]
    front = [p for p in finite if not any(
        q["objective"] <= p["objective"] and q["worst_nce_ratio"] <= p["worst_nce_ratio"]
        and (q["objective"] < p["objective"] or q["worst_nce_ratio"] < p["worst_nce_ratio"]) for q in finite)]
    return sorted(front, key=lambda p: (p["worst_nce_ratio"], p["objective"]))


def tune(experiment: Experiment, grid: TuneGrid = DEFAULT_GRID, *, n_samples: int | None = None,
         progress: bool = True, limits: EffortLimits | None = None) -> TuneResult:
    """Search ``grid`` on ``experiment`` for the best MAE under the paper's CE bound (and ``limits``).

    Parameters
    ----------
    experiment : Experiment
        The data (the real TEDS test for the shipped preset).
    grid : TuneGrid
        The log grids.
    n_samples : int, optional
        Use only the first ``n_samples`` samples (quick searches, tests).
    progress : bool
        Show a tqdm bar (one tick per grid point simulated).
    limits : EffortLimits, optional
        Largest actuator travel and peak rate per input of each adaptive run; a candidate over
        one is infeasible.

    Returns
    -------
    TuneResult
    """
    import time

    from .reproduce import study_reference

    limits = EffortLimits() if limits is None else limits
    if not isinstance(limits, EffortLimits):
        raise ValidationError(f"tune limits: expected EffortLimits, got {type(limits).__name__}")
    reference = study_reference(experiment, n_samples)
    groups: dict[tuple[float, float], list[tuple[float, float, float]]] = {}
    for g in grid.gammas:
        for q in grid.q_lyaps:
            for s in grid.sigmas:
                # round the product so float noise does not split equal products
                key = (float(f"{g * q:.6e}"), float(s))
                groups.setdefault(key, []).append((float(g), float(q), float(s)))
    cpu0 = time.process_time()
    results = _evaluate(groups, reference, grid, progress)
    cpu = time.process_time() - cpu0
    candidates = []
    for key, members in groups.items():
        entry = results[key]
        objective, worst, feasible, violations = _score(entry, limits, experiment.input_names)
        for g, q, s in members:
            candidates.append({"gamma": g, "q_lyap": q, "sigma": s, "product": key[0], "objective": objective,
                               "worst_nce_ratio": worst, "feasible": feasible, "violations": violations,
                               "runs": entry})
    candidates.sort(key=lambda c: (c["product"], c["sigma"], c["gamma"]))
    feasible = [c for c in candidates if c["feasible"]]
    # ties (same product) go to the smallest Gamma, for a reproducible choice
    best = min(feasible, key=lambda c: (c["objective"], c["gamma"], c["sigma"])) if feasible else None
    meets = {}
    if best is not None:
        for case in CASES:
            for name in ADAPTIVE:
                r = best["runs"][case][name]
                meets[f"{case}/{name}"] = {
                    "nmae_no_worse_than_paper": [bool(r["nmae"][j] <= PAPER_NMAE[case][name][j]) for j in range(2)],
                    "nce_within_bound": bool(r["nce"] <= CE_BOUNDS[case]),
                }
    unique = {(c["product"], c["sigma"]): c for c in candidates}
    data = {"source": experiment.label(), "synthetic": bool(experiment.synthetic), "n_samples": int(reference.n_samples)}
    extra = {"effort_limits": limits.to_dict()} if limits.active else {}
    return TuneResult(candidates, best, pareto_front(list(unique.values())), meets, grid, data, float(cpu), extra)
