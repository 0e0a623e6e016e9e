"""Monte Carlo robustness: LQR alone and LQR + MRAC on many perturbed plants.

Each draw perturbs chosen coefficients of the nominal model (A, B, D entries), by one of:

* ``box``: uniform in ``value * (1 +- fraction)`` around the nominal value;
* ``gaussian``: a multivariate normal given by mean and covariance of the chosen coefficients;
* a coefficient distribution file: the ``"uncertainty"`` block of an identification
  ``model.json`` (format in ``docs/montecarlo.md``).

Every draw runs ``lqr`` (the nominal LQR on the perturbed plant), ``mrac`` and
``mrac_explicit_d``; metrics are normalised by LQR on the nominal model. Determinism: all draws
come from one ``numpy.random.Generator(seed)`` before the work is split into chunks of a fixed
size, so the result is the same whatever the number of local processes or Dask workers.

Two rates (``MonteCarloSettings.rate``):

* ``continuous``: the continuous-time closed loop (:func:`adaptive_ies.simulation.engine.run_loop`);
* ``1s``: the plant's own rate, each controller an online controller called at every 1 s sample
  with the GHX actuators (:func:`~adaptive_ies.models.actuators.ghx_actuators`: magnitude and rate
  limits) between its command and the plant (:func:`adaptive_ies.online.sampled.simulate_sampled`,
  its compiled loop); the baseline is then the nominal LQR at the same rate and with the same
  actuators, and each draw also has the actuator metrics of its applied inputs
  (:mod:`adaptive_ies.simulation.actuator_metrics`).

Both report ``wmae = sum_i MAE_i / span_i`` (spec section 8; ``span`` the reference's range per state).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from ..control.lqr import LQRTracker
from ..control.mrac import MRACSettings, lqr_controller, mrac_controller
from ..control.optimal import weighted_mae
from ..exceptions import ScenarioError, ValidationError
from ..io import read_json
from ..models.basis import named_basis
from ..models.coefficients import CoefficientGaussian
from ..models.data import ReferenceTrajectory
from ..models.actuators import Actuators, ghx_actuators
from ..models.linear import LinearModel, ghx_model
from ..models.plant import Plant
from ..simulation.engine import BatchOutput, resolve_engine, run_loop
from ..simulation.integrate import SolverOptions
from ..simulation.loop import build_loop
from ..online.perturbed import perturbed_online, perturbed_plant_arrays
from ..simulation.perturbed import Design, PerturbedPlants, designs_of, perturbed_loop, perturbed_plants
from ..simulation.signals import as_signal
from ..validation import unique_names
from .study import StudyPreset, load_preset

__all__ = ["Uncertainty", "box_uncertainty", "gaussian_uncertainty", "load_uncertainty", "parse_coefficient",
           "MonteCarloSettings", "MonteCarloResult", "run_montecarlo", "MC_CONTROLLERS", "MC_RATES", "ACTUATOR_METRICS",
           "PAPER_COEFFICIENTS"]

MC_CONTROLLERS = ("lqr", "mrac", "mrac_explicit_d")
#: The rates a study runs at: the continuous loop, or the plant's 1 s samples with the actuators.
MC_RATES = ("continuous", "1s")
#: The actuator metrics of each draw at the ``1s`` rate, per input (:mod:`adaptive_ies.simulation.actuator_metrics`).
ACTUATOR_METRICS = ("time_at_limit", "travel", "peak_rate", "hf_share")
#: Runs simulated together within a chunk at the ``1s`` rate: their applied inputs are kept for
#: the actuator metrics, so a chunk holds this many trajectories at a time.
SAMPLED_BATCH = 48
#: The four coefficients the paper perturbs on the GHX.
PAPER_COEFFICIENTS = ("A[1,0]", "B[1,0]", "B[1,1]", "D[1]")
_COEFF = re.compile(r"^\s*([ABDE])\s*\[\s*(\d+)\s*(?:,\s*(\d+)\s*)?\]\s*$")


def parse_coefficient(label: str, model: LinearModel) -> tuple[str, tuple[int, ...]]:
    """``"A[1,0]"`` -> ``("A", (1, 0))``, checked against the model's sizes."""
    mt = _COEFF.match(str(label))
    if not mt:
        raise ValidationError(f"cannot read coefficient {label!r}; write e.g. 'A[1,0]', 'B[0,1]', 'E[1,0]' or 'D[1]'")
    mat = mt.group(1)
    idx = tuple(int(g) for g in mt.groups()[1:] if g is not None)
    shape = getattr(model, mat).shape
    if len(idx) != len(shape) or any(i >= s for i, s in zip(idx, shape)):
        raise ValidationError(f"coefficient {label!r} does not exist in {mat} of shape {shape}")
    return mat, idx


@dataclass(frozen=True)
class Uncertainty:
    """A distribution of chosen coefficients of the nominal model.

    Parameters
    ----------
    kind : {"box", "gaussian"}
    coefficients : tuple of str
        Labels such as ``"A[1,0]"`` (0-based).
    low, high : ndarray, optional
        Box bounds (``box``).
    mean, covariance : ndarray, optional
        Mean and (positive semi-definite, possibly singular) covariance (``gaussian``).
    source : str
        Where it came from (for reports).
    """

    kind: str
    coefficients: tuple[str, ...]
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    mean: np.ndarray | None = None
    covariance: np.ndarray | None = None
    source: str = ""

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` draws of the coefficient values, shape ``(size, k)``.

        The Gaussian is sampled by :meth:`adaptive_ies.models.coefficients.CoefficientGaussian.sample`
        (eigen-decomposition of the covariance, so a singular covariance is fine).
        """
        if self.kind == "box":
            return self.low + (self.high - self.low) * rng.random((size, len(self.coefficients)))
        return CoefficientGaussian(self.coefficients, self.mean, self.covariance).sample(rng, size)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description."""
        d: dict[str, Any] = {"kind": self.kind, "coefficients": list(self.coefficients), "source": self.source}
        for name in ("low", "high", "mean", "covariance"):
            v = getattr(self, name)
            if v is not None:
                d[name] = np.asarray(v).tolist()
        return d


def _values(model: LinearModel, coefficients: Sequence[str]) -> np.ndarray:
    out = []
    for c in coefficients:
        mat, idx = parse_coefficient(c, model)
        out.append(float(getattr(model, mat)[idx]))
    return np.array(out)


def box_uncertainty(model: LinearModel, coefficients: Sequence[str] = PAPER_COEFFICIENTS,
                    fraction: float = 0.5) -> Uncertainty:
    """Uniform in ``value * (1 +- fraction)`` around each chosen coefficient (default: +-50 %)."""
    if not (np.isfinite(fraction) and fraction > 0):
        raise ValidationError(f"box fraction must be a positive number, got {fraction!r}")
    v = _values(model, coefficients)
    lo, hi = v - fraction * np.abs(v), v + fraction * np.abs(v)
    return Uncertainty("box", tuple(coefficients), low=lo, high=hi, source=f"box +-{fraction:g}")


def gaussian_uncertainty(model: LinearModel, coefficients: Sequence[str] = PAPER_COEFFICIENTS,
                         mean: Any = None, covariance: Any = None, *, rel_std: float = 0.2,
                         source: str = "gaussian") -> Uncertainty:
    """A multivariate normal of chosen coefficients.

    Without ``mean``/``covariance``: centred on the nominal values with independent standard
    deviations ``rel_std * |value|`` (default 20 %).
    """
    k = len(coefficients)
    nominal = _values(model, coefficients)
    mu = nominal if mean is None else np.asarray(mean, dtype=float).reshape(-1)
    cov = np.diag((rel_std * np.abs(nominal)) ** 2) if covariance is None else np.asarray(covariance, dtype=float)
    if mu.shape != (k,):
        raise ValidationError(f"gaussian uncertainty: need a mean of {k} values, got shape {mu.shape}")
    g = CoefficientGaussian(tuple(coefficients), mu, cov)  # checks shapes, symmetry and PSD
    mu, cov = g.mean, g.covariance
    return Uncertainty("gaussian", tuple(coefficients), mean=mu, covariance=cov, source=source)


def load_uncertainty(path: str | PathLike[str], model: LinearModel) -> Uncertainty:
    """Read the ``"uncertainty"`` block of an identification ``model.json`` (or a bare block).

    The block is ``{"kind": "gaussian", "coefficients": [...], "mean": [...], "covariance": [[...]]}``
    or ``{"kind": "box", "coefficients": [...], "low": [...], "high": [...]}``. A Gaussian over a
    model with exogenous inputs (``E[i,j]`` entries) given with a ``model`` without them is
    marginalised onto the ``A``, ``B`` and ``D`` entries (the ``E`` rows and columns are dropped).
    """
    p = Path(path)
    doc = read_json(p, "uncertainty file", ScenarioError)
    block = doc.get("uncertainty", doc) if isinstance(doc, dict) else None
    if not isinstance(block, dict) or "coefficients" not in block:
        raise ScenarioError(f"{p}: no 'uncertainty' block with 'kind' and 'coefficients'")
    kind = str(block.get("kind", "gaussian")).lower()
    if kind == "gaussian":
        g = CoefficientGaussian.from_dict(block)
        names, mean, cov = g.names, g.mean, g.covariance
        if model.n_exogenous == 0 and any(c.lstrip().startswith("E") for c in names):
            # an identified model with exogenous inputs, simulated by a nominal without w: the
            # marginal of a Gaussian over the other coefficients is their block of mean and covariance
            keep = [i for i, c in enumerate(names) if not c.lstrip().startswith("E")]
            names, mean, cov = tuple(names[i] for i in keep), mean[keep], cov[np.ix_(keep, keep)]
        for c in names:
            parse_coefficient(c, model)
        return Uncertainty("gaussian", names, mean=mean, covariance=cov, source=p.name)
    if kind != "box":
        raise ScenarioError(f"{p}: unknown uncertainty kind {kind!r}; use 'gaussian' or 'box'")
    coeffs = tuple(str(c) for c in block["coefficients"])
    for c in coeffs:
        parse_coefficient(c, model)
    try:
        lo, hi = (np.asarray(block[k], dtype=float).reshape(-1) for k in ("low", "high"))
    except KeyError as exc:
        raise ScenarioError(f"{p}: the box uncertainty block lacks {exc}") from None
    except (TypeError, ValueError):
        raise ScenarioError(f"{p}: box 'low' and 'high' must be lists of numbers") from None
    if lo.shape != (len(coeffs),) or hi.shape != lo.shape or not np.all(np.isfinite(lo) & np.isfinite(hi)) or np.any(hi < lo):
        raise ScenarioError(f"{p}: box uncertainty needs finite low <= high, {len(coeffs)} values each")
    return Uncertainty("box", coeffs, low=lo, high=hi, source=p.name)


@dataclass(frozen=True)
class MonteCarloSettings:
    """What to run.

    Parameters
    ----------
    samples : int
        Number of perturbed plants N.
    seed : int
        Seed of the one Generator all draws come from.
    preset : StudyPreset
        LQR and MRAC hyper-parameters.
    matched_disturbance : bool
        Add the paper's matched nonlinearity ``B_r sin(x)`` to every plant.
    chunk_size : int
        Draws per task (fixed, so results do not depend on the number of workers).
    u_bounds : ndarray, shape (m, 2), optional
        Actuator bounds [input units]; default from the reference (see :func:`default_u_bounds`).
    engine : {"auto", "numba", "python"}
        Simulation engine (resolved once, in the calling process). At the ``1s`` rate ``auto`` and
        ``numba`` run the compiled sampled loop, ``python`` the per-step one.
    rate : {"continuous", "1s"}
        The continuous loop, or the online controllers at the reference's 1 s samples with the GHX
        actuators (module docstring).
    actuators : Actuators, optional
        The actuators at the ``1s`` rate (default :func:`~adaptive_ies.models.actuators.ghx_actuators`).
    """

    samples: int = 1000
    seed: int = 0
    preset: StudyPreset = field(default_factory=lambda: load_preset("tuned"))
    matched_disturbance: bool = False
    chunk_size: int = 128
    u_bounds: np.ndarray | None = None
    engine: str = "auto"
    rate: str = "continuous"
    actuators: Actuators | None = None

    def __post_init__(self) -> None:
        if self.rate not in MC_RATES:
            raise ValidationError(f"montecarlo rate must be one of {', '.join(MC_RATES)}, got {self.rate!r}")
        if self.actuators is not None and not isinstance(self.actuators, Actuators):
            raise ValidationError(f"montecarlo actuators must be an Actuators object, got {type(self.actuators).__name__}")
        for name in ("samples", "chunk_size"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise ValidationError(f"montecarlo {name} must be a positive integer, got {v!r}")


def default_u_bounds(reference: ReferenceTrajectory) -> np.ndarray:
    """Bounds per input: [0, 1] where the measured input lies in it (valve opening, GHX pump
    flow in kg/s), else the measured range widened by half its span on each side."""
    lo, hi = reference.u_ref.min(axis=0), reference.u_ref.max(axis=0)
    span = hi - lo
    return np.column_stack([np.where(lo >= 0, 0.0, lo - 0.5 * span), np.where(hi <= 1, 1.0, hi + 0.5 * span)])


def _chunk(task: dict[str, Any]) -> dict[str, np.ndarray]:
    """Simulate one chunk of draws (a top-level function, so processes and Dask can run it).

    The draws' plants and controllers are built as arrays (:mod:`adaptive_ies.simulation.perturbed`);
    ``task["build"] == "objects"`` builds one Plant and one controller per run instead (the reference
    the arrays are tested against), and so do the per-step ``python`` engine at the ``1s`` rate and
    a nominal model with exogenous inputs or with ``m != n``.
    """
    sampled = task.get("rate", "continuous") == "1s"
    nominal: LinearModel = task["nominal"]
    # the arrays cover square B without exogenous inputs (the GHX)
    if (task.get("build") == "objects" or (sampled and task["engine"] == "python")
            or nominal.n_exogenous or nominal.n_inputs != nominal.n_states):
        return _chunk_objects(task)
    ref: ReferenceTrajectory = task["reference"]
    n, m = nominal.n_states, nominal.n_inputs
    basis = named_basis("sin", n)
    tracker = LQRTracker(nominal, task["preset"].Q, task["preset"].R)
    theta_nl = np.eye(m, n) if task["matched_disturbance"] else np.zeros((m, n))
    plants = perturbed_plants(nominal, task["targets"], task["values"], theta_nl=theta_nl, basis=basis)
    designs = designs_of(MC_CONTROLLERS, task["preset"], basis)
    if sampled:
        return {**_simulate_arrays(plants, designs, tracker, ref, task["actuators"]), "index": np.asarray(task["index"])}
    loop = perturbed_loop(plants, designs, tracker, as_signal("x_ref", ref.x_ref, ref.t, n),
                          as_signal("u_ref", ref.u_ref, ref.t, m))
    out = run_loop(loop, ref.t, engine=task["engine"])
    return {"mae": out.mae, "ce": out.ce_l1, "u_min": out.u_min, "u_max": out.u_max,
            "diverged": out.diverged, "index": np.asarray(task["index"])}


def _draw_objects(nominal: LinearModel, targets: Sequence[tuple[str, tuple[int, ...]]], values: np.ndarray,
                  preset: StudyPreset, matched_disturbance: bool) -> tuple[list[Plant], list[Any]]:
    """One Plant and one controller object per run, draw-major (:data:`MC_CONTROLLERS` per draw)."""
    n, m = nominal.n_states, nominal.n_inputs
    basis = named_basis("sin", n)
    tracker = LQRTracker(nominal, preset.Q, preset.R)
    theta_nl = np.eye(m, n) if matched_disturbance else np.zeros((m, n))
    plants, ctrls = [], []
    for row in values:
        mats = {"A": nominal.A.copy(), "B": nominal.B.copy(), "D": nominal.D.copy(), "E": nominal.E.copy()}
        for (mat, idx), v in zip(targets, row):
            mats[mat][idx] = v
        plant = Plant(nominal.with_matrices(**mats), nominal, theta_nl=theta_nl, basis=basis, name="draw")
        for name in MC_CONTROLLERS:
            if name == "lqr":
                ctrls.append(lqr_controller(tracker, basis))
            else:
                s = MRACSettings(gamma=preset.gamma, q_lyap=preset.q_lyap, sigma=preset.sigma,
                                 explicit_d=(name == "mrac_explicit_d"), basis=basis)
                ctrls.append(mrac_controller(plant, s, tracker=tracker, name=name))
            plants.append(plant)
    return plants, ctrls


def _chunk_objects(task: dict[str, Any]) -> dict[str, np.ndarray]:
    """:func:`_chunk` with one Plant and one controller object per run (the reference path)."""
    ref: ReferenceTrajectory = task["reference"]
    plants, ctrls = _draw_objects(task["nominal"], task["targets"], task["values"], task["preset"],
                                  task["matched_disturbance"])
    if task.get("rate", "continuous") == "1s":
        return {**_simulate_sampled(plants, ctrls, ref, task["engine"], task["actuators"]),
                "index": np.asarray(task["index"])}
    out = _simulate(plants, ctrls, ref, task["engine"])
    return {"mae": out.mae, "ce": out.ce_l1, "u_min": out.u_min, "u_max": out.u_max,
            "diverged": out.diverged, "index": np.asarray(task["index"])}


def _simulate(plants: list[Plant], ctrls: list[Any], ref: ReferenceTrajectory, engine: str) -> BatchOutput:
    n, m = plants[0].n_states, plants[0].n_inputs
    loop = build_loop(plants, ctrls, as_signal("x_ref", ref.x_ref, ref.t, n), as_signal("u_ref", ref.u_ref, ref.t, m))
    return run_loop(loop, ref.t, engine=engine)


def _simulate_sampled(plants: list[Plant], ctrls: list[Any], ref: ReferenceTrajectory, engine: str,
                      actuators: Actuators) -> dict[str, np.ndarray]:
    """The runs at the reference's samples with ``actuators`` (:func:`simulate_sampled`), in batches of
    :data:`SAMPLED_BATCH`: metrics, input range and actuator metrics per run (``(runs, m)`` each)."""
    from ..online.sampled import simulate_sampled

    mode = "python" if engine == "python" else "auto"
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("mae", "ce", "u_min", "u_max", "diverged", *ACTUATOR_METRICS)}
    for at in range(0, len(plants), SAMPLED_BATCH):
        res = simulate_sampled(plants[at:at + SAMPLED_BATCH], ctrls[at:at + SAMPLED_BATCH], ref, actuators=actuators,
                               engine=mode)
        # every run's applied inputs side by side (N, runs * m): each metric is per column
        u = np.concatenate([r.u for r in res.runs], axis=1)
        _sampled_metrics(out, ref, actuators, u, np.array([r.metrics.mae for r in res.runs]),
                         np.array([r.metrics.ce_l1 for r in res.runs]), res.diverged)
    return {k: np.concatenate(v) for k, v in out.items()}


def _sampled_metrics(out: dict[str, list[np.ndarray]], ref: ReferenceTrajectory, actuators: Actuators, u: np.ndarray,
                     mae: np.ndarray, ce: np.ndarray, diverged: Any) -> None:
    """Append one batch's metrics to ``out``: ``u`` (N, runs * m) the applied inputs side by side."""
    from ..simulation import actuator_metrics as am

    m = actuators.n_inputs
    b = u.shape[1] // m
    lower, upper = np.tile(actuators.lower, b), np.tile(actuators.upper, b)
    values = {"time_at_limit": am.time_at_limit(u, lower, upper), "travel": am.travel(u),
              "peak_rate": am.peak_rate(ref.t, u), "hf_share": am.hf_share(ref.t, u)}
    for key, v in values.items():
        out[key].append(v.reshape(b, m))
    out["mae"].append(mae)
    out["ce"].append(ce)
    out["u_min"].append(u.min(axis=0).reshape(b, m))
    out["u_max"].append(u.max(axis=0).reshape(b, m))
    out["diverged"].append(np.asarray(diverged, bool))


def _simulate_arrays(plants: PerturbedPlants, designs: list[Design], tracker: LQRTracker, ref: ReferenceTrajectory,
                     actuators: Actuators) -> dict[str, np.ndarray]:
    """:func:`_simulate_sampled` over controllers and plants built as arrays: the compiled sampled
    loop (:func:`~adaptive_ies.online.sampled_kernel.run_arrays`) in batches of :data:`SAMPLED_BATCH` runs."""
    from ..online.sampled import simulate_sampled
    from ..online.sampled_kernel import run_arrays
    from ..simulation.metrics import MetricAccumulator

    bound = float(simulate_sampled.__kwdefaults__["divergence_bound"])  # the per-run path's bound
    ctl = perturbed_online(plants, designs, tracker)
    pl = perturbed_plant_arrays(plants, len(designs))
    runs, n, m = ctl["B"].shape[0], plants.nominal.n_states, plants.nominal.n_inputs
    t = np.ascontiguousarray(ref.t, dtype=float)
    xref, uref = np.ascontiguousarray(ref.x_ref, dtype=float), np.ascontiguousarray(ref.u_ref, dtype=float)
    duration = float(t[-1] - t[0])
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("mae", "ce", "u_min", "u_max", "diverged", *ACTUATOR_METRICS)}
    for at in range(0, runs, SAMPLED_BATCH):
        rows = slice(at, min(at + SAMPLED_BATCH, runs))
        b = rows.stop - rows.start
        part = {key: np.ascontiguousarray(v[rows]) for key, v in ctl.items()}
        plant = {**pl, **{key: np.ascontiguousarray(pl[key][rows]) for key in ("A", "B", "E", "D", "BrTh", "F")}}
        acc = MetricAccumulator(b, n)
        # only the applied inputs are recorded: the actuator metrics read them, the rest is streamed
        res = run_arrays(part, plant, t, xref, uref, None, np.tile(xref[0], (b, 1)), None, actuators, acc, "u",
                         bound)
        u = res["U"].transpose(1, 0, 2).reshape(t.size, b * m)
        metrics = [acc.result(i, float("nan"), duration) for i in range(b)]
        _sampled_metrics(out, ref, actuators, u, np.array([r.mae for r in metrics]),
                         np.array([r.ce_l1 for r in metrics]), res["diverged"])
    return {k: np.concatenate(v) for k, v in out.items()}


#: The thread pools a local worker process keeps to one thread: numba's, and the BLAS's and OpenMP's
#: (two workers on two cores already use both; a BLAS's spinning threads on top only contend).
_ONE_THREAD = ("NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def _single_thread_numba() -> Iterator[None]:
    """Each local process is one worker: keep numba (and the BLAS) in the workers from spawning threads on top.

    Set while the pool lives (spawned workers inherit the environment), then restored: numba reads
    the variable again at every compilation in this process and refuses a value that differs from
    its running thread pool, and the engine compiles a kernel per new problem size. A value the
    caller set is kept.
    """
    old = {key: os.environ.get(key) for key in _ONE_THREAD}
    for key in _ONE_THREAD:
        os.environ.setdefault(key, "1")
    try:
        yield
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """All draws and their metrics.

    Attributes
    ----------
    coefficients : tuple of str
        Perturbed coefficient labels.
    values : ndarray, shape (N, k)
        Drawn coefficient values.
    nmae : ndarray, shape (N, C, n)
        Normalised MAE per draw, controller (:data:`MC_CONTROLLERS`) and state.
    nce : ndarray, shape (N, C)
        Normalised control effort (L1).
    diverged, out_of_bounds : ndarray of bool, shape (N, C)
        Divergence, and an input outside the actuator bounds at some sample.
    bound_excess : ndarray, shape (N, C)
        The largest excursion of any input beyond its bounds [input units] (0 when inside).
    baseline : dict
        Raw MAE and CE of LQR on the nominal model (the normalisation).
    wmae : ndarray, shape (N, C)
        ``sum_i MAE_i / span_i`` per draw and controller (spec section 8; NaN for a divergent run).
    actuator : dict of ndarray, optional
        At the ``1s`` rate: :data:`ACTUATOR_METRICS` per draw, controller and input, shape (N, C, m).
    """

    coefficients: tuple[str, ...]
    values: np.ndarray
    nmae: np.ndarray
    nce: np.ndarray
    diverged: np.ndarray
    out_of_bounds: np.ndarray
    bound_excess: np.ndarray
    state_names: tuple[str, ...]
    baseline: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)
    wmae: np.ndarray | None = None
    actuator: dict[str, np.ndarray] | None = None
    input_names: tuple[str, ...] = ()

    def summary(self) -> dict[str, Any]:
        """Per controller: p5/p50/p95 of normalised MAE (per state), CE, ``wmae`` and (``1s``) the
        actuator metrics (per input) over runs that did not diverge, and the fractions of divergent
        and out-of-bounds runs."""
        out: dict[str, Any] = {}
        for c, name in enumerate(MC_CONTROLLERS):
            ok = ~self.diverged[:, c]
            entry: dict[str, Any] = {"divergent_fraction": float(self.diverged[:, c].mean()),
                                     "out_of_bounds_fraction": float(self.out_of_bounds[:, c].mean())}
            q = lambda a: ({f"p{p}": float(np.percentile(a, p)) for p in (5, 50, 95)} if a.size  # noqa: E731
                           else {f"p{p}": None for p in (5, 50, 95)})
            entry["nmae"] = {s: q(self.nmae[ok, c, j]) for j, s in enumerate(self.state_names)}
            entry["nce"] = q(self.nce[ok, c])
            entry["bound_excess"] = q(self.bound_excess[ok, c])
            if self.wmae is not None:
                entry["wmae"] = q(self.wmae[ok, c])
            if self.actuator is not None:
                entry["actuators"] = {u: {key: q(v[ok, c, a]) for key, v in self.actuator.items()}
                                      for a, u in enumerate(self.input_names)}
            out[name] = entry
        return out

    def columns(self) -> dict[str, np.ndarray]:
        """One row per (draw, controller): coefficient values, metrics and flags."""
        N, C = self.nce.shape
        cols: list[tuple[str, np.ndarray]] = [("draw", np.repeat(np.arange(N), C)),
                                              ("controller", np.tile(np.array(MC_CONTROLLERS), N))]
        cols += [(lab, np.repeat(self.values[:, k], C)) for k, lab in enumerate(self.coefficients)]
        cols += [(f"nmae_{s}", self.nmae[:, :, j].reshape(-1)) for j, s in enumerate(self.state_names)]
        cols += [("nce", self.nce.reshape(-1)), ("diverged", self.diverged.reshape(-1)),
                 ("out_of_bounds", self.out_of_bounds.reshape(-1)), ("bound_excess", self.bound_excess.reshape(-1))]
        if self.wmae is not None:
            cols += [("wmae", self.wmae.reshape(-1))]
        if self.actuator is not None:
            cols += [(f"{key}_{u}", v[:, :, a].reshape(-1)) for key, v in self.actuator.items()
                     for a, u in enumerate(self.input_names)]
        unique_names("the Monte Carlo table's columns", [name for name, _ in cols])
        return dict(cols)

    def plot_cdf(self, ax: Any = None, state: int = 0) -> Any:
        """Empirical CDF of the normalised MAE of one state, per controller; returns the axis."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 4))
        for c, name in enumerate(MC_CONTROLLERS):
            v = np.sort(self.nmae[~self.diverged[:, c], c, state])
            ax.step(v, np.arange(1, v.size + 1) / max(v.size, 1), where="post", label=name)
        ax.set_xlabel(f"normalised MAE of {self.state_names[state]}")
        ax.set_ylabel("fraction of draws")
        ax.legend(loc="lower right", fontsize=8)
        return ax

    def plot_wmae_cdf(self, ax: Any = None) -> Any:
        """Empirical CDF of ``wmae`` per controller; returns the axis."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 4))
        for c, name in enumerate(MC_CONTROLLERS):
            v = np.sort(self.wmae[~self.diverged[:, c], c])
            ax.step(v, np.arange(1, v.size + 1) / max(v.size, 1), where="post", label=name)
        ax.set_xlabel("wmae (sum of MAE / span over the states)")
        ax.set_ylabel("fraction of draws")
        ax.legend(loc="lower right", fontsize=8)
        return ax

    def plot_scatter(self, ax: Any = None, state: int = 0) -> Any:
        """Normalised MAE of one state against normalised CE, per controller; returns the axis."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 4))
        for c, name in enumerate(MC_CONTROLLERS):
            ok = ~self.diverged[:, c]
            ax.scatter(self.nce[ok, c], self.nmae[ok, c, state], s=6, alpha=0.6, label=name)
        ax.set_xlabel("normalised control effort")
        ax.set_ylabel(f"normalised MAE of {self.state_names[state]}")
        ax.legend(loc="best", fontsize=8)
        return ax


def run_montecarlo(
    reference: ReferenceTrajectory,
    uncertainty: Uncertainty,
    settings: MonteCarloSettings = MonteCarloSettings(),
    *,
    nominal: LinearModel | None = None,
    workers: int | None = None,
    scheduler: Any = None,
    progress: Callable[[int, int], None] | bool = False,
) -> MonteCarloResult:
    """Run the Monte Carlo study.

    Parameters
    ----------
    reference : ReferenceTrajectory
        ``x_ref``, ``u_ref`` on the sample grid.
    uncertainty : Uncertainty
        The coefficient distribution.
    settings : MonteCarloSettings
        Samples, seed, preset, chunking.
    nominal : LinearModel, optional
        Nominal model (the GHX if omitted).
    workers : int, optional
        Local processes (default: CPU count; 1 runs in this process).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://HOST:PORT``) or client; chunks then run on that cluster.
    progress : bool or callable
        Show a tqdm bar (True) or call ``progress(done, total)`` after each chunk.
    """
    nominal = nominal or ghx_model()
    targets = [parse_coefficient(c, nominal) for c in uncertainty.coefficients]
    rng = np.random.default_rng(settings.seed)
    values = uncertainty.sample(rng, settings.samples)  # every draw fixed before chunking
    n, m = nominal.n_states, nominal.n_inputs
    basis = named_basis("sin", n)
    tracker = LQRTracker(nominal, settings.preset.Q, settings.preset.R)
    sampled = settings.rate == "1s"
    act = (settings.actuators or ghx_actuators()) if sampled else None
    if sampled:
        engine = "python" if settings.engine == "python" else "auto"
        dt = np.diff(reference.t)
        if dt.size == 0 or np.max(np.abs(dt - 1.0)) > 1e-9:
            raise ValidationError("montecarlo rate 1s: the reference must be sampled every 1 s (the controller's "
                                  "period); resample the data or use rate continuous")
        if act.n_inputs != m:
            raise ValidationError(f"montecarlo actuators: {act.n_inputs} inputs for a model with {m}")
        from ..online.sampled import simulate_sampled

        res = simulate_sampled([Plant.nominal_plant(nominal)], [lqr_controller(tracker, basis)], reference,
                               actuators=act, keep_trajectories=False, engine=engine)
        base_diverged, base_mae, base_ce = bool(res.diverged[0]), res.metrics[0].mae, res.metrics[0].ce_l1
    else:
        probe = build_loop([Plant.nominal_plant(nominal)], [lqr_controller(tracker, basis)],
                           as_signal("x_ref", reference.x_ref, reference.t, n),
                           as_signal("u_ref", reference.u_ref, reference.t, m))
        engine = resolve_engine(settings.engine, probe, SolverOptions())
        base = run_loop(probe, reference.t, engine=engine)
        base_diverged, base_mae, base_ce = bool(base.diverged[0]), base.mae[0], float(base.ce_l1[0])
    if base_diverged:
        raise ValidationError("LQR on the nominal model diverged on this reference; check the data and preset")
    tasks = [{"nominal": nominal, "reference": reference, "preset": settings.preset, "engine": engine,
              "matched_disturbance": settings.matched_disturbance, "targets": targets, "rate": settings.rate,
              "actuators": act, "values": values[i:i + settings.chunk_size],
              "index": np.arange(i, min(i + settings.chunk_size, settings.samples))}
             for i in range(0, settings.samples, settings.chunk_size)]
    parts = _execute(tasks, workers, scheduler, progress)
    C = len(MC_CONTROLLERS)
    N = settings.samples
    mae, ce = np.empty((N, C, n)), np.empty((N, C))
    umin, umax, div = np.empty((N, C, m)), np.empty((N, C, m)), np.empty((N, C), bool)
    acts = {key: np.empty((N, C, m)) for key in ACTUATOR_METRICS} if sampled else None
    for p in parts:
        idx = p["index"]
        mae[idx] = p["mae"].reshape(idx.size, C, n)
        ce[idx] = p["ce"].reshape(idx.size, C)
        umin[idx], umax[idx] = p["u_min"].reshape(idx.size, C, m), p["u_max"].reshape(idx.size, C, m)
        div[idx] = p["diverged"].reshape(idx.size, C)
        for key in acts or ():
            acts[key][idx] = p[key].reshape(idx.size, C, m)
    bounds = default_u_bounds(reference) if settings.u_bounds is None else np.asarray(settings.u_bounds, float)
    excess = np.maximum(np.maximum(bounds[:, 0] - umin, umax - bounds[:, 1]), 0.0).max(axis=2)
    oob = excess > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        nmae, nce = mae / base_mae, ce / base_ce
    span = reference.x_ref.max(axis=0) - reference.x_ref.min(axis=0)
    wmae = np.full((N, C), np.nan)
    for i, c in zip(*np.nonzero(~div & np.all(np.isfinite(mae), axis=2))):
        wmae[i, c] = weighted_mae(mae[i, c], span)
    info = {"samples": N, "seed": settings.seed, "preset": {"name": settings.preset.name, **settings.preset.to_dict()},
            "uncertainty": uncertainty.to_dict(), "engine": engine, "chunk_size": settings.chunk_size,
            "matched_disturbance": settings.matched_disturbance, "u_bounds": bounds.tolist(),
            "n_samples_per_trajectory": int(reference.t.size), "rate": settings.rate, "span": span.tolist(),
            **({"actuators": act.to_dict()} if sampled else {})}
    return MonteCarloResult(tuple(uncertainty.coefficients), values, nmae, nce, div, oob, excess, nominal.state_names,
                            {"mae": np.asarray(base_mae).tolist(), "ce_l1": float(base_ce)}, info, wmae=wmae,
                            actuator=acts, input_names=nominal.input_names)


def _execute(tasks: list[dict[str, Any]], workers: int | None, scheduler: Any,
             progress: Callable[[int, int], None] | bool) -> list[dict[str, np.ndarray]]:
    total = len(tasks)
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(tk["index"]) for tk in tasks), unit="draw", desc="montecarlo")
    done = 0

    def tick(part: dict[str, np.ndarray]) -> None:
        """One chunk finished: the bar moves by its draws, ``progress(chunks done, chunks)``."""
        nonlocal done
        done += 1
        if bar is not None:
            bar.update(len(part["index"]))
        elif callable(progress):
            progress(done, total)

    results: list[dict[str, np.ndarray]] = []
    try:
        if scheduler is not None:
            results = _dask(tasks, scheduler, tick)
        elif (workers or os.cpu_count() or 1) <= 1 or total == 1:
            for tk in tasks:
                results.append(_chunk(tk))
                tick(results[-1])
        else:
            import multiprocessing as mp

            size = min(workers or os.cpu_count() or 1, total)
            with _single_thread_numba(), ProcessPoolExecutor(max_workers=size, mp_context=mp.get_context("spawn")) as pool:
                futures = [pool.submit(_chunk, tk) for tk in tasks]
                for fut in as_completed(futures):
                    results.append(fut.result())
                    tick(results[-1])
    finally:
        if bar is not None:
            bar.close()
    return results


def _dask(tasks: list[dict[str, Any]], scheduler: Any, tick: Callable[[dict[str, np.ndarray]], None]
          ) -> list[dict[str, np.ndarray]]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise ValidationError("--scheduler needs dask: pip install 'adaptive-ies[dask]'") from None
    own = isinstance(scheduler, str)
    try:
        client = Client(scheduler, timeout=30) if own else scheduler
    except (OSError, TimeoutError) as exc:
        raise ValidationError(f"cannot reach the Dask scheduler {scheduler!r}: {exc}") from None
    try:
        futures = client.map(_chunk, tasks, pure=False)
        results = []
        for fut in dask_completed(futures):
            results.append(fut.result())
            tick(results[-1])
        return results
    finally:
        if own:
            client.close()
