"""The runtime's plant I/O: a small interface (:class:`PlantIO`) and its OPC UA implementation.

Another transport (Modbus, a vendor API) implements the same four coroutines: ``connect``,
``read`` (every measurement in one request, with its status and age), ``write`` (the commands and,
in lockstep, the tick counter in one request) and ``close``.

The module is light (no numpy, no scenario at import): the transport process of ``adaptive-ies run``
(:mod:`adaptive_ies.runtime.iohost`) runs :class:`OpcUaIO` before numpy is needed.
"""

from __future__ import annotations

import datetime
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import numpy as np

    from .config import RunConfig

__all__ = ["Reading", "PlantIO", "PlantIOError", "OpcUaIO", "RUNTIME_URI"]

#: Application URI of the runtime (in its certificate).
RUNTIME_URI = "urn:adaptive-ies:runtime"


class PlantIOError(ConnectionError):
    """The plant could not be reached, or refused a request."""


@dataclass
class Reading:
    """One read of every measurement.

    Attributes
    ----------
    x : ndarray (n,)
        Measured states [state units] (NaN where the value had no number).
    good : ndarray of bool (n,)
        Whether each state's status code is good.
    age : ndarray (n,)
        Wall seconds since each state's source timestamp (inf without a timestamp).
    w : ndarray (k,)
        Measured exogenous inputs (NaN where bad).
    u_applied : ndarray (m,)
        The inputs the actuators applied over the last period.
    plant_time : float
        The plant's time [s].
    tick_ack : int
        The plant's tick counter (lockstep).
    """

    x: np.ndarray
    good: np.ndarray
    age: np.ndarray
    w: np.ndarray
    u_applied: np.ndarray
    plant_time: float
    tick_ack: int

    @classmethod
    def from_raw(cls, raw: tuple[Any, ...]) -> Reading:
        """The reading of :meth:`OpcUaIO.read_raw`'s plain lists (``x, good, age, w, u_applied, plant_time,
        tick_ack``)."""
        import numpy as np

        x, good, age, w, u, plant_time, tick = raw
        return cls(x=np.array(x, dtype=float), good=np.array(good, dtype=bool), age=np.array(age, dtype=float),
                   w=np.array(w, dtype=float), u_applied=np.array(u, dtype=float), plant_time=float(plant_time),
                   tick_ack=int(tick))


class PlantIO(Protocol):
    """What the runtime needs of a transport."""

    async def connect(self) -> None:
        """Open the connection (raises :class:`PlantIOError`)."""

    async def read(self) -> Reading:
        """Every measurement in one request."""

    async def write(self, u_cmd: np.ndarray, tick: int | None) -> None:
        """The commands, and the tick counter when not None, in one request."""

    async def close(self) -> None:
        """Close the connection (never raises)."""


def _age(dv: Any, now: datetime.datetime) -> float:
    ts = getattr(dv, "SourceTimestamp", None)
    if ts is None:
        return math.inf
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=datetime.timezone.utc)
    return max(0.0, (now - ts).total_seconds())


def _number(dv: Any) -> tuple[float, bool]:
    good = dv.StatusCode is None or dv.StatusCode.is_good()
    v = dv.Value.Value if dv.Value is not None else None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan, False
    return float(v), good


class OpcUaIO:
    """:class:`PlantIO` over OPC UA (asyncua), with the run file's endpoint, nodes and security.

    Parameters
    ----------
    config : RunConfig
        The run file.
    timeout : float
        Seconds each request may take.
    """

    def __init__(self, config: RunConfig, *, timeout: float = 2.0):
        self.config = config
        self.timeout = timeout
        self._client: Any = None  # the session, once its nodes are resolved
        self._session: Any = None  # the session, open
        self._read_nodes: list[Any] = []
        self._write_nodes: list[Any] = []
        self._tick_node: Any = None

    async def connect(self) -> None:
        """Connect (Basic256Sha256 SignAndEncrypt with user and password unless insecure), resolve the nodes."""
        await self.open()
        await self.resolve()

    async def open(self) -> None:
        """Open the session only (:meth:`resolve` finds the nodes): the transport process opens it before
        it knows the nodes' browse paths."""
        from asyncua import Client, ua
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        await self.close()
        cfg, sec = self.config, self.config.security
        client = Client(cfg.endpoint, timeout=self.timeout)
        client.application_uri = RUNTIME_URI
        client.name = "adaptive-ies runtime"
        try:
            if sec.secure:
                client.set_user(sec.user)
                client.set_password(sec.password())
                await client.set_security(SecurityPolicyBasic256Sha256, str(sec.certificate), str(sec.private_key),
                                          server_certificate=str(sec.peer_certificates[0]),
                                          mode=ua.MessageSecurityMode.SignAndEncrypt)
            await client.connect()
        except Exception as exc:  # asyncua raises OSError, TimeoutError, UaError and its status errors
            await _quiet_disconnect(client)
            raise PlantIOError(f"cannot connect to {cfg.endpoint}: {type(exc).__name__}: {exc}") from None
        self._session = client

    async def resolve(self) -> None:
        """Find the run file's nodes on the open session (closes it and raises when one is missing)."""
        client, cfg = self._session, self.config
        if client is None:
            raise PlantIOError("not connected")
        try:
            nd = cfg.nodes
            root = client.nodes.root
            paths = list(nd.states) + list(nd.exogenous) + list(nd.applied) + [nd.plant_time, nd.tick_ack]
            self._read_nodes = [await root.get_child(p) for p in paths]
            self._write_nodes = [await root.get_child(p) for p in nd.commands]
            self._tick_node = await root.get_child(nd.tick)
        except Exception as exc:
            await self.close()
            raise PlantIOError(f"{cfg.endpoint}: a node of the run file is not on the server ({exc})") from None
        self._client = client

    @property
    def connected(self) -> bool:
        """True after :meth:`connect` until :meth:`close` or a failed request."""
        return self._client is not None

    async def read(self) -> Reading:
        """Every measurement, exogenous input, applied input, the plant time and tick, in one Read."""
        return Reading.from_raw(await self.read_raw())

    async def read_raw(self) -> tuple[list[float], list[bool], list[float], list[float], list[float], float, int]:
        """:meth:`read` as plain lists (``x, good, age, w, u_applied, plant_time, tick_ack``; see :class:`Reading`)."""
        from asyncua import ua

        if self._client is None:
            raise PlantIOError("not connected")
        try:
            dvs = await self._client.read_attributes(self._read_nodes, ua.AttributeIds.Value)
        except Exception as exc:
            await self.close()
            raise PlantIOError(f"read failed: {type(exc).__name__}: {exc}") from None
        now = datetime.datetime.now(datetime.timezone.utc)
        nd = self.config.nodes
        n, k, m = len(nd.states), len(nd.exogenous), len(nd.applied)
        xs = [_number(dv) for dv in dvs[:n]]
        ws = [_number(dv) for dv in dvs[n:n + k]]
        us = [_number(dv) for dv in dvs[n + k:n + k + m]]
        pt, _ = _number(dvs[-2])
        tick = dvs[-1].Value.Value if dvs[-1].Value is not None else -1
        return ([v for v, _ in xs], [g for _, g in xs], [_age(dv, now) for dv in dvs[:n]],
                [v if g else math.nan for v, g in ws], [v if g else math.nan for v, g in us], pt,
                int(tick) if isinstance(tick, int) else -1)

    async def write(self, u_cmd: Any, tick: int | None) -> None:
        """The commands (and the tick) in one Write; a refused write raises :class:`PlantIOError`."""
        from asyncua import ua

        if self._client is None:
            raise PlantIOError("not connected")
        nodes = list(self._write_nodes)
        values = [ua.DataValue(ua.Variant(float(v), ua.VariantType.Double)) for v in u_cmd]
        if tick is not None:
            nodes.append(self._tick_node)
            values.append(ua.DataValue(ua.Variant(int(tick), ua.VariantType.Int64)))
        try:
            results = await self._client.uaclient.write_attributes([nd.nodeid for nd in nodes], values,
                                                                   ua.AttributeIds.Value)
        except Exception as exc:
            await self.close()
            raise PlantIOError(f"write failed: {type(exc).__name__}: {exc}") from None
        bad = [str(r) for r in results if not r.is_good()]
        if bad:
            raise PlantIOError(f"write refused by the plant: {bad[0]}")

    async def close(self) -> None:
        """Disconnect (quietly)."""
        client, self._client, self._session = self._session, None, None
        if client is not None:
            await _quiet_disconnect(client)


async def _quiet_disconnect(client: Any) -> None:
    try:
        await client.disconnect()
    except Exception:  # a half-open or refused connection: nothing more to close
        pass

