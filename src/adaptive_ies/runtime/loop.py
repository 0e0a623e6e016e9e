"""The runtime's tick loop: read, refuse, step, log, checkpoint, write; modes and watchdog.

Each tick ``k`` at controller time ``t_k = t_0 + k T``:

1. every measurement is read in one request (:meth:`PlantIO.read <adaptive_ies.runtime.adapter.PlantIO.read>`);
   a value whose status is bad is refused as missing; one older than two periods
   (``age * speed``, or in lockstep a plant that has not reached tick ``k``) as stale; a
   non-finite or out-of-range one is refused by the controller itself (its fault handling:
   adaptation frozen, counted by kind);
2. the adaptive controller and the nominal one (the LQR alone) are stepped, each told the input the
   actuators applied;
3. the command comes from the mode (``auto``: the adaptive law; ``nominal``: the nominal law;
   ``manual``: the operator's inputs, adaptation frozen) or from the watchdog (a bad tick holds the
   last command for up to ``hold_periods`` periods, then the safe action: the nominal law on the last
   good state, or fixed safe inputs). A change of source is bumpless: the gap between the last
   command and the new source's is an offset that shrinks by ``input_rate * T`` a period;
4. the record, with the state a resumed run needs (:meth:`Runtime.resume_state`), is written to
   the log, *then* the command (and in lockstep the tick counter ``k + 1``) is written in one
   request. The record's ``fdatasync`` runs in a thread meanwhile and must end before the next
   command leaves (``[files] sync = "overlapped"``, the default) or before this one
   (``"before_command"``); the checkpoint file is rewritten atomically now and then, after the
   command (:mod:`adaptive_ies.runtime.journal`). A process killed at any point therefore resumes at
   the log's last complete record's next tick (what it wrote is the kernel's, a ``kill -9`` loses
   none of it; a power loss at most the last period's record with ``overlapped``): in lockstep a plant still at tick ``k`` gets the logged command
   again (the write that did not happen), and the run goes on as if uninterrupted; free running, the
   resumed run first skips to the period the plant has reached (the skipped periods counted as
   missed deadlines), so its time is the plant's again.

A lost connection is re-opened in the background with exponential back-off (``reconnect_min`` to
``reconnect_max`` seconds); meanwhile every tick is bad (the watchdog's safe action is what is
written once the plant is back).
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections import deque
from typing import Any

import numpy as np

from .._lazy import solves
from ..exceptions import ScenarioError, ValidationError
from ..online.controller import FaultSettings, OnlineController
from .adapter import OpcUaIO, PlantIO, PlantIOError, Reading
from .config import RunConfig
from .journal import (CHECKPOINT_REFRESH_S, RunLock, TickLog, clean_json, last_record, read_checkpoint,
                      since_process_start, write_durable_json)

__all__ = ["Runtime", "MODES", "fault_settings", "run_runtime"]

#: Operating modes.
MODES = ("auto", "nominal", "manual")
CHECKPOINT_FORMAT = "adaptive-ies/runtime-checkpoint"
CHECKPOINT_VERSION = 1


def _hex(a: Any) -> list[str]:
    return [float.hex(float(v)) for v in np.ravel(a)]


def _unhex(a: Any) -> np.ndarray:
    return np.array([float.fromhex(v) for v in a])


def fault_settings(config: RunConfig) -> FaultSettings:
    """The controllers' fault settings: the run file's state limits, stale beyond two periods, hold."""
    rate = config.input_rate
    return FaultSettings(lower=config.state_lower.tolist(), upper=config.state_upper.tolist(),
                         max_age=2.0 * config.period, fallback="hold",
                         rate_limit=rate.tolist() if np.all(np.isfinite(rate)) else None)


class Runtime:
    """The runtime of a run file against a plant.

    Parameters
    ----------
    config : RunConfig
        The run file.
    io : PlantIO, optional
        The transport (OPC UA from the run file if omitted).
    interpreted_start : bool
        Build the controllers with the interpreted step (:mod:`adaptive_ies.online.interpreted`:
        no numba load before the first tick) and load the compiled one in a thread after the first
        tick of :meth:`run`, which switches to it at the next tick once loaded (an event
        ``compiled``). False: compiled from the start.
    """

    def __init__(self, config: RunConfig, io: PlantIO | None = None, *, interpreted_start: bool = True):
        self.config = config
        self.io = io if io is not None else OpcUaIO(config)
        sc = config.scenario
        ctl = sc.controller
        nominal = sc.baseline if sc.baseline is not None else (ctl if not ctl.adaptive else None)
        if nominal is None:
            raise ScenarioError("controller: the runtime needs a nominal controller (an LQR tracker: reference kind "
                                "'lqr') for the nominal mode and the safe action")
        self.n, self.m, self.k = sc.nominal.n_states, sc.nominal.n_inputs, sc.nominal.n_exogenous
        self.state_names, self.input_names = sc.nominal.state_names, sc.nominal.input_names
        faults = fault_settings(config)
        engine = "interpreted" if interpreted_start else "auto"
        self.ctl = OnlineController(ctl, faults, supervisor=config.supervisor, engine=engine)
        nominal_faults = FaultSettings(lower=faults.lower, upper=faults.upper, max_age=faults.max_age,
                                       fallback="nominal")
        self.nominal = OnlineController(nominal, nominal_faults, engine=engine)
        self._compiling: asyncio.Future[float] | None = None  # the compiled step loading in a thread
        self._compiled_logged = False
        self.T = config.period
        self.t0 = float(config.reference.t[0]) if config.reference is not None else 0.0
        self.tick = 0
        self.mode = config.mode
        self.source: str | None = None
        self.offset = np.zeros(self.m)
        self.last_cmd: np.ndarray | None = None
        self.manual_u: np.ndarray | None = None
        self.set_points = None if config.set_points is None else (config.set_points[0].copy(),
                                                                    config.set_points[1].copy())
        self.bad_ticks = 0
        self.last_w = np.zeros(self.k)
        self.missed = 0
        self.events: deque[dict[str, Any]] = deque(maxlen=200)
        self.history: deque[dict[str, Any]] = deque(maxlen=max(10, int(config.history / config.period) + 1))
        self.timing: deque[float] = deque(maxlen=10000)
        self.durations: deque[float] = deque(maxlen=10000)
        self.last_read_wall = -math.inf
        self.resumed = False
        self._pending: list[tuple[str, Any]] = []
        self._reconnect_task: asyncio.Task[None] | None = None
        self._backoff = config.reconnect_min
        self._stop = False
        self.log: TickLog | None = None
        self._late_ms = 0.0
        #: Plant time minus controller time at the last good reading [s] (free running: a resumed run
        #: skips to where the plant is).
        self.plant_offset: float | None = None
        self._realign = False
        self._checkpoint_wall = -math.inf  # when the checkpoint file was last written (monotonic [s])
        self._origin = (0.0, 0)  # the deadline schedule: (monotonic time, tick) it counts from
        self._prepared: dict[str, Any] | None | bool = False  # prepare_resume's answer (False: not asked)
        self.lock = RunLock(config.checkpoint)
        self._syncing: asyncio.Future[None] | None = None  # the log's fdatasync under way (a thread)
        self._refreshing: asyncio.Future[Any] | None = None  # the checkpoint's rewrite under way (a thread)
        #: Seconds from the process's start to each phase of this start (``adaptive-ies run`` fills it:
        #: ``entered``, ``imported``, ``configured``, ``built``), logged with the first ``connected``
        #: event, which adds ``connected`` and the transport's own ``phases`` (its ``CLOCK_BOOTTIME``
        #: marks, e.g. ``transport_imported``, ``transport_opened``)
        #: (:func:`~adaptive_ies.runtime.journal.since_process_start`).
        self.startup: dict[str, float] = {}
        #: CPU seconds used by the runtime's process (``runtime``) and a transport process (``transport``)
        #: when the first connection was open (logged with :attr:`startup`).
        self.startup_cpu: dict[str, float] = {}

    # ------------------------------------------------------------------ references and modes
    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``x_ref``, ``u_ref`` at controller time ``t`` [s] (the CSV linear in between; held past its end)."""
        if self.set_points is not None:
            return self.set_points[0].copy(), self.set_points[1].copy()
        ref = self.config.reference
        tt = ref.t
        j = int(np.searchsorted(tt, t))
        if j < tt.size and tt[j] == t:
            return ref.x_ref[j].copy(), ref.u_ref[j].copy()
        xr = np.array([np.interp(t, tt, ref.x_ref[:, i]) for i in range(self.n)])
        ur = np.array([np.interp(t, tt, ref.u_ref[:, i]) for i in range(self.m)])
        return xr, ur

    def request_mode(self, mode: str, manual_u: Any = None, who: str = "api") -> None:
        """Ask for ``mode`` from the next tick on (``manual_u``: the operator's inputs in manual)."""
        if mode not in MODES:
            raise ValidationError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
        u = None
        if manual_u is not None:
            u = np.asarray(manual_u, dtype=float).reshape(-1)
            if u.size != self.m or not np.all(np.isfinite(u)):
                raise ValidationError(f"manual inputs: expected {self.m} finite numbers")
            u = np.clip(u, self.config.input_lower, self.config.input_upper)
        self._pending.append(("mode", (mode, u, who)))

    def request_set_points(self, x_ref: Any, u_ref: Any, who: str = "api") -> None:
        """New set points from the next tick on (a run with set points only)."""
        if self.set_points is None:
            raise ValidationError("set points: this run follows a reference CSV, not set points")
        xr, ur = np.asarray(x_ref, float).reshape(-1), np.asarray(u_ref, float).reshape(-1)
        if xr.size != self.n or ur.size != self.m or not (np.all(np.isfinite(xr)) and np.all(np.isfinite(ur))):
            raise ValidationError(f"set points: expected {self.n} x_ref and {self.m} u_ref finite numbers")
        self._pending.append(("set_points", (xr, ur, who)))

    def event(self, kind: str, **info: Any) -> None:
        """Log an event (and keep it for the dashboard)."""
        rec = {"tick": self.tick, "t": self.t0 + self.tick * self.T, "event": kind, "wall": time.time(), **info}
        self.events.append(clean_json(rec))
        if self.log is not None:
            self.log.append(rec, sync=False)  # durable with the next tick's record

    def _apply_pending(self) -> None:
        for what, value in self._pending:
            if what == "mode":
                mode, u, who = value
                if u is not None:
                    self.manual_u = u
                if mode == "manual" and self.manual_u is None:
                    self.manual_u = self.last_cmd.copy() if self.last_cmd is not None else \
                        np.clip(self.reference(self.t0 + self.tick * self.T)[1], self.config.input_lower,
                                self.config.input_upper)
                if mode != self.mode or u is not None:
                    self.event("mode", old=self.mode, new=mode, by=who,
                               **({"manual_u": self.manual_u.tolist()} if mode == "manual" else {}))
                self.mode = mode
            else:
                xr, ur, who = value
                self.set_points = (xr, ur)
                self.event("set_points", x_ref=xr.tolist(), u_ref=ur.tolist(), by=who)
        self._pending.clear()

    # ------------------------------------------------------------------ checkpoint
    def checkpoint_dict(self, *, full: bool = True, next_tick: int | None = None) -> dict[str, Any]:
        """Everything a resumed run needs: the controllers, the mode, the bumpless offset, the watchdog.

        ``next_tick``: the tick a resumed run starts with (default: the one after the current tick,
        as during a tick). ``full=False`` gives :meth:`resume_state`'s form: the controllers' dynamic
        states only.
        """
        ctl_sup = None if self.ctl.supervisor is None else self.ctl.supervisor.to_dict()
        ctl, nominal = self.ctl.state_dict(), self.nominal.state_dict()
        if not full:
            ctl, nominal = {"state": ctl["state"]}, {"state": nominal["state"]}
        return {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "next_tick": self.tick + 1 if next_tick is None else int(next_tick),
            "t0": float.hex(self.t0), "period": float.hex(self.T), "mode": self.mode, "source": self.source,
            "offset": _hex(self.offset), "last_cmd": None if self.last_cmd is None else _hex(self.last_cmd),
            "manual_u": None if self.manual_u is None else _hex(self.manual_u),
            "set_points": None if self.set_points is None else [_hex(self.set_points[0]), _hex(self.set_points[1])],
            "bad_ticks": self.bad_ticks, "last_w": _hex(self.last_w), "missed": self.missed,
            "controller": ctl, "nominal": nominal, "supervisor": ctl_sup,
            "frozen": bool(self.ctl.frozen),
            "plant_offset": None if self.plant_offset is None else float.hex(self.plant_offset),
            # the designs' solves (Riccati, Lyapunov): a resumed runtime's configuration takes them
            # from here instead of importing scipy.linalg (runtime.config.load_run_config(resume=True))
            **({"solves": solves()} if full else {}),
        }

    def resume_state(self) -> dict[str, Any]:
        """The state carried by each tick's log record: :meth:`checkpoint_dict` without the controllers'
        designs (those stay in the checkpoint file, which a resume checks against the run file)."""
        return self.checkpoint_dict(full=False)

    def newest_checkpoint(self) -> dict[str, Any] | None:
        """The checkpoint file's document, brought up to the log's last complete record when that is
        newer (the usual case); None when there is no checkpoint file (a fresh start)."""
        cfg = self.config
        doc = read_checkpoint(cfg.checkpoint)
        if doc is None:
            return None
        rec = last_record(cfg.log, "resume")
        state = None if rec is None else rec["resume"]
        if not isinstance(state, dict) or not isinstance(state.get("next_tick"), int) \
                or state["next_tick"] < int(doc.get("next_tick", 0)):
            return doc
        try:
            return {**doc, **state, "controller": {**doc["controller"], "state": state["controller"]["state"]},
                    "nominal": {**doc["nominal"], "state": state["nominal"]["state"]}}
        except (KeyError, TypeError):
            return doc

    def acquire(self) -> None:
        """Take the run's lock (:class:`~adaptive_ies.runtime.journal.RunLock`), or refuse to start."""
        if not self.lock.try_acquire():
            raise ValidationError(f"another runtime (process {self.lock.holder()}) is running on {self.config.checkpoint}; "
                                  "stop it first, or start this one with --standby to take over when it ends")

    async def wait_for_lock(self, poll: float = 0.002, ready: Any = None) -> None:
        """A standby: connect now (the session stays open), then wait until the running runtime ends
        (its lock is free). ``ready()`` is called once connected and waiting."""
        try:
            await self.io.connect()
        except PlantIOError:
            pass  # the reconnection logic of the loop takes over after the hand-over
        if ready is not None:
            ready()
        while not self.lock.try_acquire():
            await asyncio.sleep(poll)

    def prepare_resume(self, resume: bool = True) -> dict[str, Any] | None:
        """Load the newest checkpoint (:meth:`newest_checkpoint`) before any I/O, so that a checkpoint of
        another design is refused at once; :meth:`run` then goes on from it. Returns it (None: fresh).
        Takes the run's lock first (:meth:`acquire`)."""
        self.acquire()
        try:
            doc = self.newest_checkpoint() if resume else None
            if doc is not None:
                self.load_checkpoint(doc)
        except BaseException:
            self.lock.release()
            raise
        self._prepared = doc
        return doc

    def load_checkpoint(self, doc: dict[str, Any]) -> None:
        """Resume from :meth:`checkpoint_dict` (refuses another period or another controller design)."""
        from ..exceptions import CheckpointError

        if doc.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"runtime checkpoint version {doc.get('version')!r} is not {CHECKPOINT_VERSION}")
        try:
            if float.fromhex(doc["period"]) != self.T:
                raise CheckpointError("the checkpoint was written with another period; move it away to start afresh")
            self.ctl.load_state_dict(doc["controller"])
            self.nominal.load_state_dict(doc["nominal"])
            if doc.get("supervisor") is not None:
                self.ctl.restore_supervisor(doc["supervisor"])
            self.t0 = float.fromhex(doc["t0"])
            self.tick = int(doc["next_tick"])
            self.mode = doc["mode"]
            self.source = doc["source"]
            self.offset = _unhex(doc["offset"])
            self.last_cmd = None if doc["last_cmd"] is None else _unhex(doc["last_cmd"])
            self.manual_u = None if doc["manual_u"] is None else _unhex(doc["manual_u"])
            if doc["set_points"] is not None:
                self.set_points = (_unhex(doc["set_points"][0]), _unhex(doc["set_points"][1]))
            self.bad_ticks = int(doc["bad_ticks"])
            self.last_w = _unhex(doc["last_w"])
            self.missed = int(doc["missed"])
            self.ctl.freeze(bool(doc["frozen"]))
            offset = doc.get("plant_offset")
            self.plant_offset = None if offset is None else float.fromhex(offset)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"runtime checkpoint: missing or malformed entry ({exc}); move it away to start "
                                  "afresh") from None
        self.resumed = True
        self._realign = not self.config.lockstep and self.plant_offset is not None

    # ------------------------------------------------------------------ one tick
    def _measurement(self, reading: Reading | None, t: float) -> tuple[Any, float | None, dict[str, str]]:
        """The controller's ``x`` (None: missing) and ``t_meas``, and the refused states with the reason."""
        refused: dict[str, str] = {}
        if reading is None:
            return None, None, {name: "no connection" for name in self.state_names}
        bad = [self.state_names[i] for i in range(self.n) if not reading.good[i]]
        if bad:
            return None, None, {name: "bad status" for name in bad}
        if self.config.lockstep:
            lag = (self.tick - reading.tick_ack) * self.T
            age = lag if lag != 0 else 0.0
        else:
            age = float(np.max(reading.age)) * self.config.speed
        x = reading.x
        for i, name in enumerate(self.state_names):
            v = x[i]
            if not math.isfinite(v):
                refused[name] = "not finite"
            elif not self.config.state_lower[i] <= v <= self.config.state_upper[i]:
                refused[name] = "out of range"
        if age > 2.0 * self.T:
            refused.update({name: "stale" for name in self.state_names})
            return x, t - age, refused
        return x, None, refused

    def _next_command(self, u_auto: np.ndarray, u_nom: np.ndarray, bad: bool) -> tuple[np.ndarray, str]:
        """The command and its source (``auto``, ``nominal``, ``manual``, ``hold``, ``safe``)."""
        cfg = self.config
        self.bad_ticks = self.bad_ticks + 1 if bad else 0
        if self.mode == "manual":
            return self.manual_u.copy(), "manual"
        if bad and self.bad_ticks <= cfg.hold_periods and self.last_cmd is not None:
            return self.last_cmd.copy(), "hold"
        if bad:
            src, value = "safe", (cfg.safe_inputs.copy() if cfg.safe_action == "fixed" else u_nom)
        elif self.mode == "nominal":
            src, value = "nominal", u_nom
        else:
            src, value = "auto", u_auto
        if self.last_cmd is not None and self.source is not None and src != self.source:
            self.offset = self.last_cmd - value  # bumpless: the gap closes at the rate limit
        step = cfg.input_rate * self.T
        if np.any(self.offset != 0.0):
            self.offset = np.sign(self.offset) * np.maximum(np.abs(self.offset) - np.where(np.isfinite(step), step,
                                                                                           np.inf), 0.0)
        return value + self.offset, src

    async def run_tick(self) -> dict[str, Any]:
        """One tick: read, step, command, log, checkpoint, write. Returns the log record."""
        cfg = self.config
        wall0 = time.perf_counter()
        self._apply_pending()
        t = self.t0 + self.tick * self.T
        reading: Reading | None = None
        io_error = None
        if getattr(self.io, "connected", True):
            try:
                if cfg.lockstep and self.last_cmd is not None:
                    reading = await self.io.read()
                    behind = self.tick - reading.tick_ack
                    if 0 < behind <= self.tick:  # writes that did not reach the plant (a crash, an outage):
                        for j in range(reading.tick_ack + 1, self.tick + 1):  # it runs on under the last command
                            await self.io.write(self.last_cmd, j)
                        self.event("resent", command=self.last_cmd.tolist(), periods=behind)
                        reading = await self.io.read()
                    elif behind < 0:  # the plant took a command whose record a power loss undid (sync overlapped)
                        self.missed -= behind
                        self.tick = reading.tick_ack
                        t = self.t0 + self.tick * self.T
                        self.event("plant_ahead", periods=-behind)
                else:
                    reading = await self.io.read()
                self.last_read_wall = time.monotonic()
            except PlantIOError as exc:
                io_error = str(exc)
                reading = None
                self.event("connection_lost", error=io_error)
                self._start_reconnect()
        else:
            io_error = "not connected"
            self._start_reconnect()
        if reading is not None and self._realign and math.isfinite(reading.plant_time):
            t = self._skip_to_plant(reading.plant_time, wall0)
        x, t_meas, refused = self._measurement(reading, t)
        xr, ur = self.reference(t)
        w = None
        if self.k:
            if reading is not None and np.all(np.isfinite(reading.w)):
                self.last_w = reading.w.copy()
            else:
                x, refused = None, {**refused, "w": "exogenous input not finite or bad"}
            w = self.last_w
        ua = None
        if self.ctl.t is not None and reading is not None and np.all(np.isfinite(reading.u_applied)):
            ua = reading.u_applied
        self.ctl.freeze(self.mode == "manual")
        sup = self.ctl.supervisor
        tripped_before = sup is not None and sup.tripped
        u_auto = self.ctl.step(t, x, xr, ur, t_meas=t_meas, w=w, u_applied=ua)
        if sup is not None and sup.tripped and not tripped_before:
            self.event("supervisor", **sup.events[-1])
        u_nom = self.nominal.step(t, x, xr, ur, t_meas=t_meas, w=w, u_applied=ua)
        bad = x is None or bool(refused) or self.ctl.mode == "fault"
        cmd, src = self._next_command(u_auto, u_nom, bad)
        if src != self.source and self.source is not None and src in ("hold", "safe"):
            self.event("watchdog", action=src, bad_ticks=self.bad_ticks, refused=refused)
        elif src != self.source and self.source in ("hold", "safe"):
            self.event("watchdog", action="recovered", source=src)
        self.source = src
        self.last_cmd = cmd
        if reading is not None and math.isfinite(reading.plant_time) and not bad:
            self.plant_offset = reading.plant_time - t
        rec = {
            "tick": self.tick, "t": t, "wall": time.time(), "mode": self.mode, "source": src,
            "x": None if x is None else np.asarray(x, float), "x_ref": xr, "x_r": self.ctl.x_r, "u_cmd": cmd,
            "u_auto": u_auto, "u_nominal": u_nom, "theta": self.ctl.theta.reshape(-1), "frozen": self.ctl.frozen,
            "u_applied": None if reading is None else reading.u_applied,
            "w": None if not self.k else w, "plant_time": None if reading is None else reading.plant_time,
            "refused": refused, "controller_mode": self.ctl.mode, "faults": self.ctl.faults,
            "supervisor": {"tripped": bool(sup.tripped) if sup is not None else False},
            "watchdog": {"bad_ticks": self.bad_ticks, "connected": reading is not None,
                         "action": src if src in ("hold", "safe") else "ok"},
        }
        rec["timing"] = {"late_ms": self._late_ms, "missed": self.missed,
                         "compute_ms": (time.perf_counter() - wall0) * 1e3,
                         "last_tick_ms": self.durations[-1] if self.durations else None}
        clean = clean_json(rec)
        if self.log is not None:
            # written (the kernel holds it from here: a kill -9 loses nothing) before the command leaves;
            # on the disk before the next command (overlapped) or this one (before_command)
            self.log.append({**clean, "resume": self.resume_state()}, sync=False)
            await self._await_sync()
            self._syncing = asyncio.get_running_loop().run_in_executor(None, self.log.sync)
            if cfg.sync == "before_command":
                await self._await_sync()
        if not math.isfinite(self._checkpoint_wall):  # the file must hold this run's design before a command leaves
            self.write_checkpoint(self.tick + 1)
        if reading is not None:
            try:
                await self.io.write(cmd, self.tick + 1 if cfg.lockstep else None)
            except PlantIOError as exc:
                self.event("write_failed", error=str(exc))
                self._start_reconnect()
        self.durations.append((time.perf_counter() - wall0) * 1e3)
        self.history.append(clean)
        self.tick += 1
        if time.monotonic() - self._checkpoint_wall >= CHECKPOINT_REFRESH_S:
            self._refresh_checkpoint()
        return rec

    def _load_compiled(self) -> None:
        """After a tick: start loading the compiled step in a thread (the first time), or log that it
        has loaded. The controllers switch to it themselves
        (:meth:`~adaptive_ies.online.controller.OnlineController.compile`): the interpreted step runs
        the same source on the same buffers, so a tick is the same whichever computes it (to rounding)."""
        if self._compiling is None:
            if self.ctl.engine == "interpreted" or self.nominal.engine == "interpreted":
                began = time.perf_counter()

                def load() -> float:
                    self.ctl.compile()
                    self.nominal.compile()
                    return time.perf_counter() - began

                self._compiling = asyncio.get_running_loop().run_in_executor(None, load)
        elif self._compiling.done() and not self._compiled_logged:
            self._compiled_logged = True
            self.event("compiled", seconds=round(self._compiling.result(), 4))

    def _refresh_checkpoint(self) -> None:
        """Rewrite the checkpoint file in a thread, after the command (the state taken now; one write at a
        time; a failed write raises here, at the next refresh, or at stop)."""
        if self._refreshing is not None:
            if not self._refreshing.done():
                return
            refreshing, self._refreshing = self._refreshing, None
            refreshing.result()
        doc = self.checkpoint_dict(next_tick=self.tick)
        self._checkpoint_wall = time.monotonic()
        self._refreshing = asyncio.get_running_loop().run_in_executor(None, write_durable_json,
                                                                      self.config.checkpoint, doc)

    async def _await_sync(self) -> None:
        """Wait until the records written so far are on the disk (the fdatasync under way)."""
        if self._syncing is not None:
            syncing, self._syncing = self._syncing, None
            await syncing

    def write_checkpoint(self, next_tick: int) -> None:
        """Rewrite the checkpoint file atomically: the state after the last tick, ``next_tick`` to run next."""
        write_durable_json(self.config.checkpoint, self.checkpoint_dict(next_tick=next_tick))
        self._checkpoint_wall = time.monotonic()

    def _skip_to_plant(self, plant_time: float, wall0: float) -> float:
        """Free running, resumed: skip to the period the plant has reached while the runtime was down
        (counted as missed deadlines); returns the tick's controller time [s]."""
        self._realign = False
        t = self.t0 + self.tick * self.T
        ahead = int(round((plant_time - self.plant_offset - t) / self.T))
        if ahead > 0:
            self.missed += ahead
            self.tick += ahead
            self.event("missed_deadline", skipped=ahead, reason="resumed")
            self._origin = (time.monotonic() - (time.perf_counter() - wall0), self.tick)
        return self.t0 + self.tick * self.T

    # ------------------------------------------------------------------ connection
    def _start_reconnect(self) -> None:
        if self._reconnect_task is None or self._reconnect_task.done():
            self._reconnect_task = asyncio.ensure_future(self._reconnect())

    async def _reconnect(self) -> None:
        await self.io.close()
        while not self._stop:
            try:
                await self.io.connect()
                self.event("connected", endpoint=self.config.endpoint)
                self._backoff = self.config.reconnect_min
                return
            except PlantIOError as exc:
                self.event("reconnect_failed", error=str(exc), retry_in=self._backoff)
                await asyncio.sleep(self._backoff)
                self._backoff = min(self._backoff * 2.0, self.config.reconnect_max)

    # ------------------------------------------------------------------ the loop
    async def run(self, duration: float | None = None, *, resume: bool = True, on_tick: Any = None,
                  standby: bool = False, on_standby: Any = None) -> int:
        """Tick until plant time ``t_0 + duration`` (forever if None) or :meth:`stop`; returns 0.

        Resumes from the checkpoint when one exists (``resume``); otherwise starts afresh. ``standby``:
        first wait, connected, until the runtime holding the run's lock ends, then resume from its
        newest record (:meth:`wait_for_lock`; ``on_standby()`` is called once it waits).
        """
        cfg = self.config
        if standby:
            await self.wait_for_lock(ready=on_standby)
            self._prepared = False
        doc = self._prepared if self._prepared is not False else self.prepare_resume(resume)
        if doc is not None:
            self._checkpoint_wall = time.monotonic()  # its design is this run's: refreshed later
        elif cfg.checkpoint.exists():  # a fresh start: an older run's checkpoint must not be taken for this one's
            os.replace(cfg.checkpoint, cfg.checkpoint.with_name(cfg.checkpoint.name + ".prev"))
        self.log = TickLog(cfg.log, self.tick if doc is not None else None)
        self.event("start", resumed=doc is not None, next_tick=self.tick, mode=self.mode, endpoint=cfg.endpoint,
                   dropped_records=self.log.dropped)
        try:
            try:
                if not getattr(self.io, "connected", False):
                    await self.io.connect()
                if self.startup:
                    # a transport in another process (runtime.iohost) reports when it imported and opened
                    marks = {k: since_process_start(v) for k, v in (getattr(self.io, "phases", None) or {}).items()}
                    marks["connected"] = since_process_start()
                    self.startup = {**self.startup, **{k: round(v, 4) for k, v in marks.items() if v is not None}}
                    # CPU seconds each process has used by now: what the start costs on an idle machine
                    cpu = {"runtime": time.process_time(), "transport": getattr(self.io, "cpu", None)}
                    self.startup_cpu = {k: round(v, 4) for k, v in cpu.items() if v is not None}
                self.event("connected", endpoint=cfg.endpoint,
                           **({"startup": self.startup, "startup_cpu": self.startup_cpu} if self.startup else {}))
            except PlantIOError as exc:
                self.event("connection_lost", error=str(exc))
                self._start_reconnect()
            step_wall = self.T / cfg.speed
            self._origin = (time.monotonic(), self.tick)
            t_end = None if duration is None else self.t0 + duration
            while not self._stop:
                t = self.t0 + self.tick * self.T
                if t_end is not None and t > t_end + 1e-9 * self.T:
                    break
                origin, origin_tick = self._origin
                due = origin + (self.tick - origin_tick) * step_wall
                now = time.monotonic()
                if now < due:
                    await asyncio.sleep(due - now)
                    now = time.monotonic()
                late = now - due
                if late > step_wall and not cfg.lockstep:  # missed deadlines: skip to the current period
                    skip = int(late // step_wall)
                    self.missed += skip
                    self.tick += skip
                    self.event("missed_deadline", skipped=skip)
                    late -= skip * step_wall
                    if t_end is not None and self.t0 + self.tick * self.T > t_end + 1e-9 * self.T:
                        break
                self._late_ms = late * 1e3
                self.timing.append(late * 1e3)
                rec = await self.run_tick()
                if on_tick is not None:
                    done = on_tick(self, rec)
                    if asyncio.iscoroutine(done):
                        await done
                self._load_compiled()  # after on_tick: what it reports of the first tick precedes the thread
                await asyncio.sleep(0)
            if self._compiling is not None and not self._compiling.cancelled():
                await self._compiling  # its error, if any, is raised here
                self._load_compiled()
            self.event("stop", ticks=self.tick, **self.jitter())
            if self._refreshing is not None:
                refreshing, self._refreshing = self._refreshing, None
                await refreshing
            if self.last_cmd is not None:
                self.write_checkpoint(self.tick)
        finally:
            self._stop = True
            if self._reconnect_task is not None:
                self._reconnect_task.cancel()
            await self._await_sync()
            await self.io.close()
            self.log.close()
            self.lock.release()
        return 0

    def stop(self) -> None:
        """End the loop after the current tick."""
        self._stop = True

    def jitter(self) -> dict[str, float]:
        """Tick start lateness p50 and p99 [ms], the tick's own duration p50 and p99 [ms], missed deadlines."""
        late = np.array(self.timing) if self.timing else np.zeros(1)
        dur = np.array(self.durations) if self.durations else np.zeros(1)
        return {"late_p50_ms": float(np.percentile(late, 50)), "late_p99_ms": float(np.percentile(late, 99)),
                "tick_p50_ms": float(np.percentile(dur, 50)), "tick_p99_ms": float(np.percentile(dur, 99)),
                "missed": int(self.missed)}

    def health(self) -> str:
        """``"live"`` when the last good read is under two periods old (wall, at the run's speed), else ``"stale"``."""
        age = (time.monotonic() - self.last_read_wall) * self.config.speed
        last = self.history[-1] if self.history else None
        ok = last is not None and last["watchdog"]["connected"] and not last["refused"]
        return "live" if ok and age <= 2.0 * self.T + 1.0 * self.config.speed else "stale"


async def run_runtime(config: RunConfig, duration: float | None = None, *, resume: bool = True,
                      runtime: Runtime | None = None, announce: Any = None, standby: bool = False) -> int:
    """Run a :class:`Runtime` with its dashboard (when the run file names an address) and its own OPC UA
    server (``SetMode``, when the run file has a ``[control]`` table).

    Both start right after the first tick, not before it: a restarted runtime resumes the loop first
    (importing aiohttp and building an OPC UA server's address space would delay that tick), and both
    only show or queue what later ticks apply. ``announce(what, address)`` is called as each starts.
    """
    rt = runtime if runtime is not None else Runtime(config)
    services: list[Any] = []
    control = None

    async def on_tick(runtime: Runtime, rec: dict[str, Any]) -> None:
        nonlocal control
        if not services:
            services.append(None)  # started (or tried) once
            if announce is not None:  # the operator sees the loop back; the tests cut the import record here
                announce("first tick", f"t = {rec['t']:g} s (tick {rec['tick']}{', resumed' if runtime.resumed else ''})")
            if config.dashboard:
                from .dashboard import Dashboard

                dash = Dashboard(rt, config.dashboard, config.token())
                await dash.start()
                services.append(dash)
                if announce is not None:
                    announce("dashboard", f"http://{config.dashboard}/")
            if config.control_endpoint:
                from .control import ControlServer

                control = ControlServer(rt)
                await control.start()
                services.append(control)
                if announce is not None:
                    announce("SetMode", config.control_endpoint)
        if control is not None:
            await control.publish()

    try:
        def waiting() -> None:
            if announce is not None:
                announce("standby", f"{rt.lock.path} (process {rt.lock.holder()} runs; taking over when it ends)")

        return await rt.run(duration, resume=resume, on_tick=on_tick, standby=standby, on_standby=waiting)
    finally:
        for service in reversed(services):
            if service is not None:
                await service.stop()
