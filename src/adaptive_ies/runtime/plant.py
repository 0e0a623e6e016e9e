"""The plant simulator behind a real OPC UA server (``adaptive-ies plant serve PLANT.toml``).

:class:`PlantSimulator` is the plant of a scenario over one sample period at a time: the
perturbed model with its matched nonlinearity and disturbance, integrated by
:class:`~adaptive_ies.online.sampled.PlantStepper` with the applied input held, the actuators'
limits, rate limits and lags applied to each command (:func:`~adaptive_ies.models.actuators.actuator_step`,
the first command only clipped, as :func:`~adaptive_ies.online.sampled.simulate_sampled` does),
sensor noise from a seeded generator, and the faults the plant file injects.

:class:`PlantServer` exposes it under one object (``Plant`` by default, in the namespace
:data:`~adaptive_ies.runtime.config.DEFAULT_NAMESPACE`): a Double per measured state and
exogenous input, a writable Double ``<input>_cmd`` per command, the applied inputs ``<input>``,
``PlantTime`` [s], ``Tick`` (writable, Int64), ``TickAck`` (Int64), ``Speed`` and ``Status``.
Free running, it advances one period every ``period / speed`` wall seconds. In lockstep it advances one period each
time a client writes ``Tick = TickAck + 1``, before the write returns, so a run is deterministic.
"""

from __future__ import annotations

import asyncio
import datetime
import hmac
import math
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ScenarioError
from ..io import write_json
from ..models.actuators import actuator_step
from ..online.sampled import PlantStepper
from .config import DEFAULT_NAMESPACE, PlantConfig

__all__ = ["PlantSimulator", "PlantServer", "serve_plant", "SERVER_URI"]

#: Application URI of the plant server (in its certificate).
SERVER_URI = "urn:adaptive-ies:plant-server"

_log = logging.getLogger(__name__)

#: Free running, the state file is written at most this often [wall s] (each advance in lockstep).
STATE_EVERY = 0.25


class PlantSimulator:
    """The scenario's plant, one sample period at a time.

    Parameters
    ----------
    config : PlantConfig
        The plant file.
    """

    def __init__(self, config: PlantConfig):
        sc = config.scenario
        self.config = config
        self.plant = sc.plant
        self.n, self.m, self.k = sc.plant.n_states, sc.plant.n_inputs, sc.plant.n_exogenous
        self.period = float(config.period)
        self._stepper = PlantStepper([sc.plant])
        self._ref = sc.reference
        self._w = None if self.k == 0 else np.asarray(sc.reference.w, dtype=float)
        act = sc.actuators
        if act is not None:
            self._act = act.kernel_arrays()
        else:
            m = self.m
            self._act = (np.full(m, -np.inf), np.full(m, np.inf), np.full(m, np.inf), np.zeros(m))
        self.rng = np.random.default_rng(config.seed)
        self.t = float(sc.reference.t[0])
        self.tick = 0
        self.x = np.array(sc.x0 if sc.x0 is not None else sc.reference.x_ref[0], dtype=float)
        self.u_applied = np.clip(np.asarray(sc.reference.u_ref[0], float), self._act[0], self._act[1])
        self.started = False
        self.measured = self._measure()
        self.status = ["good"] * self.n

    def w_at(self, t: float) -> np.ndarray | None:
        """The exogenous inputs at plant time ``t`` [s] (linear between the scenario's samples)."""
        if self._w is None:
            return None
        tt = self._ref.t
        j = int(np.searchsorted(tt, t))
        if j < tt.size and tt[j] == t:
            return self._w[j].copy()
        return np.array([np.interp(t, tt, self._w[:, i]) for i in range(self.k)])

    def _measure(self) -> np.ndarray:
        noise = self.config.noise
        y = self.x + (noise * self.rng.standard_normal(self.n) if np.any(noise > 0) else 0.0)
        return np.asarray(y, dtype=float)

    def advance(self, u_cmd: np.ndarray) -> None:
        """One period with the command ``u_cmd`` (through the actuators), then a new measurement."""
        lo, hi, rate, tau = self._act
        cmd = np.asarray(u_cmd, dtype=float).reshape(self.m)
        if not np.all(np.isfinite(cmd)):
            cmd = self.u_applied.copy()  # a non-finite command is ignored: the actuators hold
        if not self.started:
            u = np.clip(cmd, lo, hi)
            self.started = True
        else:
            u = np.empty(self.m)
            actuator_step(self.u_applied.copy(), cmd.copy(), lo, hi, rate, tau, self.period, u)
        t0, t1 = self.t, self.t + self.period
        self.x = self._stepper.advance(t0, t1, self.x[None, :], u[None, :], self.w_at(t0), self.w_at(t1))[0]
        self.u_applied = u
        self.t, self.tick = t1, self.tick + 1
        self.measured = self._measure()
        self.status = ["good"] * self.n
        for inj in self.config.injections:
            if inj.t <= self.t + 1e-9 < inj.t + inj.periods * self.period:
                if inj.value == "bad":
                    self.status[inj.state] = "bad"
                else:
                    self.measured[inj.state] = float(inj.value)

    def state_dict(self) -> dict[str, Any]:
        """Time, tick, state, applied input and the generator's state (exact floats)."""
        hx = lambda a: [float.hex(float(v)) for v in a]  # noqa: E731
        return {"t": float.hex(self.t), "tick": self.tick, "x": hx(self.x), "u_applied": hx(self.u_applied),
                "started": self.started, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, doc: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (a plant server restarted with ``state_file``)."""
        try:
            self.t = float.fromhex(doc["t"])
            self.tick = int(doc["tick"])
            self.x = np.array([float.fromhex(v) for v in doc["x"]])
            self.u_applied = np.array([float.fromhex(v) for v in doc["u_applied"]])
            self.started = bool(doc["started"])
            self.rng.bit_generator.state = doc["rng"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ScenarioError(f"server.state_file: not a plant state ({exc})") from None
        self.measured = self._measure()


def _der_set(paths: tuple[Path, ...]) -> set[bytes]:
    """The DER bytes of the certificates in ``paths`` (DER or PEM files)."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding

    out = set()
    for p in paths:
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise ScenarioError(f"security.peer_certificates: cannot read {p} ({exc})") from None
        try:
            cert = x509.load_pem_x509_certificate(data) if data.lstrip().startswith(b"-----") else \
                x509.load_der_x509_certificate(data)
        except ValueError as exc:
            raise ScenarioError(f"security.peer_certificates: {p} is not a certificate ({exc})") from None
        out.add(cert.public_bytes(Encoding.DER))
    return out


class _Users:
    """asyncua user manager: one user name and password (compared in constant time), accepted only over
    a secure channel opened with a trusted client certificate.

    asyncua opens a no-security channel for endpoint discovery even when no such endpoint is offered,
    and would let a session be activated over it with a plain-text password; the channel's peer
    certificate (None on such a channel) is checked here, so that session is refused.
    """

    def __init__(self, user: str, password: str, trusted: set[bytes]):
        self._user, self._password, self._trusted = user.encode(), password.encode(), trusted

    def get_user(self, iserver: Any, username: str | None = None, password: Any = None, certificate: Any = None) -> Any:
        from asyncua.crypto.permission_rules import User, UserRole

        if username is None or password is None or certificate is None:
            return None
        if _der(certificate) not in self._trusted:
            return None
        pw = password if isinstance(password, bytes) else str(password).encode()
        ok = hmac.compare_digest(username.encode(), self._user) & hmac.compare_digest(pw, self._password)
        return User(role=UserRole.User, name=username) if ok else None


def _der(certificate: Any) -> bytes:
    """A certificate (DER bytes or a cryptography certificate) as DER bytes."""
    if isinstance(certificate, (bytes, bytearray)):
        return bytes(certificate)
    from cryptography.hazmat.primitives.serialization import Encoding

    return certificate.public_bytes(Encoding.DER)


def _trust_validator(trusted: set[bytes]) -> Any:
    """A certificate validator that accepts exactly the ``trusted`` certificates (by DER bytes)."""
    from asyncua import ua
    from asyncua.common.utils import ServiceError

    async def validate(cert: Any, app_description: Any) -> None:
        if _der(cert) not in trusted:
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)

    return validate


async def secured_server(sec: Any, endpoint: str, name: str, uri: str) -> Any:
    """An initialised asyncua ``Server`` at ``endpoint`` with the security of ``sec``.

    Secure: ``Basic256Sha256`` with ``SignAndEncrypt`` only, user name and password checked by
    :class:`_Users`, and only the peer certificates of ``sec`` trusted. Otherwise (``--insecure``,
    loopback only) no security and anonymous clients. The caller adds its nodes and starts it.
    """
    from asyncua import Server, ua

    trusted = _der_set(sec.peer_certificates) if sec.secure else set()
    server = Server(user_manager=_Users(sec.user, sec.password(), trusted) if sec.secure else None)
    await server.init()
    server.set_endpoint(endpoint)
    server.set_server_name(name)
    await server.set_application_uri(uri)
    if sec.secure:
        await server.load_certificate(str(sec.certificate))
        await server.load_private_key(str(sec.private_key))
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
        server.set_identity_tokens([ua.UserNameIdentityToken])
        server.set_certificate_validator(_trust_validator(trusted))
    else:
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        server.set_identity_tokens([ua.AnonymousIdentityToken])
    return server


class PlantServer:
    """The OPC UA server of a :class:`PlantSimulator`.

    Parameters
    ----------
    config : PlantConfig
        The plant file.
    lockstep : bool
        Advance on ``Tick`` writes only (deterministic runs).
    """

    def __init__(self, config: PlantConfig, *, lockstep: bool = False):
        self.config = config
        self.lockstep = lockstep
        self.sim = PlantSimulator(config)
        if config.state_file is not None and config.state_file.exists():
            self.sim.load_state_dict(json.loads(config.state_file.read_text(encoding="utf-8")))
        self._server: Any = None
        self._nodes: dict[str, Any] = {}
        self._cmd_ids: list[Any] = []
        self._tick_id: Any = None
        self._lock = asyncio.Lock()
        self.writes = 0
        self._saved = -math.inf

    async def start(self) -> None:
        """Create the namespace and start listening."""
        from asyncua import ua
        from asyncua.common.callback import CallbackType

        # numba loads the plant's and the actuators' compiled steps now, on a throwaway copy, not inside
        # the first period (in lockstep the first Tick write, whose client would wait for it)
        warm = PlantSimulator(self.config)
        for _ in range(2):
            warm.advance(warm.u_applied)

        cfg = self.config
        server = await secured_server(cfg.security, cfg.endpoint, "adaptive-ies plant simulator", SERVER_URI)
        idx = await server.register_namespace(DEFAULT_NAMESPACE)
        obj = await server.nodes.objects.add_object(idx, cfg.object_name)
        model, sim = cfg.scenario.plant.model, self.sim

        async def var(name: str, value: Any, vtype: Any, writable: bool = False) -> Any:
            node = await obj.add_variable(idx, name, ua.Variant(value, vtype))
            if writable:
                await node.set_writable()
            self._nodes[name] = node
            return node

        for i, name in enumerate(model.state_names):
            await var(name, float(sim.measured[i]), ua.VariantType.Double)
        w0 = sim.w_at(sim.t)
        for i, name in enumerate(model.exogenous):
            await var(name, float(w0[i]), ua.VariantType.Double)
        for i, name in enumerate(model.input_names):
            node = await var(f"{name}_cmd", float(sim.u_applied[i]), ua.VariantType.Double, writable=True)
            self._cmd_ids.append(node.nodeid)
            await var(name, float(sim.u_applied[i]), ua.VariantType.Double)
        await var("PlantTime", sim.t, ua.VariantType.Double)
        self._tick_id = (await var("Tick", sim.tick, ua.VariantType.Int64, writable=True)).nodeid
        await var("TickAck", sim.tick, ua.VariantType.Int64)
        await var("Speed", float(cfg.speed), ua.VariantType.Double)
        await var("Status", "lockstep" if self.lockstep else "running", ua.VariantType.String)
        if self.lockstep:
            server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        self._server = server
        await server.start()

    async def _publish(self) -> None:
        """Write the simulator's measurement, applied input, time and tick into the nodes."""
        from asyncua import ua

        sim, model, srv = self.sim, self.config.scenario.plant.model, self._server
        stamp = datetime.datetime.now(datetime.timezone.utc)

        async def put(name: str, value: Any, vtype: Any, good: bool = True) -> None:
            if good:
                dv = ua.DataValue(ua.Variant(value, vtype), SourceTimestamp=stamp, ServerTimestamp=stamp)
            else:
                dv = ua.DataValue(ua.Variant(None, ua.VariantType.Null), StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure),
                                  SourceTimestamp=stamp, ServerTimestamp=stamp)
            await srv.write_attribute_value(self._nodes[name].nodeid, dv)

        for i, name in enumerate(model.state_names):
            await put(name, float(sim.measured[i]), ua.VariantType.Double, sim.status[i] == "good")
        w = sim.w_at(sim.t)
        for i, name in enumerate(model.exogenous):
            await put(name, float(w[i]), ua.VariantType.Double)
        for i, name in enumerate(model.input_names):
            await put(name, float(sim.u_applied[i]), ua.VariantType.Double)
        await put("PlantTime", float(sim.t), ua.VariantType.Double)
        await put("TickAck", int(sim.tick), ua.VariantType.Int64)

    async def advance(self) -> None:
        """One period with the commands the nodes hold now, then publish."""
        async with self._lock:
            cmd = np.array([self._server.read_attribute_value(nid).Value.Value for nid in self._cmd_ids], dtype=float)
            self.sim.advance(cmd)
            await self._publish()
            now = time.monotonic()
            if self.config.state_file is not None and (self.lockstep or now - self._saved >= STATE_EVERY):
                write_json(self.config.state_file, self.sim.state_dict())
                self._saved = now

    async def _on_write(self, event: Any, dispatcher: Any) -> None:
        """PostWrite: ``Tick = TickAck + 1`` advances one period before the write returns."""
        params, results = event.request_params, event.response_params
        for i, wv in enumerate(params.NodesToWrite):
            if wv.NodeId != self._tick_id or (results is not None and not results[i].is_good()):
                continue
            value = wv.Value.Value.Value if wv.Value is not None and wv.Value.Value is not None else None
            self.writes += 1
            if isinstance(value, int) and value == self.sim.tick + 1:
                await self.advance()

    async def run(self, duration: float | None = None) -> None:
        """Serve until cancelled, or for ``duration`` wall seconds; free running, advance on a timer."""
        t_end = None if duration is None else time.monotonic() + duration
        step = self.config.period / self.config.speed
        due = time.monotonic() + step
        while t_end is None or time.monotonic() < t_end:
            if self.lockstep:
                await asyncio.sleep(0.05 if t_end is None else min(0.05, max(0.0, t_end - time.monotonic())))
                continue
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            await self.advance()
            due += step
            if time.monotonic() > due + step:  # fell behind: no burst of catch-up periods
                due = time.monotonic() + step

    async def stop(self) -> None:
        """Stop listening."""
        if self._server is not None:
            await self._server.stop()
            self._server = None


async def serve_plant(config: PlantConfig, *, lockstep: bool = False, duration: float | None = None,
                      ready: Any = None) -> PlantServer:
    """Start a :class:`PlantServer`, serve for ``duration`` wall seconds (forever if None), stop.

    ``ready`` (an :class:`asyncio.Event` or a callable) is set or called once the server listens.
    """
    server = PlantServer(config, lockstep=lockstep)
    await server.start()
    try:
        if isinstance(ready, asyncio.Event):
            ready.set()
        elif callable(ready):
            ready(server)
        await server.run(duration)
    finally:
        await server.stop()
    return server
