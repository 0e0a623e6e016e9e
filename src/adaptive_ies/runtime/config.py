"""The plant file and the run file: TOML read into checked settings.

Both files are documented in ``docs/runtime.md``; ``examples/live/`` holds a working pair. Every
error is a :class:`~adaptive_ies.exceptions.ScenarioError` whose message starts with the key path.
Passwords are never read from these files: they name an environment variable or a file.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ScenarioError
from ..models.data import ReferenceTrajectory
from ..studies.scenario import Scenario, parse_scenario, read_toml
from .link import (DEFAULT_ENDPOINT, SECURE_POLICY, Nodes, Security, _check_keys, _endpoint, _err, _security, endpoint_of,  # noqa: F401
                   is_loopback)

__all__ = ["PlantConfig", "RunConfig", "Security", "load_plant_config", "load_run_config",
           "is_loopback", "reference_to_csv", "read_reference_csv", "DEFAULT_NAMESPACE", "SECURE_POLICY"]

#: The namespace URI of the plant server's nodes.
DEFAULT_NAMESPACE = "urn:adaptive-ies:plant"


_NUM = (int, float)


def _positive(where: str, value: Any) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise _err(where, f"must be a finite number > 0, got {value!r}")
    return v


def _vector(where: str, value: Any, size: int, *, allow_inf: bool = False) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise _err(where, f"expected {size} numbers") from None
    if arr.size == 1 and size != 1:
        arr = np.full(size, arr[0])
    if arr.size != size or np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise _err(where, f"expected {size} {'numbers' if allow_inf else 'finite numbers'}, got {value!r}")
    return arr




@dataclass(frozen=True)
class Injection:
    """A measurement fault the plant server injects: ``value`` on ``state`` from plant time ``t`` for ``periods``."""

    t: float
    state: int
    value: float | str  # a number, "nan", "inf", "-inf", or "bad" (bad status code)
    periods: int = 1


@dataclass(frozen=True)
class PlantConfig:
    """The plant file: a scenario (the plant, its actuators, the exogenous inputs over time) and ``[server]``."""

    scenario: Scenario
    endpoint: str
    period: float
    speed: float
    noise: np.ndarray
    seed: int
    object_name: str
    security: Security
    injections: tuple[Injection, ...] = ()
    state_file: Path | None = None


_SERVER_KEYS: dict[str, Any] = {"endpoint": str, "period": _NUM, "speed": _NUM, "noise": (list, int, float),
                                "seed": int, "object": str, "security": dict, "inject": list, "state_file": str}


def load_plant_config(path: str | os.PathLike[str], *, endpoint: str | None = None, speed: float | None = None,
                      insecure: bool = False) -> PlantConfig:
    """Read ``PLANT.toml``: the scenario's tables and a ``[server]`` table (see ``docs/runtime.md``)."""
    path = Path(path)
    doc = read_toml(path, "plant file")
    server = doc.pop("server", {})
    if not isinstance(server, dict):
        raise _err("server", "expected a table")
    _check_keys(server, _SERVER_KEYS, "server")
    sc = parse_scenario(doc, path.parent)
    url = _endpoint("server.endpoint", endpoint or server.get("endpoint", DEFAULT_ENDPOINT))
    n = sc.plant.n_states
    period = _positive("server.period", server.get("period", 1.0))
    spd = _positive("--speed" if speed is not None else "server.speed", speed if speed is not None else server.get("speed", 1.0))
    noise = _vector("server.noise", server.get("noise", 0.0), n)
    if np.any(noise < 0):
        raise _err("server.noise", "standard deviations must be >= 0")
    inj = []
    for i, item in enumerate(server.get("inject", [])):
        where = f"server.inject[{i}]"
        if not isinstance(item, dict):
            raise _err(where, "expected a table {t, state, value, periods}")
        _check_keys(item, {"t": _NUM, "state": int, "value": (str, int, float), "periods": int}, where)
        if "t" not in item or "state" not in item or "value" not in item:
            raise _err(where, "give t, state and value")
        if not 0 <= item["state"] < n:
            raise _err(f"{where}.state", f"expected a state index in 0..{n - 1}")
        val = item["value"]
        if isinstance(val, str) and val not in ("nan", "inf", "-inf", "bad"):
            raise _err(f"{where}.value", f"expected a number, 'nan', 'inf', '-inf' or 'bad', got {val!r}")
        inj.append(Injection(float(item["t"]), int(item["state"]), val if isinstance(val, str) else float(val),
                             int(item.get("periods", 1))))
    sec = _security(server.get("security", {}), path.parent, "server.security", url, insecure)
    return PlantConfig(scenario=sc, endpoint=url, period=period, speed=spd, noise=noise, seed=int(server.get("seed", 0)),
                       object_name=server.get("object", "Plant"), security=sec, injections=tuple(inj),
                       state_file=path.parent / server["state_file"] if "state_file" in server else None)




@dataclass(frozen=True)
class RunConfig:
    """The run file (see ``docs/runtime.md``)."""

    scenario: Scenario
    endpoint: str
    period: float
    speed: float
    lockstep: bool
    nodes: Nodes
    security: Security
    reference: ReferenceTrajectory | None
    set_points: tuple[np.ndarray, np.ndarray] | None
    state_lower: np.ndarray
    state_upper: np.ndarray
    input_lower: np.ndarray
    input_upper: np.ndarray
    input_rate: np.ndarray
    hold_periods: int
    safe_action: str
    safe_inputs: np.ndarray | None
    reconnect_min: float
    reconnect_max: float
    log: Path
    checkpoint: Path
    dashboard: str | None
    token_env: str | None
    token_file: Path | None
    history: float
    mode: str = "auto"
    supervisor: Any = None  # SupervisorSettings or None
    control_endpoint: str | None = None
    control_security: Security | None = None
    sync: str = "overlapped"
    extra: dict[str, Any] = field(default_factory=dict)

    def token(self) -> str | None:
        """The dashboard's write token (environment variable or file), None when not configured."""
        if self.token_env:
            return os.environ.get(self.token_env) or None
        if self.token_file is not None:
            try:
                text = self.token_file.read_text(encoding="utf-8").strip()
            except OSError as exc:
                raise ScenarioError(f"dashboard.token_file: cannot read {self.token_file} ({exc})") from None
            return text or None
        return None


_RUN_KEYS: dict[str, Any] = {"scenario": str, "period": _NUM, "speed": _NUM, "lockstep": bool, "mode": str}
_NODE_KEYS: dict[str, Any] = {"object": str, "namespace": int, "states": list, "commands": list, "applied": list,
                              "exogenous": list, "tick": str, "tick_ack": str, "plant_time": str}
_REF_KEYS: dict[str, Any] = {"csv": str, "x_ref": list, "u_ref": list}
_LIMIT_KEYS: dict[str, Any] = {"state_lower": (list, int, float), "state_upper": (list, int, float),
                               "input_lower": (list, int, float), "input_upper": (list, int, float),
                               "input_rate": (list, int, float)}
_WATCHDOG_KEYS: dict[str, Any] = {"hold_periods": int, "safe_action": str, "safe_inputs": list,
                                  "reconnect_min": _NUM, "reconnect_max": _NUM}
_FILES_KEYS: dict[str, Any] = {"log": str, "checkpoint": str, "sync": str}
#: When a tick's log record reaches the disk (docs/runtime.md, "Durability"): ``overlapped``, its
#: fdatasync runs while the command goes out and must end before the next command; ``before_command``,
#: it ends before the tick's own command.
SYNC_MODES = ("overlapped", "before_command")
_CONTROL_KEYS: dict[str, Any] = {"endpoint": str, "security": dict}
_DASH_KEYS: dict[str, Any] = {"address": str, "token_env": str, "token_file": str, "history": _NUM}
_SCENARIO_TABLES = ("nominal", "plant", "controller", "actuators", "simulation")


def _remember_solves(checkpoint: Path) -> None:
    """Hand the design solves a checkpoint holds to :func:`adaptive_ies._lazy.remember` (none when it is
    missing or unreadable: the designs are then solved as usual, and a corrupt checkpoint is refused
    later, where a resume reads it)."""
    from .._lazy import remember
    from ..exceptions import CheckpointError
    from .journal import read_checkpoint

    try:
        doc = read_checkpoint(checkpoint)
    except CheckpointError:
        return
    if doc is not None:
        remember(doc.get("solves"))


def load_run_config(path: str | os.PathLike[str], *, insecure: bool = False, resume: bool = False) -> RunConfig:
    """Read ``RUN.toml`` (see ``docs/runtime.md``).

    ``resume``: the controllers' design solves are taken from the run's checkpoint where it holds the
    same solve (:func:`adaptive_ies._lazy.solve`: checked against its equation), so that a resumed
    runtime does not import scipy.linalg before its first tick; otherwise they are solved.
    """
    path = Path(path)
    base = path.parent
    doc = read_toml(path, "run file")
    allowed = {"run": dict, "endpoint": dict, "nodes": dict, "reference": dict, "limits": dict, "watchdog": dict,
               "files": dict, "dashboard": dict, "supervisor": dict, "control": dict, **{t: dict for t in _SCENARIO_TABLES}}
    _check_keys(doc, allowed, "run file")
    run = doc.get("run", {})
    _check_keys(run, _RUN_KEYS, "run")
    # the controller: a scenario's tables (from run.scenario, overridden by this file's own)
    tables: dict[str, Any] = {}
    if "scenario" in run:
        other = read_toml(base / run["scenario"], "scenario file")
        other.pop("server", None)
        tables.update({k: v for k, v in other.items() if k in _SCENARIO_TABLES})
    tables.update({k: doc[k] for k in _SCENARIO_TABLES if k in doc})
    tables.pop("simulation", None)
    period = _positive("run.period", run.get("period", 1.0))
    tables["reference"] = {"kind": "lqr", "t_end": 10 * period, "dt": period}
    if resume and isinstance(doc.get("files", {}), dict):
        _remember_solves(base / str(doc.get("files", {}).get("checkpoint", "run.checkpoint.json")))
    sc = parse_scenario(tables, base)
    model = sc.nominal
    n, m = model.n_states, model.n_inputs
    url, sec = endpoint_of(doc, base, insecure)
    nd = doc.get("nodes", {})
    _check_keys(nd, _NODE_KEYS, "nodes")
    obj, ns = nd.get("object", "Plant"), nd.get("namespace", 2)
    default = lambda name: f"0:Objects/{ns}:{obj}/{ns}:{name}"  # noqa: E731

    def paths(key: str, names: tuple[str, ...], suffix: str = "") -> tuple[str, ...]:
        got = nd.get(key, [default(nm + suffix) for nm in names])
        if len(got) != len(names) or not all(isinstance(g, str) for g in got):
            raise _err(f"nodes.{key}", f"expected {len(names)} browse paths (one per {', '.join(names) or 'entry'})")
        return tuple(got)

    nodes = Nodes(states=paths("states", model.state_names), commands=paths("commands", model.input_names, "_cmd"),
                  applied=paths("applied", model.input_names), exogenous=paths("exogenous", model.exogenous),
                  tick=nd.get("tick", default("Tick")), tick_ack=nd.get("tick_ack", default("TickAck")),
                  plant_time=nd.get("plant_time", default("PlantTime")))
    ref = doc.get("reference", {})
    _check_keys(ref, _REF_KEYS, "reference")
    traj, sp = None, None
    if "csv" in ref:
        if "x_ref" in ref or "u_ref" in ref:
            raise _err("reference", "give either csv or set points (x_ref, u_ref), not both")
        traj = read_reference_csv(base / ref["csv"], n, m)
    else:
        if "x_ref" not in ref or "u_ref" not in ref:
            raise _err("reference", "give csv = \"file.csv\", or set points x_ref (one per state) and u_ref (one per input)")
        sp = (_vector("reference.x_ref", ref["x_ref"], n), _vector("reference.u_ref", ref["u_ref"], m))
    lim = doc.get("limits", {})
    _check_keys(lim, _LIMIT_KEYS, "limits")
    act = sc.actuators
    s_lo = _vector("limits.state_lower", lim.get("state_lower", -math.inf), n, allow_inf=True)
    s_hi = _vector("limits.state_upper", lim.get("state_upper", math.inf), n, allow_inf=True)
    i_lo = _vector("limits.input_lower", lim.get("input_lower", act.lower if act else -math.inf), m, allow_inf=True)
    i_hi = _vector("limits.input_upper", lim.get("input_upper", act.upper if act else math.inf), m, allow_inf=True)
    i_rate = _vector("limits.input_rate", lim.get("input_rate", act.rate if act else math.inf), m, allow_inf=True)
    if np.any(s_lo >= s_hi) or np.any(i_lo >= i_hi):
        raise _err("limits", "every lower limit must be below its upper limit")
    if np.any(i_rate <= 0):
        raise _err("limits.input_rate", "must be > 0 per input")
    wd = doc.get("watchdog", {})
    _check_keys(wd, _WATCHDOG_KEYS, "watchdog")
    hold = wd.get("hold_periods", 3)
    if hold < 0:
        raise _err("watchdog.hold_periods", "must be >= 0")
    action = wd.get("safe_action", "nominal")
    if action not in ("nominal", "fixed"):
        raise _err("watchdog.safe_action", f"expected 'nominal' or 'fixed', got {action!r}")
    safe = None
    if action == "fixed" or "safe_inputs" in wd:
        if "safe_inputs" not in wd:
            raise _err("watchdog.safe_inputs", "required with safe_action = 'fixed' (one per input)")
        safe = _vector("watchdog.safe_inputs", wd["safe_inputs"], m)
    r_min = _positive("watchdog.reconnect_min", wd.get("reconnect_min", 0.5))
    r_max = _positive("watchdog.reconnect_max", wd.get("reconnect_max", 10.0))
    files = doc.get("files", {})
    _check_keys(files, _FILES_KEYS, "files")
    sync = files.get("sync", "overlapped")
    if sync not in SYNC_MODES:
        raise _err("files.sync", f"expected 'overlapped' or 'before_command', got {sync!r}")
    dash = doc.get("dashboard", {})
    _check_keys(dash, _DASH_KEYS, "dashboard")
    address = dash.get("address", "127.0.0.1:8765") or None
    if address is not None:
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise _err("dashboard.address", f"expected host:port (e.g. 127.0.0.1:8765), got {address!r}; \"\" turns it off")
    ctl_url, ctl_sec = None, None
    if "control" in doc:
        ct = doc["control"]
        _check_keys(ct, _CONTROL_KEYS, "control")
        if "endpoint" not in ct:
            raise _err("control.endpoint", "required: the opc.tcp://host:port/ address of the runtime's own server")
        ctl_url = _endpoint("control.endpoint", ct["endpoint"])
        ctl_sec = _security(ct.get("security", {}), base, "control.security", ctl_url, insecure)
    sup = None
    if "supervisor" in doc:
        from ..online.supervisor import SupervisorSettings

        st = doc["supervisor"]
        _check_keys(st, {"max_error": (list, int, float), "max_theta": _NUM}, "supervisor")
        sup = SupervisorSettings(max_error=_vector("supervisor.max_error", st.get("max_error", math.inf), n,
                                                   allow_inf=True),
                                 max_theta=float(st.get("max_theta", math.inf)))
        try:
            sup.resolved(n)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
    mode = run.get("mode", "auto")
    if mode not in ("auto", "nominal", "manual"):
        raise _err("run.mode", f"expected 'auto', 'nominal' or 'manual', got {mode!r}")
    return RunConfig(
        scenario=sc, endpoint=url, period=period, speed=_positive("run.speed", run.get("speed", 1.0)),
        lockstep=bool(run.get("lockstep", False)), nodes=nodes, security=sec, reference=traj, set_points=sp,
        state_lower=s_lo, state_upper=s_hi, input_lower=i_lo, input_upper=i_hi, input_rate=i_rate,
        hold_periods=int(hold), safe_action=action, safe_inputs=safe, reconnect_min=r_min, reconnect_max=r_max,
        log=base / files.get("log", "run.jsonl"), checkpoint=base / files.get("checkpoint", "run.checkpoint.json"),
        dashboard=address, token_env=dash.get("token_env"),
        token_file=base / dash["token_file"] if "token_file" in dash else None,
        history=_positive("dashboard.history", dash.get("history", 600.0)), mode=mode, supervisor=sup,
        control_endpoint=ctl_url, control_security=ctl_sec, sync=sync)


def reference_to_csv(path: str | os.PathLike[str], ref: ReferenceTrajectory, state_names: tuple[str, ...],
                     input_names: tuple[str, ...]) -> Path:
    """Write a reference as the run file's CSV: ``t``, ``x_ref:<state>``..., ``u_ref:<input>``... (exact floats)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t"] + [f"x_ref:{s}" for s in state_names] + [f"u_ref:{s}" for s in input_names])
        for i in range(ref.t.size):
            w.writerow([repr(float(v)) for v in (ref.t[i], *ref.x_ref[i], *ref.u_ref[i])])
    return p


def read_reference_csv(path: Path, n: int, m: int) -> ReferenceTrajectory:
    """Read the run file's reference CSV (see :func:`reference_to_csv`)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise _err("reference.csv", f"cannot read {path} ({exc})") from None
    if len(rows) < 3 or len(rows[0]) != 1 + n + m or rows[0][0] != "t":
        raise _err("reference.csv", f"{path}: expected a header t, {n} x_ref and {m} u_ref columns and 2+ rows")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]])
    except ValueError as exc:
        raise _err("reference.csv", f"{path}: {exc}") from None
    if data.shape[1] != 1 + n + m or not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) <= 0):
        raise _err("reference.csv", f"{path}: every row needs {1 + n + m} finite numbers, times increasing")
    return ReferenceTrajectory(data[:, 0], data[:, 1:1 + n], data[:, 1 + n:])
