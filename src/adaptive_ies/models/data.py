"""Experiment data: the TEDS CSV loader, the Savitzky–Golay reference and the embedded default.

The real TEDS experiment is read by path (it is not shipped with the package); without a path the
package uses :func:`synthetic_experiment`, a deterministic TEDS-like test generated from a
documented truth model, and labelled synthetic wherever it appears.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from ..exceptions import DataError
from .linear import GHX_A, GHX_B, GHX_D

__all__ = [
    "Experiment",
    "ReferenceTrajectory",
    "load_teds_csv",
    "savgol_reference",
    "synthetic_experiment",
    "TEDS_STATE_COLUMNS",
    "TEDS_INPUT_COLUMNS",
    "TEDS_TIME_COLUMN",
    "SYNTHETIC_TRUTH",
    "SYNTHETIC_EXOGENOUS",
]

TEDS_TIME_COLUMN = "time_sec"
TEDS_STATE_COLUMNS = ("mflow_GHX_bypass", "qghx_kW")
TEDS_INPUT_COLUMNS = ("opening_PV006", "mflow_pump_out")
GHX_STATE_NAMES = ("m_dot_bypass", "Q_ghx")
GHX_INPUT_NAMES = ("PV006", "m_dot_pump_out")


@dataclass(frozen=True, eq=False)
class ReferenceTrajectory:
    """Sampled reference ``x_ref(t)``, ``u_ref(t)``, linearly interpolated between samples.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times [s], strictly increasing.
    x_ref : ndarray, shape (N, n)
        State reference [state units].
    u_ref : ndarray, shape (N, m)
        Input reference (feed-forward) [input units].
    w : ndarray, shape (N, k), optional
        Measured exogenous inputs at the samples (for models with ``E``), linear in between.
    """

    t: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    w: np.ndarray | None = None

    def truncate(self, n_samples: int) -> "ReferenceTrajectory":
        """Return the first ``n_samples`` samples (at least 2)."""
        n_samples = int(n_samples)
        if n_samples < 2:
            raise DataError(f"a reference needs at least 2 samples, asked for {n_samples}")
        w = None if self.w is None else self.w[:n_samples]
        return ReferenceTrajectory(self.t[:n_samples], self.x_ref[:n_samples], self.u_ref[:n_samples], w)

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.size)


@dataclass(frozen=True, eq=False)
class Experiment:
    """A measured (or synthetic) closed-loop test: time, states and inputs.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Time [s].
    x : ndarray, shape (N, n)
        Measured states.
    u : ndarray, shape (N, m)
        Measured inputs.
    state_names, input_names : tuple of str
        Names of the columns of ``x`` and ``u``.
    source : str
        Where the data came from (a file name, or a description of the synthetic generator).
    synthetic : bool
        True for generated data; reports must say so.
    extra : dict of str to ndarray
        Further columns kept as they were read.
    w : ndarray, shape (N, k), optional
        Measured exogenous inputs (disturbances the controller sees but does not set, e.g. the
        GHX's inlet temperatures); shape (N, 0) when omitted.
    exogenous_names : tuple of str
        Names of the columns of ``w``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    state_names: tuple[str, ...] = GHX_STATE_NAMES
    input_names: tuple[str, ...] = GHX_INPUT_NAMES
    source: str = ""
    synthetic: bool = False
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    w: np.ndarray | None = None
    exogenous_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        names = tuple(str(s) for s in self.exogenous_names)
        w = np.zeros((np.asarray(self.t).size, len(names))) if self.w is None else np.asarray(self.w, float)
        if w.ndim == 1:
            w = w[:, None]
        if w.ndim != 2 or w.shape[1] != len(names):
            raise DataError(
                f"Experiment: w has shape {w.shape} but {len(names)} exogenous names; give one column per name"
            )
        object.__setattr__(self, "w", w)
        object.__setattr__(self, "exogenous_names", names)

    @property
    def n_exogenous(self) -> int:
        """Number of measured exogenous inputs k."""
        return int(self.w.shape[1])

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Median sample period [s]."""
        return float(np.median(np.diff(self.t)))

    def reference(self, window: int = 501, polyorder: int = 2) -> ReferenceTrajectory:
        """Savitzky–Golay reference of spec section 3 (``x_ref`` filtered, ``u_ref`` and ``w`` raw)."""
        w = self.w.copy() if self.n_exogenous else None
        return ReferenceTrajectory(self.t.copy(), savgol_reference(self.x, window, polyorder), self.u.copy(), w)

    def label(self) -> str:
        """A short description for tables and figures ("... (synthetic)" for generated data)."""
        return f"{self.source} (synthetic)" if self.synthetic else self.source


def savgol_reference(x: np.ndarray, window: int = 501, polyorder: int = 2) -> np.ndarray:
    """Filter each column of ``x`` with a Savitzky–Golay filter (scipy's ``mode="interp"``).

    Parameters
    ----------
    x : ndarray, shape (N, n)
        Measured states.
    window : int
        Odd window length [samples]; the paper uses 501.
    polyorder : int
        Polynomial order; the paper uses 2.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise DataError(f"savgol_reference: expected an (N, n) array, got shape {x.shape}")
    if window % 2 == 0 or window <= polyorder:
        raise DataError(f"savgol window must be odd and larger than polyorder={polyorder}, got {window}")
    if x.shape[0] < window:
        raise DataError(
            f"the Savitzky-Golay window of {window} samples is longer than the data ({x.shape[0]} samples): give "
            "data of at least that many rows (identify sets the window with --savgol-window)"
        )
    from scipy.signal import savgol_filter  # imported when used: ~0.7 s of a first import

    return savgol_filter(x, window, polyorder, axis=0, mode="interp")


def _read_numeric_csv(path: Path, columns: Sequence[str]) -> dict[str, np.ndarray]:
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise DataError(f"data file not found: {path}") from None
    except IsADirectoryError:
        raise DataError(f"data path is a directory, not a CSV file: {path}") from None
    except OSError as exc:
        raise DataError(f"cannot read data file {path}: {exc.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise DataError(f"{path}: the file is empty") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: not a readable CSV file ({exc})") from None
        header = [h.strip() for h in header]
        missing = [c for c in columns if c not in header]
        if missing:
            raise DataError(
                f"{path}: missing column(s) {', '.join(missing)}; the file has {', '.join(header) or 'no columns'}"
                " (rename the columns to these names; identify maps other names with --time, --states, --inputs "
                "and --exogenous)"
            )
        idx = [header.index(c) for c in columns]
        rows: list[list[float]] = []
        try:
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) < len(header):
                    raise DataError(f"{path}, line {lineno}: expected {len(header)} cells, got {len(row)}")
                values = []
                for j, c in zip(idx, columns):
                    cell = row[j].strip()
                    try:
                        v = float(cell)
                    except ValueError:
                        raise DataError(f"{path}, line {lineno}: column {c} is not a number ({cell!r})") from None
                    if not np.isfinite(v):
                        raise DataError(f"{path}, line {lineno}: column {c} is {cell!r}; remove or fill that row")
                    values.append(v)
                rows.append(values)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: not a readable CSV file ({exc})") from None
    if len(rows) < 2:
        raise DataError(f"{path}: needs at least 2 data rows, got {len(rows)}")
    data = np.array(rows)
    return {c: data[:, k] for k, c in enumerate(columns)}


def load_teds_csv(
    path: str | PathLike[str],
    *,
    states: Sequence[str] = TEDS_STATE_COLUMNS,
    inputs: Sequence[str] = TEDS_INPUT_COLUMNS,
    time: str = TEDS_TIME_COLUMN,
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    extra: Sequence[str] = (),
    exogenous: Sequence[str] = (),
) -> Experiment:
    """Read a TEDS-format CSV file (one row per sample) into an :class:`Experiment`.

    Parameters
    ----------
    path : path-like
        The CSV file (for example ``../shared/data/teds/experiment_ghx_formatted.csv``).
    states, inputs : sequence of str
        Column names of the states and inputs (spec section 3 defaults).
    time : str
        Column name of the time [s]; must be strictly increasing.
    state_names, input_names : sequence of str, optional
        Names to give the states and inputs (GHX names by default for the default columns,
        else the column names).
    extra : sequence of str
        Further columns to keep in ``Experiment.extra``.
    exogenous : sequence of str
        Columns of measured exogenous inputs ``w`` (for the TEDS GHX ``T_pump_in`` and
        ``T_heater_out`` [K]), kept in ``Experiment.w`` under their column names.

    Raises
    ------
    DataError
        Missing file or columns, non-numeric or non-finite cells, fewer than 2 rows, or time
        that does not strictly increase.
    """
    path = Path(path)
    states, inputs, extra, exogenous = tuple(states), tuple(inputs), tuple(extra), tuple(exogenous)
    if not states or not inputs:
        raise DataError("give at least one state column and one input column")
    cols = (time, *states, *inputs, *exogenous, *(c for c in extra if c not in exogenous))
    if len(set(cols)) != len(cols):
        raise DataError(f"a column is named twice among time, states, inputs, exogenous inputs: {', '.join(cols)}")
    d = _read_numeric_csv(path, cols)
    t = d[time]
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise DataError(
            f"{path}: column {time} must strictly increase; row {k + 2} has {t[k + 1]} after {t[k]}"
        )
    if state_names is None:
        state_names = GHX_STATE_NAMES if states == TEDS_STATE_COLUMNS else states
    if input_names is None:
        input_names = GHX_INPUT_NAMES if inputs == TEDS_INPUT_COLUMNS else inputs
    return Experiment(
        t=t,
        x=np.column_stack([d[c] for c in states]),
        u=np.column_stack([d[c] for c in inputs]),
        state_names=tuple(state_names),
        input_names=tuple(input_names),
        source=path.name,
        synthetic=False,
        extra={c: d[c] for c in extra},
        w=np.column_stack([d[c] for c in exogenous]) if exogenous else None,
        exogenous_names=exogenous,
    )


#: Truth model of the embedded synthetic experiment (:func:`synthetic_experiment`). It is the GHX
#: SINDyC model of spec section 2 with a small model-form error, the size of the paper model's own
#: error on the real test: the bypass pole 3 % slower and the heat-transfer gain ``A[1,0]`` 5 %
#: lower; valve authority on both states up 3-4 %; pump authority on ``Q_ghx`` down 3 %; an extra
#: 0.1 kW/s of heat input; and a heat input proportional to the change of the GHX's temperature
#: difference ``(T_heater_out - T_pump_in)`` from its initial value (``exogenous_gain`` [kW/(K s)]),
#: a measured exogenous input that the paper's model does not know. So LQR designed on the nominal
#: model tracks the reference about as well as on the real data, and the study's perturbation of
#: the plant costs it, as on the real data. Documented so the data can be regenerated independently.
SYNTHETIC_TRUTH = {
    "A": (GHX_A * np.array([[0.97, 1.0], [0.95, 1.0]])).tolist(),
    "B": (GHX_B * np.array([[1.03, 1.0], [1.04, 0.97]])).tolist(),
    "D": (GHX_D + np.array([0.0, 0.10])).tolist(),
    "exogenous_gain": 5e-4,  # d Q_ghx/dt += gain * (dT(t) - dT(0)), dT = T_heater_out - T_pump_in [K]
    "noise_std": [0.0006, 0.25],  # measurement noise [kg/s, kW], that of the real test's sample-to-sample steps
    "seed": 20240611,
    # input profile of the real TEDS test: PV006 opens fully at 316 s and closes at 2059 s; the
    # pump flow dips when the valve opens, then creeps up, with a seeded slow wander
    "valve_open_s": [316.0, 2059.0],
    "pump_flow": {"before": 0.70, "after": 0.62, "creep": 0.04, "creep_tau_s": 1500.0, "dip": 0.40,
                  "dip_tau_s": 40.0, "wander_std": 0.0003, "wander_window": 101},
}

#: Names of the exogenous columns of the synthetic experiment (those of the TEDS CSV files).
SYNTHETIC_EXOGENOUS = ("T_pump_in", "T_heater_out")


def _synthetic_inputs(t: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Valve pulse, pump flow and inlet temperatures shaped like the real TEDS test.

    Returns ``u`` (N, 2): PV006 [-], pump flow [kg/s]; and ``w`` (N, 2): ``T_pump_in``,
    ``T_heater_out`` [K] (the heater outlet cools once the valve closes, as in the test).
    """
    truth = SYNTHETIC_TRUTH
    t_open, t_close = truth["valve_open_s"]
    pf = truth["pump_flow"]
    valve = np.where((t >= t_open) & (t < t_close), 1.0, 0.0)
    since = np.clip(t - t_open, 0.0, None)
    pump = np.where(t >= t_open, pf["after"] + pf["creep"] * (1 - np.exp(-since / pf["creep_tau_s"])),
                    pf["before"] + 0.01 * np.sin(2 * np.pi * t / 900.0))
    pump -= pf["dip"] * np.exp(-since / pf["dip_tau_s"]) * (t >= t_open)  # the dip at valve opening
    # slow pump-speed wander: a seeded random walk, low-pass filtered
    walk = np.cumsum(rng.normal(0.0, pf["wander_std"], t.size))
    width = min(int(pf["wander_window"]), t.size)  # "same" keeps the length only for a kernel no longer than the signal
    walk = np.convolve(walk - walk.mean(), np.ones(width) / width, mode="same")
    u = np.column_stack([valve, np.clip(pump + walk, 0.2, 0.85)])
    closed = np.clip(t - t_close, 0.0, None)
    t_in = 409.0 - 12.0 * np.exp(-since / 300.0) * (1 - np.exp(-since / 60.0)) * (t >= t_open)
    t_in += 0.8 * np.sin(2 * np.pi * t / 2100.0)
    t_hot = 536.0 + 5.0 * (1 - np.exp(-since / 600.0)) * (t >= t_open)
    t_hot -= 130.0 * (1 - np.exp(-closed / 700.0)) * (t >= t_close)
    return u, np.column_stack([t_in, t_hot])


def synthetic_experiment(n_samples: int = 5251, dt: float = 1.0, seed: int | None = None) -> Experiment:
    """Generate the embedded default experiment: a deterministic, TEDS-like synthetic GHX test.

    The truth model is :data:`SYNTHETIC_TRUTH` (the GHX model with a small model-form error and an
    effect of the measured inlet temperatures), driven by the input profile of the real test (a
    valve pulse, a varying pump flow) held over each sample, integrated by LSODA, and observed
    through seeded Gaussian measurement noise. Same arguments give the same bytes.

    Parameters
    ----------
    n_samples : int
        Number of samples (5,251 like the real test).
    dt : float
        Sample period [s].
    seed : int, optional
        Seed of the :class:`numpy.random.Generator`; the documented default if omitted.

    Returns
    -------
    Experiment
        With ``synthetic=True``, a source that says so, and the exogenous inputs ``T_pump_in`` and
        ``T_heater_out`` [K] in ``w``.
    """
    if n_samples < 2 or dt <= 0:
        raise DataError(f"synthetic_experiment needs n_samples >= 2 and dt > 0, got {n_samples}, {dt}")
    truth = SYNTHETIC_TRUTH
    rng = np.random.default_rng(truth["seed"] if seed is None else seed)
    t = np.arange(n_samples) * float(dt)
    u, w = _synthetic_inputs(t, rng)
    A, B, D = (np.array(truth[k]) for k in ("A", "B", "D"))
    gain = truth["exogenous_gain"]
    dT = w[:, 1] - w[:, 0]

    def rhs(tt: float, x: np.ndarray) -> np.ndarray:
        k = min(int(tt / dt), n_samples - 1)  # zero-order hold on the sampled inputs
        dx = A @ x + B @ u[k] + D
        dx[1] += gain * (dT[k] - dT[0])
        return dx

    # start at the truth model's equilibrium for the first input, as the real test starts at rest
    x0 = -np.linalg.solve(A, B @ u[0] + D)
    from scipy.integrate import solve_ivp  # imported when used: ~0.8 s of a first import

    sol = solve_ivp(rhs, (t[0], t[-1]), x0, t_eval=t, method="LSODA", rtol=1e-8, atol=1e-10, max_step=dt)
    x = sol.y.T + rng.normal(0.0, 1.0, (n_samples, 2)) * np.array(truth["noise_std"])
    return Experiment(
        t=t,
        x=x,
        u=u,
        source="embedded synthetic TEDS-like GHX experiment (adaptive_ies.models.data.synthetic_experiment)",
        synthetic=True,
        w=w,
        exogenous_names=SYNTHETIC_EXOGENOUS,
    )
