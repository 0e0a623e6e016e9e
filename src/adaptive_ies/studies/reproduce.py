"""The paper's study end to end: the two cases at mu = 1.5, the sweep over mu, and ``metrics.json``.

:func:`run_study` simulates everything and returns a :class:`StudyResult`; :func:`write_study`
writes ``metrics.json``, the tables, the figures and ``report.md`` into a folder, atomically (all
files are produced in a temporary sibling folder first, so a failure leaves nothing half-written).

Cost, in batched integrations (the batched solver's price is set by its number of steps, and
barely grows with the batch size): the sweep is split into ``sweep_batches`` batches, and the 8
main runs (plus two cheap side runs for the report's notes) ride in the first, whose trajectories
are kept; the others use ``keep_trajectories=False``. ``lqr_nominal`` does not depend on mu, and
mu = 1.5 is the main runs, so neither is simulated again.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from ..control.lqr import LQRTracker
from ..models.data import Experiment, ReferenceTrajectory
from ..models.linear import ghx_model
from ..models.prediction import simulate_open_loop
from ..simulation.kernel import priming
from ..simulation.metrics import Metrics, compute_metrics
from ..simulation.results import SimulationResult
from .study import (
    CASES,
    CONTROLLERS,
    StudyPreset,
    deployment_metrics,
    ghx_case,
    run_cases,
)

__all__ = ["SWEEP_MULTIPLIERS", "MAIN_MULTIPLIER", "StudyResult", "run_study", "study_reference", "write_study", "open_loop_response",
           "warm_up", "WarmUp"]

#: The paper's multiplier ("50 % uncertainty").
MAIN_MULTIPLIER = 1.5
#: The sweep of the paper's Fig. 4: mu from 1.0 to 2.0 in steps of 0.05.
SWEEP_MULTIPLIERS = tuple(round(1.0 + 0.05 * k, 2) for k in range(21))


@dataclass(frozen=True, eq=False)
class StudyResult:
    """Everything the study computed.

    Attributes
    ----------
    experiment : Experiment
        The data (real or synthetic).
    reference : ReferenceTrajectory
        The Savitzky–Golay reference actually simulated (possibly shortened).
    preset : StudyPreset
        Hyper-parameters.
    runs : dict
        ``(case, controller) -> SimulationResult`` of the main runs at mu = 1.5.
    metrics : dict
        The ``metrics.json`` document.
    open_loop : ndarray, shape (N, n)
        The nominal SINDyC model driven open-loop by the measured inputs (paper Fig. 2).
    """

    experiment: Experiment
    reference: ReferenceTrajectory
    preset: StudyPreset
    runs: dict[tuple[str, str], SimulationResult]
    metrics: dict[str, Any]
    open_loop: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)


def _finite(v: Any) -> Any:
    """JSON-safe copy: non-finite floats become ``None`` (JSON has no NaN)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _metric_doc(m: Metrics, base: Metrics, diverged: bool, t_div: float) -> dict[str, Any]:
    d = m.to_dict(base)
    d["diverged"] = bool(diverged)
    if diverged:
        d["divergence_time_s"] = float(t_div)
    return _finite(d)


def open_loop_response(experiment: Experiment, reference: ReferenceTrajectory) -> np.ndarray:
    """The nominal GHX model driven open-loop by the measured inputs, from the measured x(0).

    The inputs move linearly between samples; on a uniform grid the response is the exact
    first-order-hold discretisation (:func:`~adaptive_ies.models.prediction.simulate_open_loop`),
    otherwise LSODA (rtol 1e-8) integrates it.

    Parameters
    ----------
    experiment : Experiment
        Its measured inputs drive the model (linearly interpolated between samples).
    reference : ReferenceTrajectory
        Gives the time grid [s] (possibly shortened).

    Returns
    -------
    ndarray, shape (N, n)
        The model's states at the samples.
    """
    model = ghx_model()
    t = reference.t
    u = experiment.u[: t.size]
    dt = np.diff(t)
    if np.allclose(dt, dt[0], rtol=1e-12, atol=0.0):
        # exact, and cheaper than a solver on the 5,251 samples; the numpy recursion: compiling
        # the numba one would cost a first run more than it saves
        return simulate_open_loop(model, t, u, experiment.x[0], hold="linear", compiled=False)
    from scipy.integrate import solve_ivp

    def rhs(tt: float, x: np.ndarray) -> np.ndarray:
        uu = np.array([np.interp(tt, t, u[:, j]) for j in range(u.shape[1])])
        return model.A @ x + model.B @ uu + model.D

    # max_step = one sample so no input step between samples is skipped
    sol = solve_ivp(rhs, (t[0], t[-1]), experiment.x[0], t_eval=t, method="LSODA", rtol=1e-8, atol=1e-10,
                    max_step=float(np.min(dt)))
    return sol.y.T


def study_reference(experiment: Experiment, n_samples: int | None = None) -> ReferenceTrajectory:
    """The Savitzky–Golay reference of the whole experiment, then shortened to ``n_samples``.

    Filtering first keeps a shortened study's reference identical to the start of the full one.
    """
    reference = experiment.reference()
    if n_samples is not None:
        reference = reference.truncate(min(int(n_samples), reference.n_samples))
    return reference


def _batches(items: list[Any], count: int) -> list[list[Any]]:
    """Split ``items`` into ``count`` consecutive groups of nearly equal size."""
    count = max(1, min(int(count), len(items)))
    edges = np.linspace(0, len(items), count + 1).round().astype(int)
    return [items[a:b] for a, b in zip(edges[:-1], edges[1:]) if b > a]


def run_study(
    experiment: Experiment,
    preset: StudyPreset,
    *,
    n_samples: int | None = None,
    multipliers: Sequence[float] = SWEEP_MULTIPLIERS,
    sweep_batches: int = 1,
    progress: bool = True,
    ready: Callable[[ReferenceTrajectory, np.ndarray], Any] | None = None,
) -> StudyResult:
    """Simulate the paper's study on ``experiment`` with ``preset``.

    Parameters
    ----------
    experiment : Experiment
        The TEDS experiment (:func:`~adaptive_ies.models.data.load_teds_csv`) or the synthetic default.
    preset : StudyPreset
        Hyper-parameters (``load_preset("tuned")`` or ``"paper"``).
    n_samples : int, optional
        Shorten the horizon to the first ``n_samples`` samples (tests, quick looks).
    multipliers : sequence of float
        The sweep's mu values (the paper's 1.0, 1.05, ..., 2.0 by default; empty: no sweep).
    sweep_batches : int
        Number of batched integrations the sweep is split into (one progress tick each).
    progress : bool
        Show a tqdm progress bar on the sweep.
    ready : callable, optional
        Called as ``ready(reference, open_loop)`` once the runs are set up, before the first
        simulation: the command line draws Fig. 2 there and then waits for the driver that
        :func:`warm_up` compiles.

    Returns
    -------
    StudyResult
    """
    reference = study_reference(experiment, n_samples)
    n = reference.n_samples
    open_loop = open_loop_response(experiment, reference)

    # The main runs ride in the same batched integration as the first part of the sweep: the
    # batched solver's cost is set by its step count and barely grows with the batch, so one
    # batch is far cheaper than two. Two side runs serve the report's notes (the figure
    # caption's theta_lr = 1.5); they change no definition.
    tracker, cases, side, groups, first = _first_batch(preset, tuple(multipliers), sweep_batches)
    todo = _sweep_todo(multipliers)
    if ready is not None:
        ready(reference, open_loop)
    from tqdm.auto import tqdm

    bar = tqdm(total=len(todo), desc="sweep", unit="run", disable=not progress or not todo)
    index, batch = run_cases([*cases, side, *first], reference, keep_trajectories=True)
    main_index = [entry for entry in index if entry[0] in (*cases, side)]
    sweep_first = [entry for entry in index if entry[0] not in (*cases, side)]
    bar.update(len(sweep_first))
    runs: dict[tuple[str, str], SimulationResult] = {}
    by_key: dict[tuple[str, str], int] = {}
    for c, name, i in main_index:
        key = (c.case if c is not side else "matched_disturbance_theta_1.5", name)
        by_key[key] = i
        runs[key] = batch.runs[i]
    # normalise each case by its own LQR-on-nominal run (both are the same simulation)
    bases = {case: batch.metrics[by_key[(case, "lqr_nominal")]] for case in CASES}
    base = bases["matched_disturbance"]

    doc_cases: dict[str, Any] = {}
    for case in CASES:
        ctrls = {}
        for name in CONTROLLERS:
            i = by_key[(case, name)]
            ctrls[name] = _metric_doc(batch.metrics[i], bases[case], batch.diverged[i], batch.divergence_time[i])
            ctrls[name].update(deployment_metrics(batch.runs[i], cases[CASES.index(case)].plants[name], reference))
        doc_cases[case] = {"controllers": ctrls}

    # Notes: the same runs measured against the raw measured states instead of the filtered
    # reference (a candidate reason for the paper's larger nominal MAE), and the theta_lr = 1.5 runs.
    x_meas = experiment.x[:n]
    vs_measured = {}
    for (case, name), i in by_key.items():
        r = batch.runs[i]
        m = compute_metrics(r.t, r.x, x_meas, r.u)
        vs_measured[f"{case}/{name}"] = {"mae": m.mae.tolist()}
    base_meas = np.array(vs_measured["no_disturbance/lqr_nominal"]["mae"])
    for v in vs_measured.values():
        v["nmae"] = (np.array(v["mae"]) / base_meas).tolist()
    caption = {name: _metric_doc(batch.metrics[by_key[("matched_disturbance_theta_1.5", name)]], base,
                                 batch.diverged[by_key[("matched_disturbance_theta_1.5", name)]],
                                 batch.divergence_time[by_key[("matched_disturbance_theta_1.5", name)]])
               for name in ("lqr_perturbed", "mrac_explicit_d")}

    first_results = [(batch.metrics[i], batch.diverged[i], batch.divergence_time[i]) for _, _, i in sweep_first]
    sweep = _run_sweep(reference, preset, tracker, multipliers, batch, by_key, bases, groups, first_results, bar)
    bar.close()

    doc = {
        "data": {"source": experiment.label(), "synthetic": bool(experiment.synthetic), "n_samples": int(n),
                 "dt": float(np.median(np.diff(reference.t)))},
        "preset": preset.name,
        "hyperparameters": preset.to_dict(),
        "multiplier": MAIN_MULTIPLIER,
        "cases": doc_cases,
        "sweep": sweep,
        "notes": _finite({
            "error_against_measured_states": vs_measured,
            "theta_lr_1.5": caption,
            "first_batch_cpu_s": batch.cpu_s,
        }),
    }
    return StudyResult(experiment, reference, preset, runs, doc, open_loop)


@functools.lru_cache(maxsize=4)
def _first_batch(preset: StudyPreset, multipliers: tuple[float, ...], sweep_batches: int) -> tuple:
    """``(tracker, main cases, side case, sweep groups, first group's cases)`` of :func:`run_study`
    (kept for the next call with the same arguments: :func:`warm_up`'s compile builds the same)."""
    # one LQR design for every case: it depends on neither the case nor mu, so 123 identical
    # Riccati solves would repeat the same work
    tracker = LQRTracker(ghx_model(), preset.Q, preset.R)
    cases = [ghx_case(c, MAIN_MULTIPLIER, preset, tracker=tracker) for c in CASES]
    side = ghx_case("matched_disturbance", MAIN_MULTIPLIER, preset, theta_lr=1.5 * np.eye(2),
                    controllers=("lqr_perturbed", "mrac_explicit_d"), tracker=tracker)
    todo = _sweep_todo(multipliers)
    groups = _batches(todo, sweep_batches) if todo else []
    first = [ghx_case(case, mu, preset, controllers=(name,), tracker=tracker)
             for case, mu, name in (groups[0] if groups else [])]
    return tracker, cases, side, groups, first


class WarmUp:
    """The compile :func:`warm_up` started: a forked child process, or a thread where there is no fork.

    Attributes
    ----------
    pid : int or None
        The child's process id (None for a thread).
    """

    def __init__(self, pid: int | None = None, thread: threading.Thread | None = None,
                 share: Callable[[], Any] | None = None, signal_fd: int | None = None,
                 metrics: Callable[[], Any] | None = None):
        self.pid, self.thread = pid, thread
        self._share, self._fd, self._metrics = share, signal_fd, metrics

    @property
    def compiling(self) -> bool:
        """Whether a compile goes on elsewhere (False: the driver was in numba's cache, and is loaded)."""
        return self.pid is not None or (self.thread is not None and self.thread.is_alive())

    def share(self) -> None:
        """Compile this process's share of the driver's layers (once), then tell the child, which
        compiles the other share meanwhile and then the driver itself. Call it first thing: the
        child waits for it before compiling the driver."""
        share, self._share = self._share, None
        try:
            # a share that fails is compiled with the driver, which raises what is wrong
            with contextlib.suppress(Exception):
                if share is not None:
                    share()
        finally:
            self._signal()

    def _signal(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.write(fd, b"1")
            except OSError:  # the child is gone: it compiles nothing more
                pass
            os.close(fd)

    def join(self, timeout: float | None = None) -> bool:
        """Compile this process's share (:meth:`share`) and the metrics of a sampled trajectory,
        then wait for the driver; True when it finished (a failed child too: the caller then
        compiles what is missing).

        ``timeout`` [s] applies to a thread; a child is waited for (its compile is bounded).
        """
        self.share()
        metrics, self._metrics = self._metrics, None
        if metrics is not None:
            metrics()
        if self.thread is not None:
            self.thread.join(timeout)
            return not self.thread.is_alive()
        if self.pid is not None:
            try:
                os.waitpid(self.pid, 0)
            except ChildProcessError:  # reaped already
                pass
            self.pid = None
        return True

    def cancel(self) -> None:
        """Stop a child still compiling (the run failed before it needed the driver); a thread is left to end."""
        self._share = self._metrics = None
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        self._signal()
        self.join()


def warm_up(preset: StudyPreset, *, multipliers: Sequence[float] = SWEEP_MULTIPLIERS,
            sweep_batches: int = 1, fork: bool | None = None) -> WarmUp:
    """Start compiling the study's simulation driver; :meth:`WarmUp.share` at once, and
    :meth:`WarmUp.join` before simulating.

    The compile simulates the study's first batch over a 3-sample reference, so numba compiles (or
    loads from its disk cache) the very driver :func:`run_study` calls. numba's compiler is mostly
    Python and holds the GIL, so a thread would compete with the caller's own work; so a forked
    child (``fork``: where ``os.fork`` exists and the machine has two cores or more) compiles, and
    leaves the compiled driver in numba's disk cache, from which the caller loads it. The caller
    compiles the shorter share of the driver's layers meanwhile (:meth:`WarmUp.share`,
    :func:`~adaptive_ies.simulation.kernel.priming`), then, at :meth:`WarmUp.join`, the metrics of
    a sampled trajectory (the notes' error against the measured states); the child the longer
    share, then the driver. The caller has the data, Fig. 2, the simulations and the files to do
    besides, so the child takes the longer share and the caller's critical path stays short. Only
    the first run in an empty numba cache gains; with a warm cache (the driver is there) it loads
    the driver and starts nothing.
    """
    t = np.arange(3.0)
    tiny = ReferenceTrajectory(t, np.zeros((3, 2)), np.zeros((3, 2)))

    def compile_driver() -> None:
        _, cases, side, _, first = _first_batch(preset, tuple(multipliers), sweep_batches)
        run_cases([*cases, side, *first[:1]], tiny, keep_trajectories=True)

    def compile_metrics() -> None:
        x = np.zeros((3, 2))
        compute_metrics(t, x, x, x)

    def compile_share() -> None:
        with priming("rest"):
            compile_driver()

    if fork is None:
        fork = hasattr(os, "fork") and (os.cpu_count() or 1) >= 2
    if fork:
        cached = False
        # a warm cache: load the driver here, and nothing to compile (what fails here, run_study
        # meets again and raises)
        with contextlib.suppress(Exception), priming(None) as found:
            compile_driver()
            cached = found.cached
        if cached:
            return WarmUp()
        r, w = os.pipe()
        try:
            pid = os.fork()
        except OSError:
            os.close(r)
            os.close(w)
            pid = -1
        if pid == 0:  # pragma: no cover - runs in the child
            code = 0
            try:
                os.close(w)
                devnull = os.open(os.devnull, os.O_WRONLY)  # the caller's output stays its own
                os.dup2(devnull, 1)
                os.dup2(devnull, 2)
                with priming("rhs"):  # the longer share: the caller has other work after its own
                    compile_driver()
                os.read(r, 1)  # the caller's share is in the cache (or the caller is gone)
                compile_driver()
            except BaseException:  # noqa: BLE001 - the caller compiles what is missing and raises there
                code = 1
            finally:
                os._exit(code)
        if pid > 0:
            os.close(r)
            return WarmUp(pid=pid, share=compile_share, signal_fd=w, metrics=compile_metrics)
    thread = threading.Thread(target=compile_driver, name="adaptive-ies warm-up", daemon=True)
    thread.start()
    return WarmUp(thread=thread, metrics=compile_metrics)


def _sweep_todo(multipliers: Sequence[float]) -> list[tuple[str, float, str]]:
    """The sweep runs that need a simulation of their own: not lqr_nominal (it does not depend on
    mu) and not mu = 1.5 (the main runs)."""
    return [(case, float(mu), name) for case in CASES for mu in multipliers for name in CONTROLLERS
            if name != "lqr_nominal" and not np.isclose(float(mu), MAIN_MULTIPLIER)]


def _run_sweep(reference, preset, tracker, multipliers, main_batch, by_key, bases, groups, first_results, bar):
    """The sweep records (one per case, multiplier and controller); simulates groups[1:]."""
    records: dict[tuple[str, float, str], dict[str, Any]] = {}

    def record(case: str, mu: float, name: str, m: Metrics, diverged: bool, t_div: float) -> None:
        nm = m.normalised(bases[case])
        rec = {"case": case, "multiplier": float(mu), "controller": name,
               "nmae": None if diverged else nm["nmae"], "nce": None if diverged else nm["nce"],
               "diverged": bool(diverged)}
        if diverged:
            rec["divergence_time_s"] = float(t_div)
        records[(case, float(mu), name)] = _finite(rec)

    for case in CASES:
        for mu in multipliers:
            for name in CONTROLLERS:
                if name == "lqr_nominal" or np.isclose(float(mu), MAIN_MULTIPLIER):
                    i = by_key[(case, name)]
                    record(case, mu, name, main_batch.metrics[i], main_batch.diverged[i],
                           main_batch.divergence_time[i])
    if groups:
        for (case, mu, name), res in zip(groups[0], first_results):
            record(case, mu, name, *res)
    for group in groups[1:]:
        cases = [ghx_case(case, mu, preset, controllers=(name,), tracker=tracker) for case, mu, name in group]
        index, res = run_cases(cases, reference, keep_trajectories=False)
        for (case, mu, name), (_, _, i) in zip(group, index):
            record(case, mu, name, res.metrics[i], res.diverged[i], res.divergence_time[i])
        bar.update(len(group))
    order = {c: k for k, c in enumerate(CONTROLLERS)}
    return [records[k] for k in sorted(records, key=lambda k: (CASES.index(k[0]), k[1], order[k[2]]))]


def write_study(result: StudyResult, out_dir: str | PathLike[str], *, drawn: dict[str, bytes] | None = None
                ) -> list[Path]:
    """Write ``metrics.json``, the tables (CSV, Markdown), the figures (PNG) and ``report.md``.

    Everything is produced in a temporary folder next to ``out_dir`` and moved in only when
    complete, so a failure never leaves half-written files in ``out_dir``. ``drawn``: figures
    drawn already (:func:`~adaptive_ies.studies.figures.draw_open_loop`), written as they are.

    Returns
    -------
    list of Path
        The files written.
    """
    from ..io import atomic_folder, write_json
    from .figures import study_figures
    from .report import study_tables, write_report

    def fill(tmp: Path) -> None:
        write_json(tmp / "metrics.json", result.metrics)
        tables = study_tables(result.metrics, tmp)
        figures = study_figures(result, tmp, drawn=drawn)
        write_report(result, tables, figures, tmp / "report.md")

    return atomic_folder(out_dir, fill)
