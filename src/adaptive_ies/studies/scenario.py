"""Scenario files: a TOML description of plant, nominal model, uncertainty, reference, controller
and simulation settings, turned into ready-to-run objects.

The schema (every table and key optional unless marked; unknown keys are errors that name the key
path) is documented in ``docs/scenarios.md`` and by the examples in ``examples/``.
"""

from __future__ import annotations

import importlib
import math
import tomllib
from dataclasses import dataclass, replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from ..control.lqr import LQRTracker
from ..control.mrac import (
    Controller,
    MRACSettings,
    ReferenceModel,
    lqr_controller,
    mrac_controller,
)
from ..exceptions import AdaptiveIESError, ScenarioError
from ..laws.registry import LAWS
from ..models.actuators import Actuators, ghx_actuators
from ..models.basis import Basis, expression_basis, named_basis, parse_expression
from ..models.data import ReferenceTrajectory, load_teds_csv, synthetic_experiment
from ..models.linear import LinearModel, ghx_model
from ..models.plant import Plant, parse_entry, perturb
from ..simulation.integrate import METHODS, SolverOptions
from ..simulation.signals import as_signal
from ..validation import as_matrix, as_vector
from .references import feasible_reference

__all__ = ["SAMPLED_TABLES", "SCHEMA", "SampledController", "Scenario", "load_scenario", "parse_scenario", "read_toml"]

#: Allowed keys per table, with the type each takes ("matrix", "vector", "number", "str",
#: "bool", "list[str]", "basis", "initial", "int", "number|vector", "str|vector").
SCHEMA: dict[str, dict[str, str]] = {
    "scenario": {"name": "str", "description": "str"},
    "nominal": {"model": "str", "file": "str", "A": "matrix", "B": "matrix", "D": "vector", "E": "matrix",
                "exogenous": "list[str]",
                "state_names": "list[str]", "input_names": "list[str]",
                "state_units": "list[str]", "input_units": "list[str]"},
    "plant": {"A": "matrix", "B": "matrix", "D": "vector", "E": "matrix", "multiplier": "number", "entries": "list[str]",
              "theta_nl": "matrix", "basis": "basis", "disturbance": "list[str]"},
    "reference": {"kind": "str", "data": "str", "exogenous": "list[str]", "savgol_window": "int", "savgol_order": "int",
                  "n_samples": "int", "A_m": "matrix", "B_m": "matrix", "command": "list[str]",
                  "x_ref": "list[str]", "u_ref": "list[str]", "t_end": "number", "dt": "number",
                  "variant": "str"},
    "controller": {"kind": "str", "Q": "number|vector", "R": "number|vector", "gamma": "number",
                   "q_lyap": "number|vector", "sigma": "number", "explicit_d": "bool", "use_basis": "bool",
                   "basis": "basis", "initial": "initial", "compare_lqr": "bool", "leak_to": "str",
                   "e_modification": "number", "dead_zone": "number|vector", "projection": "number|table",
                   "projection_eps": "number", "crm": "number|vector", "augmented_error": "bool", "gamma_d": "number",
                   "fixed_blocks": "list[str]"},
    "simulation": {"method": "str", "rtol": "number", "atol": "number", "x0": "vector", "xm0": "vector"},
    "actuators": {"preset": "str", "lower": "number|vector", "upper": "number|vector", "rate": "number|vector",
                  "tau": "number|vector"},
}
# the registered laws that are options of the MRAC design have a table of [controller] each
# ([controller.concurrent]), declared by the law
SCHEMA["controller"].update({_law.option: "table" for _law in LAWS if _law.option})
#: the keys of [controller] that kind = "mrac" reads (the registered laws' follow)
_MRAC_KEYS = frozenset(SCHEMA["controller"]) - {"kind"}
# each registered law's keys of [controller] (adaptive_ies.laws), declared by the law
for _law in LAWS:
    SCHEMA["controller"].update(_law.scenario_keys)
# Each sampled-data table's module declares its keys (their values are checked again, with the ranges,
# by its own settings function). They are read when a scenario gives the table, because the modules
# bring the MPC and numba, which a restarted runtime must not load before its first tick.
_SAMPLED_KEYS = {"governor": ("governor", "GOVERNOR_KEYS"), "mpc_adaptive": ("mpc_adaptive", "RLS_KEYS"),
                 "one_step": ("one_step", "ONE_STEP_KEYS")}
#: Keys of a sampled-data table that are the controller's, not its settings': ``[one_step] move_scale``
#: (:func:`_one_step_move_scale`).
_SAMPLED_EXTRA = {"one_step": {"move_scale": "str|vector"}}
#: The tables that make a scenario a sampled-data loop (:class:`SampledController`).
SAMPLED_TABLES = tuple(_SAMPLED_KEYS)


def _schema(table: str) -> dict[str, str] | None:
    """The keys of ``table`` and their types (None: not a table), a sampled-data table's read from its module."""
    if table not in SCHEMA and table in _SAMPLED_KEYS:
        module, name = _SAMPLED_KEYS[table]
        SCHEMA[table] = {**getattr(importlib.import_module(f"..control.{module}", __package__), name),
                         **_SAMPLED_EXTRA.get(table, {})}
    return SCHEMA.get(table)
#: the registered laws that are controller kinds of their own (``kind = "l1"``), by kind
_KIND_LAWS = {law.kind: law for law in LAWS if law.kind}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A parsed scenario: everything :func:`~adaptive_ies.simulation.simulate.simulate` needs.

    Attributes
    ----------
    name, description : str
        Labels.
    nominal : LinearModel
        The designer's model.
    plant : Plant
        The true plant.
    controller : Controller
        The resolved controller (``lqr`` or ``mrac``).
    baseline : Controller or None
        LQR alone, for comparison, when ``compare_lqr`` is set and an LQR tracker exists.
    reference : ReferenceTrajectory
        Time grid with ``x_ref`` and ``u_ref`` (or the command).
    has_state_reference : bool
        False for a directly given reference model (metrics then use the model's state).
    solver : SolverOptions
        Integration settings.
    x0 : ndarray or None
        Initial state.
    xm0 : ndarray or None
        Initial reference-model state (``x0`` when None).
    source : str
        Where the reference came from (data file, "synthetic", or "expressions").
    synthetic : bool
        True when the reference comes from the embedded synthetic experiment.
    actuators : Actuators or None
        Limits, rate limits and lags of the inputs from the ``[actuators]`` table; None when the
        scenario has no such table (ideal actuators).
    """

    name: str
    description: str
    nominal: LinearModel
    plant: Plant
    controller: Controller
    baseline: Controller | None
    reference: ReferenceTrajectory
    has_state_reference: bool
    solver: SolverOptions
    x0: np.ndarray | None
    source: str
    synthetic: bool
    actuators: Actuators | None = None
    xm0: np.ndarray | None = None
    sampled: SampledController | None = None


@dataclass(frozen=True, eq=False)
class SampledController:
    """The sampled-data controller of a scenario with a ``[one_step]``, ``[mpc_adaptive]`` or
    ``[governor]`` table (:func:`_sampled`): what ``simulate`` runs at the reference's samples with
    the whole actuator model, in place of :attr:`Scenario.controller`.

    Attributes
    ----------
    kind : str
        ``"one_step"``, ``"mpc_adaptive"`` or ``"governed"``.
    name : str
        The controller's name in the outputs.
    make : callable
        Returns a fresh step controller (they keep state: one per run).
    sample_time : float
        Its period [s]; the reference's sample spacing.
    """

    kind: str
    name: str
    make: Any
    sample_time: float


def _err(path: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{path}: {msg}")


#: Keys whose numbers may be infinite: the actuators' limits (``inf``: no limit).
INFINITE_ALLOWED = {"actuators.lower", "actuators.upper", "actuators.rate"}
#: Longest text per string key [characters]; other strings (paths, kinds, expressions) take MAX_STRING.
TEXT_LENGTHS = {"scenario.name": 200, "scenario.description": 2000}
MAX_STRING = 4096


def _flat(v: Any) -> list[Any]:
    if isinstance(v, dict):
        return [y for x in v.values() for y in _flat(x)]
    if isinstance(v, list):
        return [y for x in v for y in _flat(x)]
    return [v]


def _check_values(path: str, v: Any) -> None:
    """Values the types allow but no key means: non-finite numbers, empty lists, overlong text."""
    if isinstance(v, list) and (not v or any(isinstance(x, list) and not x for x in v)):
        raise _err(path, "an empty list; give at least one entry, or drop the key for its default")
    for x in _flat(v):
        if isinstance(x, float) and not math.isfinite(x) and path not in INFINITE_ALLOWED:
            raise _err(path, f"{x} is not a finite number; only the actuators' lower, upper and rate take inf")
        if isinstance(x, str) and len(x) > TEXT_LENGTHS.get(path, MAX_STRING):
            raise _err(path, f"text of {len(x)} characters; at most {TEXT_LENGTHS.get(path, MAX_STRING)}")


def _check_types(doc: dict[str, Any]) -> None:
    for table, value in doc.items():
        if _schema(table) is None:
            tables = dict.fromkeys((*SCHEMA, *SAMPLED_TABLES))
            raise _err(table, f"unknown table; allowed tables: {', '.join(tables)}")
        if not isinstance(value, dict):
            raise _err(table, f"expected a table, got {type(value).__name__}")
        for key, v in value.items():
            path = f"{table}.{key}"
            if key not in SCHEMA[table]:
                raise _err(path, f"unknown key; allowed keys in [{table}]: {', '.join(SCHEMA[table])}")
            kind = SCHEMA[table][key]
            _check_values(path, v)
            if kind == "str" and not isinstance(v, str):
                raise _err(path, f"expected a string, got {type(v).__name__}")
            if kind == "bool" and not isinstance(v, bool):
                raise _err(path, f"expected true or false, got {type(v).__name__}")
            if kind == "int" and (isinstance(v, bool) or not isinstance(v, int)):
                raise _err(path, f"expected an integer, got {type(v).__name__}")
            if kind == "number" and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise _err(path, f"expected a number, got {type(v).__name__}")
            if kind == "table" and not isinstance(v, dict):
                raise _err(path, f"expected a table ([{path}]), got {type(v).__name__}")
            if kind == "list[str]" and not (isinstance(v, list) and all(isinstance(s, str) for s in v)):
                raise _err(path, "expected a list of strings")
            if kind in ("matrix", "vector", "number|vector") and not _numeric_nested(v):
                raise _err(path, "expected numbers (a number, a list, or a list of lists)")
            if kind == "str|vector" and not (isinstance(v, str) or isinstance(v, list) and _numeric_nested(v)):
                raise _err(path, "expected a string or a list of numbers")
            if kind == "number|table" and not (_numeric_nested(v) and not isinstance(v, list) or isinstance(v, dict) and all(
                    _numeric_nested(x) and not isinstance(x, list) for x in v.values())):
                raise _err(path, "expected a number, or a table of block = number (blocks r, phi, x, bias, w)")


def _numeric_nested(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, list) and all(_numeric_nested(x) for x in v)


def _matrix(path: str, v: Any, shape: tuple[int | None, int | None]) -> np.ndarray:
    try:
        return as_matrix(path, v, shape)
    except AdaptiveIESError as exc:
        raise ScenarioError(str(exc)) from None


def _basis(path: str, v: Any, n: int) -> Basis:
    if v is None:
        return named_basis("sin", n)
    try:
        if isinstance(v, str):
            return named_basis(v, n)
        if isinstance(v, list) and all(isinstance(s, str) for s in v):
            return expression_basis(v, n)
    except AdaptiveIESError as exc:
        raise _err(path, str(exc)) from None
    raise _err(path, "expected a basis name (sin, cos, identity, constant, polynomial, none) or a list of expressions")


def _time_functions(path: str, exprs: list[str], size: int):
    """Expressions in ``t`` only (no state), evaluated as a vector function of time."""
    if len(exprs) != size:
        raise _err(path, f"expected {size} expressions, got {len(exprs)}")
    try:
        feats = [parse_expression(e, 0) for e in exprs]  # zero states: any x name is refused
    except AdaptiveIESError as exc:
        raise _err(path, f"{exc} (time signals may use t only)") from None
    empty = np.zeros(0)
    return lambda t: np.array([float(f(empty, t)) for f in feats])


#: Largest plant a scenario takes: the compiled loop is specialised per size, and its compile
#: grows with it (a few hundred states would take minutes before the first sample).
MAX_STATES, MAX_INPUTS = 100, 50


def _refuse(table: dict[str, Any], path: str, keys: tuple[str, ...] | set[str], because: str) -> None:
    """Refuse the ``keys`` of ``table`` that are present: they do not apply, ``because``."""
    given = sorted(k for k in keys if k in table)
    if given:
        raise _err(f"{path}.{given[0]}", f"does not apply: {because}; remove "
                   + ("it" if len(given) == 1 else f"{', '.join(given)}"))


def _nominal(doc: dict[str, Any], base: Path) -> LinearModel:
    nom = doc.get("nominal", {})
    names = {k: nom[k] for k in ("state_names", "input_names", "state_units", "input_units") if k in nom}
    given = [k for k in ("A", "B", "D") if k in nom]
    if isinstance(nom.get("A"), list) and len(nom["A"]) > MAX_STATES:
        raise _err("nominal.A", f"{len(nom['A'])} states; a scenario takes at most {MAX_STATES}")
    if isinstance(nom.get("B"), list) and nom["B"] and isinstance(nom["B"][0], list) and len(nom["B"][0]) > MAX_INPUTS:
        raise _err("nominal.B", f"{len(nom['B'][0])} inputs; a scenario takes at most {MAX_INPUTS}")
    if "file" in nom:
        _refuse(nom, "nominal", ("model", "A", "B", "D", "E", "exogenous"), "nominal.file gives the whole model")
    elif "model" in nom:
        _refuse(nom, "nominal", ("A", "B", "D", "E", "exogenous"),
                "nominal.model names a built-in model (the GHX has no exogenous inputs); give A, B, D and E "
                "without model = ... for a model of your own")
    if "exogenous" in nom and "E" not in nom:
        raise _err("nominal.exogenous", "names the columns of nominal.E; give E too, or remove it")
    if "file" in nom:
        try:
            model = LinearModel.from_json(base / nom["file"])
        except AdaptiveIESError as exc:
            raise _err("nominal.file", str(exc)) from None
        return model.with_matrices(**names) if names else model
    if given:
        if "A" not in nom or "B" not in nom:
            raise _err("nominal", "give both A and B (and optionally D), or model = \"ghx\", or file = ...")
        A = _matrix("nominal.A", nom["A"], (None, None))
        n = A.shape[0]
        A = _matrix("nominal.A", nom["A"], (n, n))
        B = _matrix("nominal.B", nom["B"], (n, None))
        D = _vector("nominal.D", nom.get("D"), n)
        extra = {}
        if "E" in nom:
            extra["E"] = _matrix("nominal.E", nom["E"], (n, None))
            names_w = nom.get("exogenous", doc.get("reference", {}).get("exogenous"))
            if names_w is not None:
                if len(names_w) != extra["E"].shape[1]:
                    raise _err("nominal.E", f"{extra['E'].shape[1]} columns for {len(names_w)} exogenous inputs "
                               f"({', '.join(names_w)}); give one column per input")
                extra["exogenous"] = names_w
        try:
            return LinearModel(A, B, D, name="nominal", **names, **extra)
        except AdaptiveIESError as exc:
            raise _err("nominal", str(exc)) from None
    model = nom.get("model", "ghx")
    if model != "ghx":
        raise _err("nominal.model", f"unknown built-in model {model!r}; the built-in model is 'ghx'")
    return ghx_model()


def _vector(path: str, v: Any, n: int) -> np.ndarray | None:
    if v is None:
        return None
    try:
        return as_vector(path, v, n)
    except AdaptiveIESError as exc:
        raise ScenarioError(str(exc)) from None


def _plant(doc: dict[str, Any], nominal: LinearModel) -> Plant:
    pl = doc.get("plant", {})
    n, m = nominal.n_states, nominal.n_inputs
    if any(k in pl for k in ("A", "B", "D")) and "multiplier" in pl:
        raise _err("plant", "give either matrices A/B/D or a multiplier with entries, not both")
    if "entries" in pl and "multiplier" not in pl:
        raise _err("plant.entries", "lists the entries plant.multiplier perturbs; give the multiplier too, or remove it")
    if any(k in pl for k in ("A", "B", "D")):
        A = _matrix("plant.A", pl.get("A", nominal.A.tolist()), (n, n))
        B = _matrix("plant.B", pl.get("B", nominal.B.tolist()), (n, m))
        D = _vector("plant.D", pl.get("D", nominal.D.tolist()), n)
        model = nominal.with_matrices(A=A, B=B, D=D, name="plant")
    elif "multiplier" in pl:
        try:
            entries = [parse_entry(e) for e in pl["entries"]] if "entries" in pl else None
            model = perturb(nominal, pl["multiplier"], entries) if entries is not None else perturb(nominal, pl["multiplier"])
        except AdaptiveIESError as exc:
            raise _err("plant.multiplier", str(exc)) from None
    else:
        model = nominal
    if "E" in pl:
        k = nominal.n_exogenous
        if not k:
            raise _err("plant.E", "the nominal model has no exogenous inputs; give nominal.E (and reference.exogenous) too")
        model = model.with_matrices(E=_matrix("plant.E", pl["E"], (n, k)), name="plant")
    basis = _basis("plant.basis", pl.get("basis"), n)
    theta = _matrix("plant.theta_nl", pl["theta_nl"], (m, basis.size)) if "theta_nl" in pl else None
    dist = _time_functions("plant.disturbance", pl["disturbance"], m) if "disturbance" in pl else None
    return Plant(model, nominal, theta_nl=theta, basis=basis, disturbance=dist, name="plant")


def _reference(doc: dict[str, Any], base: Path, n: int, m: int) -> tuple[str, ReferenceTrajectory, str, bool]:
    ref = doc.get("reference", {})
    kind = ref.get("kind", "lqr")
    if kind not in ("lqr", "model"):
        raise _err("reference.kind", f"expected 'lqr' (nominal model under LQR) or 'model' (given A_m, B_m), got {kind!r}")
    if "data" in ref:
        _refuse(ref, "reference", ("x_ref", "u_ref", "t_end", "dt", "command"),
                "reference.data gives the time grid and the references")
    else:
        _refuse(ref, "reference", ("savgol_window", "savgol_order", "n_samples", "exogenous"),
                "these keys shape a reference.data file, and there is none")
    if kind == "lqr":
        _refuse(ref, "reference", ("A_m", "B_m", "command"), "they give the model of reference.kind = 'model'")
    else:
        _refuse(ref, "reference", ("x_ref", "u_ref"), "a given reference model follows reference.command")
    if "data" in ref:
        if kind == "model":
            raise _err("reference.data", "data references go with kind = 'lqr'")
        exo = tuple(ref.get("exogenous", ()))
        if ref["data"] == "synthetic":
            exp = synthetic_experiment()
            missing = [c for c in exo if c not in exp.exogenous_names]
            if missing:
                raise _err("reference.exogenous", f"the synthetic experiment has no column {', '.join(missing)}; "
                                                  f"it has {', '.join(exp.exogenous_names)}")
            keep = [exp.exogenous_names.index(c) for c in exo]
            exp = replace(exp, w=exp.w[:, keep], exogenous_names=exo)
        else:
            try:
                exp = load_teds_csv(base / ref["data"], exogenous=exo)
            except AdaptiveIESError as exc:
                raise _err("reference.data", str(exc)) from None
        try:
            traj = exp.reference(ref.get("savgol_window", 501), ref.get("savgol_order", 2))
            if "n_samples" in ref:
                traj = traj.truncate(min(ref["n_samples"], traj.n_samples))
        except AdaptiveIESError as exc:
            raise _err("reference", str(exc)) from None
        if exp.x.shape[1] != n or exp.u.shape[1] != m:
            raise _err("reference.data", f"the data has {exp.x.shape[1]} states and {exp.u.shape[1]} inputs; the model has {n} and {m}")
        dt = np.diff(traj.t)
        if dt.size and dt.max() - dt.min() > 1e-6 * dt.mean():
            k = int(np.argmax(np.abs(dt - np.median(dt))))
            raise _err("reference.data", f"the time column is not evenly spaced: {dt[k]:g} s between rows {k + 2} "
                       f"and {k + 3} where the median step is {np.median(dt):g} s; the loop's metrics need one "
                       "sample period (resample the file)")
        return kind, traj, exp.label(), exp.synthetic
    t_end = ref.get("t_end", 100.0)
    dt = ref.get("dt", 0.1)
    if not (np.isfinite(t_end) and np.isfinite(dt) and t_end > 0 and dt > 0 and t_end / dt <= 5e6):
        raise _err("reference", f"need t_end > 0 and dt > 0 with at most 5e6 samples, got t_end={t_end}, dt={dt}")
    t = np.arange(0.0, t_end + 0.5 * dt, dt)
    if kind == "model":
        if "command" not in ref:
            raise _err("reference.command", "a given reference model needs a command r(t) (a list of expressions in t)")
        cmd = as_signal("command", _time_functions("reference.command", ref["command"], m), t, m).sample(t)
        return kind, ReferenceTrajectory(t, np.zeros((t.size, n)), cmd), "expressions", False
    xr = _time_functions("reference.x_ref", ref["x_ref"], n) if "x_ref" in ref else (lambda tt: np.zeros(n))
    ur = _time_functions("reference.u_ref", ref["u_ref"], m) if "u_ref" in ref else (lambda tt: np.zeros(m))
    traj = ReferenceTrajectory(t, as_signal("x_ref", xr, t, n).sample(t), as_signal("u_ref", ur, t, m).sample(t))
    return kind, traj, "expressions", False


def _actuators(doc: dict[str, Any], nominal: LinearModel) -> Actuators | None:
    """The ``[actuators]`` table: vectors (or one number for every input) ``lower``, ``upper``,
    ``rate`` and ``tau``; ``preset = "ghx"`` fills the keys not given from :func:`ghx_actuators`,
    otherwise a key not given means no limit (``-inf``, ``inf``, ``inf``, no lag)."""
    if "actuators" not in doc:
        return None
    act = doc["actuators"]
    m = nominal.n_inputs
    preset = act.get("preset")
    if preset is not None and preset not in ("ghx", "none"):
        raise _err("actuators.preset", f"expected 'ghx' (the GHX defaults) or 'none', got {preset!r}")
    if preset == "ghx":
        if m != 2:
            raise _err("actuators.preset", f"the 'ghx' preset is for the GHX's 2 inputs; this model has {m}")
        base = ghx_actuators()
    else:
        base = Actuators.unlimited(m)
    values = {}
    for key in ("lower", "upper", "rate", "tau"):
        v = act.get(key)
        if v is None:
            values[key] = getattr(base, key)
            continue
        try:
            arr = np.array(v, dtype=float)
        except ValueError:
            raise _err(f"actuators.{key}", f"expected {m} numbers (one per input) or a single number") from None
        if arr.ndim == 0:
            arr = np.full(m, float(arr))
        if arr.ndim != 1 or arr.size != m:
            raise _err(f"actuators.{key}", f"expected {m} numbers (one per input) or a single number, got shape {arr.shape}")
        values[key] = arr
    try:
        return Actuators(values["lower"], values["upper"], values["rate"], values["tau"], names=nominal.input_names)
    except AdaptiveIESError as exc:
        raise ScenarioError(str(exc)) from None


def _variant(ref: dict[str, Any], traj: ReferenceTrajectory, nominal: LinearModel,
             actuators: Actuators | None) -> ReferenceTrajectory:
    """``reference.variant``: ``"paper"`` (the data as filtered) or ``"feasible"`` (see studies/references.py)."""
    variant = ref.get("variant", "paper")
    if variant not in ("paper", "feasible"):
        raise _err("reference.variant", f"expected 'paper' or 'feasible', got {variant!r}")
    if variant == "paper":
        return traj
    if "data" not in ref:
        raise _err("reference.variant", "the 'feasible' reference is built from measured inputs: give reference.data")
    if actuators is None or not (np.all(np.isfinite(actuators.lower)) and np.all(np.isfinite(actuators.upper))):
        raise _err("reference.variant", "the 'feasible' reference needs an [actuators] table with finite lower and "
                   "upper limits (or preset = \"ghx\")")
    try:
        return feasible_reference(traj, nominal, actuators)
    except AdaptiveIESError as exc:
        raise _err("reference.variant", str(exc)) from None


def _initial(path: str, v: Any) -> Any:
    if v is None:
        return "paper"
    if isinstance(v, str):
        if v not in ("paper", "nominal"):
            raise _err(path, f"expected 'paper', 'nominal' or a table of blocks, got {v!r}")
        return v
    if isinstance(v, dict):
        bad = [k for k in v if k not in ("r", "phi", "x", "bias")]
        if bad:
            raise _err(f"{path}.{bad[0]}", "unknown block; use r, phi, x or bias")
        for k, val in v.items():
            if not _numeric_nested(val):
                raise _err(f"{path}.{k}", "expected numbers")
        return v
    raise _err(path, "expected 'paper', 'nominal' or a table of blocks")


def parse_scenario(doc: dict[str, Any], base_dir: str | PathLike[str] = ".") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML mapping (paths relative to ``base_dir``)."""
    base = Path(base_dir)
    _check_types(doc)
    nominal = _nominal(doc, base)
    n, m = nominal.n_states, nominal.n_inputs
    plant = _plant(doc, nominal)
    kind, traj, source, synthetic = _reference(doc, base, n, m)
    ref = doc.get("reference", {})
    actuators = _actuators(doc, nominal)
    traj = _variant(ref, traj, nominal, actuators)
    ctl = doc.get("controller", {})
    ckind = ctl.get("kind", "mrac")
    kinds = ("lqr", "mrac", *_KIND_LAWS)
    if ckind not in kinds:
        raise _err("controller.kind", f"expected {', '.join(map(repr, kinds[:-1]))} or {kinds[-1]!r}, got {ckind!r}")
    if ckind == "lqr":
        _refuse(ctl, "controller", set(ctl) - {"kind", "Q", "R", "basis"},
                "controller.kind = 'lqr' is the LQR alone (it takes Q and R)")
    if kind == "model":
        _refuse(ctl, "controller", ("Q", "R"), "Q and R design the LQR of reference.kind = 'lqr'; a given "
                "reference model has none")
    basis = _basis("controller.basis", ctl.get("basis"), n)
    try:
        if kind == "lqr":
            tracker = LQRTracker(nominal, ctl.get("Q", 10.0), ctl.get("R", 1000.0))
            reference_model = None
        else:
            if ckind == "lqr":
                raise _err("controller.kind", "an LQR controller needs reference.kind = 'lqr'")
            tracker = None
            if "A_m" not in ref or "B_m" not in ref:
                raise _err("reference", "kind = 'model' needs A_m and B_m")
            reference_model = ReferenceModel.given(_matrix("reference.A_m", ref["A_m"], (n, n)),
                                                   _matrix("reference.B_m", ref["B_m"], (n, m)))
        baseline = lqr_controller(tracker, basis) if tracker is not None else None
        if ckind == "lqr":
            controller = baseline
        elif ckind in _KIND_LAWS:
            controller = _kind_controller(_KIND_LAWS[ckind], ctl, plant, tracker, reference_model, basis)
        else:
            for law in _KIND_LAWS.values():
                own = sorted(set(ctl) & (set(law.scenario_keys) - _MRAC_KEYS))
                if own:
                    raise _err(f"controller.{own[0]}", f"is a key of kind = '{law.kind}'; set controller.kind = "
                               f"'{law.kind}' or remove it")
            settings = MRACSettings(
                gamma=ctl.get("gamma", 1e-4), q_lyap=ctl.get("q_lyap", 1e-6), sigma=ctl.get("sigma", 0.0),
                explicit_d=ctl.get("explicit_d", False), use_basis=ctl.get("use_basis", True), basis=basis,
                initial=_initial("controller.initial", ctl.get("initial")),
                leak_to=ctl.get("leak_to", "zero"), e_modification=ctl.get("e_modification", 0.0),
                dead_zone=ctl.get("dead_zone", 0.0), projection=ctl.get("projection"),
                projection_eps=ctl.get("projection_eps", 0.1), crm=ctl.get("crm"),
                augmented_error=ctl.get("augmented_error", False), gamma_d=ctl.get("gamma_d", 1.0),
                fixed_blocks=tuple(ctl.get("fixed_blocks", ())),
                **{law.option: _option(law, ctl.get(law.option)) for law in LAWS if law.option},
            )
            controller = mrac_controller(plant, settings, tracker=tracker, reference=reference_model)
        controller = _added_laws(ctl, controller, nominal, actuators)
    except ScenarioError:
        raise
    except AdaptiveIESError as exc:
        raise _err("controller", str(exc)) from None
    sim = doc.get("simulation", {})
    method = sim.get("method", "dopri5")
    if method not in METHODS:
        raise _err("simulation.method", f"expected one of {', '.join(METHODS)}, got {method!r}")
    try:
        solver = SolverOptions(method=method, rtol=sim.get("rtol", 1e-8), atol=sim.get("atol", 1e-10))
    except AdaptiveIESError as exc:
        raise _err("simulation", str(exc)) from None
    x0 = _vector("simulation.x0", sim.get("x0"), n)
    xm0 = _vector("simulation.xm0", sim.get("xm0"), n)
    meta = doc.get("scenario", {})
    return Scenario(
        name=meta.get("name", "scenario"),
        description=meta.get("description", ""),
        nominal=nominal,
        plant=plant,
        controller=controller,
        baseline=baseline if (ckind != "lqr" and ctl.get("compare_lqr", True)) else None,
        reference=traj,
        has_state_reference=(kind == "lqr"),
        solver=solver,
        x0=x0,
        xm0=xm0,
        source=source,
        synthetic=synthetic,
        actuators=actuators,
        sampled=_sampled(doc, nominal, traj, actuators, tracker, controller, ckind, kind),
    )


def _added_laws(ctl: dict[str, Any], controller: Any, nominal: LinearModel, actuators: Actuators | None) -> Any:
    """``controller`` with the registered laws its ``[controller]`` keys turn on (each law's
    ``from_scenario``, which runs its design checks; :mod:`adaptive_ies.laws`)."""
    designs = {}
    for law in LAWS:
        keys = {k: ctl[k] for k in law.scenario_keys if k in ctl}
        if keys and law.from_scenario is not None and controller is not None:
            design = law.from_scenario(keys, controller, nominal, actuators)
            if design is not None:
                designs[law.name] = design
    return replace(controller, laws={**controller.laws, **designs}) if designs else controller


def _option(law: Any, table: Any) -> Any:
    """A law's table of the MRAC design (``[controller.concurrent]``), its keys declared by the law
    (:attr:`Law.option_keys <adaptive_ies.laws.base.Law.option_keys>`): its settings, or None."""
    if table is None:
        return None
    name, keys = f"controller.{law.option}", law.option_keys
    for key, v in table.items():
        if key not in keys:
            raise _err(f"{name}.{key}", f"unknown key; allowed keys: {', '.join(keys)}")
        want_int = keys[key] == "int"
        if isinstance(v, bool) or not isinstance(v, int if want_int else (int, float)):
            raise _err(f"{name}.{key}", f"expected {'an integer' if want_int else 'a number'}, got {v!r}")
    try:
        return law.from_option(dict(table))
    except AdaptiveIESError as exc:
        raise _err(name, str(exc)) from None


def _kind_controller(law: Any, ctl: dict[str, Any], plant: Any, tracker: Any, reference: Any, basis: Any) -> Any:
    """The controller of a law's own kind (``kind = "l1"``) from its keys of ``[controller]``
    (:attr:`Law.scenario_keys <adaptive_ies.laws.base.Law.scenario_keys>`; ``basis`` is read here)."""
    mrac_only = sorted(set(ctl) & (_MRAC_KEYS - set(law.scenario_keys) - {"basis", "compare_lqr", "Q", "R"}))
    if mrac_only:
        keys = ", ".join(law.scenario_keys)
        raise _err(f"controller.{mrac_only[0]}", f"is a key of kind = 'mrac'; kind = '{law.kind}' ({law.title}) "
                   f"takes {keys}")
    return law.from_kind({k: v for k, v in ctl.items() if k in law.scenario_keys}, plant, tracker, reference, basis)


def _one_step_move_scale(value: Any, traj: ReferenceTrajectory, actuators: Actuators) -> np.ndarray | None:
    """``[one_step] move_scale``: ``"range"`` (the default: None), ``"reference"`` (each input's travel
    along the reference's input, as the deploy study's ``osa_*`` rows) or one positive number per input."""
    if isinstance(value, str):
        if value == "range":
            return None
        if value == "reference":
            from ..control.one_step import reference_move_scale

            return reference_move_scale(traj.u_ref, actuators)
        raise _err("one_step.move_scale", f"give 'range', 'reference' or one positive number per input, got {value!r}")
    return as_vector("one_step.move_scale", value, actuators.n_inputs)


def _sample_time(table: str, traj: ReferenceTrajectory, want: float | None) -> float:
    """The reference's uniform sample spacing [s], which a sampled-data table's period must equal."""
    dt = np.diff(traj.t)
    if dt.size == 0 or not np.allclose(dt, dt[0], rtol=1e-9, atol=0.0):
        raise _err(table, "a sampled-data controller needs a reference on a uniform time grid")
    ts = float(dt[0])
    if want is not None and not math.isclose(float(want), ts, rel_tol=1e-9):
        raise _err(f"{table}.sample_time", f"must equal the reference's sample spacing ({ts:g} s), got {want:g}")
    return ts


def _sampled(doc: dict[str, Any], nominal: LinearModel, traj: ReferenceTrajectory, actuators: Actuators | None,
             tracker: LQRTracker | None, controller: Any, ckind: str, kind: str) -> SampledController | None:
    """The scenario's sampled-data controller from ``[one_step]``, ``[mpc_adaptive]`` or ``[governor]``.

    * ``[one_step]``: the constrained one-step-ahead controller
      (:class:`~adaptive_ies.control.one_step.OneStepController`) on the nominal model, its cost's
      spans the reference's range per state (1 where a state's reference is constant), in place of
      the ``[controller]`` (which must be ``kind = "lqr"``: the baseline it is compared with).
    * ``[mpc_adaptive]``: the MPC whose prediction model is learned online
      (:class:`~adaptive_ies.control.mpc_adaptive.AdaptiveMPC`), horizon 10, the discrete Riccati
      terminal weight, state weights ``1 / span^2`` and input weights ``1e-3 / range^2`` (the units
      of ``wmae``, as the deploy study's MPCs), offset-free, the actuators' limits; the ``basis``
      block is ``sin`` of every state. Also in place of a ``kind = "lqr"`` controller.
    * ``[governor]``: the scalar reference governor
      (:class:`~adaptive_ies.control.governor.ReferenceGovernor`) on the nominal model under the
      LQR's gain, worn by the ``[controller]`` (LQR, MRAC or L1).

    Each needs an ``[actuators]`` table (the limits the controller keeps), ``reference.kind = "lqr"``
    (a state reference) and a reference on a uniform grid whose spacing is the controller's period.
    """
    given = [t for t in SAMPLED_TABLES if t in doc]
    if not given:
        return None
    from ..control.governor import ReferenceGovernor, governor_settings
    from ..control.mpc import MPCSettings
    from ..control.mpc_adaptive import AdaptiveMPC, rls_settings
    from ..control.one_step import OneStepController, one_step_settings

    first = given[0]
    if len(set(given) & {"one_step", "mpc_adaptive"}) > 1:
        raise _err("mpc_adaptive", "[one_step] and [mpc_adaptive] are two controllers; give one")
    if "governor" in given and len(given) > 1:
        raise _err("governor", f"the governor is worn by the [controller]; [{given[0] if given[0] != 'governor' else given[1]}] "
                   "is a controller with the limits in its own choice; give one of them")
    if actuators is None:
        raise _err(first, "needs an [actuators] table (the limits the controller keeps)")
    if kind != "lqr" or tracker is None:
        raise _err(first, "needs reference.kind = 'lqr' (a state reference and the LQR's design)")
    n = nominal.n_states
    span = np.ptp(traj.x_ref, axis=0)
    span = np.where(span > 0, span, 1.0)
    u0 = actuators.clip(traj.u_ref[0])
    try:
        if first == "governor":
            gs = governor_settings(doc["governor"])
            ts = _sample_time("governor", traj, gs.sample_time)
            ReferenceGovernor(nominal, tracker.K, actuators, gs)  # its design checks, here

            def make_governed() -> Any:
                from ..online.governed import Governed

                return Governed(controller, ReferenceGovernor(nominal, tracker.K, actuators, gs))
            return SampledController("governed", f"{controller.name}_governed", make_governed, ts)
        if ckind != "lqr":
            raise _err("controller.kind", f"[{first}] replaces the [controller]; set controller.kind = 'lqr' (the "
                       f"baseline it is compared with), got {ckind!r}")
        if first == "one_step":
            table = dict(doc["one_step"])  # a table: _check_types refused anything else
            scale = table.pop("move_scale", "range")
            os_ = one_step_settings(table)
            ts = _sample_time("one_step", traj, os_.sample_time)
            move_scale = _one_step_move_scale(scale, traj, actuators)
            OneStepController(nominal, actuators, os_, span=span, u0=u0, move_scale=move_scale)  # its checks, here

            def make_one_step() -> Any:
                c = OneStepController(nominal, actuators, os_, span=span, u0=u0, move_scale=move_scale)
                c.name = "osa_adaptive" if os_.adapt else "osa_nominal"
                return c
            return SampledController("one_step", "osa_adaptive" if os_.adapt else "osa_nominal", make_one_step, ts)
        rls = rls_settings(doc["mpc_adaptive"])
        ts = _sample_time("mpc_adaptive", traj, None)
        width = np.asarray(actuators.upper, float) - np.asarray(actuators.lower, float)
        if not np.all(np.isfinite(width)):
            raise _err("actuators", "[mpc_adaptive] needs finite lower and upper limits (its input weights are per range)")
        mpc = MPCSettings(sample_time=ts, horizon=10, Q=1.0 / span ** 2, R=1e-3 / width ** 2, lower=actuators.lower,
                          upper=actuators.upper, rate=actuators.rate)
        basis = named_basis("sin", n) if "basis" in rls.regressors else None

        def make_mpc() -> Any:
            c = AdaptiveMPC(nominal, mpc, rls, basis=basis, x_scale=span, u_scale=width, u0=u0)
            c.name = "mpc_adaptive"
            return c
        make_mpc()  # its design checks, here
        return SampledController("mpc_adaptive", "mpc_adaptive", make_mpc, ts)
    except ScenarioError:
        raise
    except AdaptiveIESError as exc:
        msg = str(exc)
        raise ScenarioError(msg if msg.startswith(f"{first}.") else f"{first}: {msg}") from None


def load_scenario(path: str | PathLike[str]) -> Scenario:
    """Read and parse a scenario TOML file.

    Raises
    ------
    ScenarioError
        For a missing file, invalid TOML, unknown keys, wrong types or sizes (the message
        starts with the key path, e.g. ``plant.B: expected 2x2, got 2x3``).
    """
    path = Path(path)
    return parse_scenario(read_toml(path, "scenario file"), path.parent)


def read_toml(path: str | PathLike[str], what: str) -> dict[str, Any]:
    """Parse a TOML file, turning a missing file or bad TOML into one :class:`ScenarioError` line.

    ``what`` names the file in the message ("scenario file", "run file", ...).
    """
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{what} not found: {p}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read {what} {p}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: invalid TOML ({exc})") from None
