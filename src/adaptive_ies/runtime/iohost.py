"""The runtime's plant I/O in a process of its own, started before the controller's imports.

A restarted ``adaptive-ies run`` spends most of the time before its first tick importing: numpy,
numba and the package on the controller's side, asyncua (its generated protocol classes) and the
secure session's opening on the plant's side. These are independent, so ``run`` starts this process
first (:class:`ProcessIO`, its first action): it reads the endpoint and the security of the run file
(:func:`~adaptive_ies.runtime.link.read_endpoint`, light), imports asyncua and opens the session on a
second core while the controller's process imports numba and loads its compiled step. When the
controller has read its run file it sends the nodes' browse paths (and the endpoint and security it
read, which replace the early ones if they differ), and from then on each tick's read and write is one
request on the pipe between the two (:class:`~adaptive_ies.runtime.adapter.OpcUaIO` runs here).

The messages are pickled tuples behind a 4-byte length: ``("connect", endpoint, security, nodes,
timeout)``, ``("read",)``, ``("write", commands, tick)``, ``("close",)``, ``("quit",)``; the answer
``("ok", value)`` or ``("error", message)`` (none to ``quit``). ``quit`` (the runtime ending) ends the
process, closing the session. A runtime that ends without it (a ``kill -9``, a crash) leaves the
process waiting, session open and asyncua imported, for :data:`ORPHAN_GRACE_S` seconds: a runtime
started again on the same run file attaches to it (:class:`ProcessIO` tries first; a Unix socket in
Linux's abstract namespace named after the user and the run file's path, a peer of another user
refused), so a restart does not wait for asyncua's import and the session's opening again. When none
attaches in time it closes the session and exits.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import pickle
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .adapter import OpcUaIO, PlantIOError, Reading

__all__ = ["ORPHAN_GRACE_S", "ProcessIO"]

_HEAD = struct.Struct("<I")

#: Seconds a transport process whose runtime ended without ``quit`` waits for a restarted one [s].
ORPHAN_GRACE_S = 10.0


def _orphan_address(run_file: str | os.PathLike[str]) -> str | None:
    """The abstract Unix socket a waiting transport process of ``run_file`` listens on (None: not Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    key = hashlib.sha1(str(Path(run_file).resolve()).encode()).hexdigest()[:20]
    return f"\0adaptive-ies-transport-{os.getuid()}-{key}"


@dataclass
class _Link:
    """What :class:`~adaptive_ies.runtime.adapter.OpcUaIO` reads of a run file: endpoint, security, nodes."""

    endpoint: str
    security: Any
    nodes: Any = None


def _frame(obj: Any) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEAD.pack(len(data)) + data


async def _receive(reader: asyncio.StreamReader) -> Any:
    """The next message, or None at the end of the pipe."""
    try:
        head = await reader.readexactly(_HEAD.size)
        return pickle.loads(await reader.readexactly(_HEAD.unpack(head)[0]))
    except (asyncio.IncompleteReadError, ConnectionError):
        return None


class ProcessIO:
    """:class:`~adaptive_ies.runtime.adapter.PlantIO` whose OPC UA session lives in a child process.

    The child is started at once (so that it imports asyncua and opens the session while the caller
    imports the controller); :meth:`bind` gives it the run file's configuration before
    :meth:`connect`. A child that ended or stopped answering is replaced at the next :meth:`connect`.

    Parameters
    ----------
    run_file : path
        The run file (the child reads its ``[endpoint]`` table to open the session early).
    insecure : bool
        ``--insecure`` (no security; loopback only).
    timeout : float
        Seconds each OPC UA request may take (in the child).
    """

    def __init__(self, run_file: str | os.PathLike[str], insecure: bool = False, *, timeout: float = 2.0):
        self.run_file, self.insecure, self.timeout = Path(run_file), bool(insecure), float(timeout)
        self.config: Any = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._sock: socket.socket | None = None  # attached to a waiting transport process instead
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._connected = False
        #: When the child imported asyncua and opened its session (``CLOCK_BOOTTIME`` [s]), from its
        #: answer to the last :meth:`connect`.
        self.phases: dict[str, float] = {}
        #: CPU seconds the child had used when it answered the last :meth:`connect`.
        self.cpu: float | None = None
        #: True when this one attached to the transport process a killed runtime left (no child started).
        self.attached = self._attach()
        if not self.attached:
            self._spawn()

    def _attach(self) -> bool:
        """Connect to the transport process a runtime of the same run file left waiting, if one is."""
        address = _orphan_address(self.run_file)
        if address is None:
            return False
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.connect(address)
        except OSError:  # none waits
            sock.close()
            return False
        self._sock = sock
        return True

    def _spawn(self) -> None:
        argv = [sys.executable, "-m", "adaptive_ies.runtime.iohost", str(self.run_file)]
        # stderr is the runtime's own: the child's warnings and tracebacks are seen where the runtime's are
        self._proc = subprocess.Popen(argv + (["--insecure"] if self.insecure else []), stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, bufsize=0)
        self._reader = None

    def bind(self, config: Any) -> None:
        """The run file's configuration (:class:`~adaptive_ies.runtime.config.RunConfig`): endpoint,
        security, nodes."""
        self.config = config

    @property
    def connected(self) -> bool:
        """True after :meth:`connect` until :meth:`close` or a failed request."""
        return self._connected

    def _kill(self) -> None:
        proc, self._proc, self._reader = self._proc, None, None
        sock, self._sock, writer, self._writer = self._sock, None, self._writer, None
        self._connected = False
        if writer is not None:
            writer.close()
        if sock is not None:
            sock.close()
        if proc is not None:
            proc.kill()
            proc.wait()
            for pipe in (proc.stdin, proc.stdout):
                if pipe is not None:
                    pipe.close()

    async def _call(self, message: tuple[Any, ...], wait: float) -> Any:
        """Send ``message`` and return the child's value (raises :class:`PlantIOError`)."""
        if self._sock is None and (self._proc is None or self._proc.poll() is not None):
            self._kill()
            self._spawn()
        proc = self._proc
        try:
            if self._reader is None and self._sock is not None:
                self._reader, self._writer = await asyncio.open_unix_connection(sock=self._sock)
            elif self._reader is None:
                self._reader = asyncio.StreamReader()
                reader = self._reader
                await asyncio.get_running_loop().connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader),
                                                                   proc.stdout)
            if self._writer is not None:
                self._writer.write(_frame(message))
            else:
                proc.stdin.write(_frame(message))
            answer = await asyncio.wait_for(_receive(self._reader), wait)
        except (OSError, asyncio.TimeoutError) as exc:
            self._kill()
            raise PlantIOError(f"the transport process did not answer {message[0]!r} ({type(exc).__name__})") from None
        if answer is None:
            code = "attached" if proc is None else proc.poll()
            self._kill()
            raise PlantIOError(f"the transport process ended (exit status {code})")
        status, value = answer
        if status != "ok":
            self._connected = False
            raise PlantIOError(value)
        return value

    async def connect(self) -> None:
        """Open the session (the child's, if it opened one for the same endpoint and security) and resolve
        the nodes."""
        cfg = self.config
        if cfg is None:
            raise PlantIOError("ProcessIO: bind(config) before connect()")
        # each of the session's requests may take the timeout: the whole opening a few of them
        marks = await self._call(("connect", cfg.endpoint, cfg.security, cfg.nodes, self.timeout),
                                 8.0 * self.timeout + 5.0)
        self.cpu = marks.pop("cpu", None)
        self.phases = {f"transport_{k}": float(v) for k, v in marks.items()}
        self._connected = True

    async def read(self) -> Reading:
        """Every measurement in one request (:meth:`OpcUaIO.read_raw <adaptive_ies.runtime.adapter.OpcUaIO.read_raw>`)."""
        if not self._connected:
            raise PlantIOError("not connected")
        return Reading.from_raw(await self._call(("read",), self.timeout + 5.0))

    async def write(self, u_cmd: Any, tick: int | None) -> None:
        """The commands, and the tick counter when not None, in one request."""
        if not self._connected:
            raise PlantIOError("not connected")
        await self._call(("write", [float(v) for v in u_cmd], None if tick is None else int(tick)),
                         self.timeout + 5.0)

    async def close(self) -> None:
        """Close the session (the child stays, for the next :meth:`connect`; never raises)."""
        if self._connected:
            self._connected = False
            try:
                await self._call(("close",), self.timeout + 5.0)
            except PlantIOError:
                pass

    def terminate(self) -> None:
        """End the transport process (``quit``: it closes the session and exits; a child that does not
        is killed)."""
        proc, self._proc, self._reader = self._proc, None, None
        sock, self._sock, self._writer = self._sock, None, None
        self._connected = False
        if sock is not None:  # the attached process is not ours to wait for: it exits on quit
            try:
                sock.sendall(_frame(("quit",)))
            except OSError:
                pass
            sock.close()
        if proc is None:
            return
        try:
            proc.stdin.write(_frame(("quit",)))
            proc.stdin.close()
            proc.wait(self.timeout + 3.0)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def _peer_uid(conn: socket.socket) -> int | None:
    """The user id of the process at the other end of a Unix socket (Linux's ``SO_PEERCRED``)."""
    try:
        creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except (AttributeError, OSError):
        return None
    return struct.unpack("3i", creds)[1]


async def _wait_for_runtime(run_file: str, grace: float) -> tuple[asyncio.StreamReader, Any] | None:
    """A runtime killed without ``quit``: wait up to ``grace`` seconds for one restarted on the same run
    file (of this user) to attach; its streams, or None."""
    address = _orphan_address(run_file)
    if address is None:
        return None
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        server.bind(address)  # taken: another waiting process of the same run file serves it
        server.listen(1)
        server.setblocking(False)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + grace
        while (left := deadline - loop.time()) > 0:
            try:
                conn, _ = await asyncio.wait_for(loop.sock_accept(server), left)
            except asyncio.TimeoutError:
                return None
            if _peer_uid(conn) == os.getuid():
                reader, writer = await asyncio.open_unix_connection(sock=conn)
                return reader, writer.write
            conn.close()
        return None
    except OSError:
        return None
    finally:
        server.close()


async def _serve(run_file: str, insecure: bool) -> None:
    """The child: open the session early, then answer the runtime's messages until it sends ``quit``;
    a runtime gone without it is waited for (:func:`_wait_for_runtime`) and the next one served."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin.buffer)
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb", buffering=0)
    sys.stdout = sys.stderr  # nothing else may write on the pipe
    send: Any = out.write
    io: OpcUaIO | None = None
    early: asyncio.Task[None] | None = None
    marks: dict[str, float] = {}

    def mark(name: str) -> None:
        marks[name] = time.clock_gettime(time.CLOCK_BOOTTIME)

    async def open_session(target: OpcUaIO) -> None:
        await target.open()
        mark("opened")

    try:
        from .link import read_endpoint

        endpoint, security = read_endpoint(run_file, insecure)
    except Exception:  # noqa: BLE001 - the runtime checks the run file in full and sends what it read
        pass
    else:
        import asyncua  # noqa: F401 - the import is most of this process's start

        mark("imported")
        io = OpcUaIO(_Link(endpoint, security))
        early = asyncio.ensure_future(open_session(io))
    try:
        while True:
            message = await _receive(reader)
            if message is None or message[0] == "quit":
                attached = None if message is not None else await _wait_for_runtime(run_file, ORPHAN_GRACE_S)
                if attached is None:
                    break
                reader, send = attached
                marks.clear()  # the phases the attached runtime sees: this attachment's
                mark("attached")
                continue
            try:
                value = None
                op = message[0]
                if op == "connect":
                    _, endpoint, security, nodes, timeout = message
                    link = _Link(endpoint, security, nodes)
                    if early is not None:
                        task, early = early, None
                        try:
                            await task
                        except PlantIOError:
                            pass  # opened again below
                    if io is None or (io.config.endpoint, io.config.security) != (endpoint, security) \
                            or io.timeout != timeout or io._session is None:
                        if io is not None:
                            await io.close()
                        io = OpcUaIO(link, timeout=timeout)
                        await open_session(io)
                    io.config = link
                    await io.resolve()
                    value = {**marks, "cpu": time.process_time()}
                elif io is None:
                    raise PlantIOError("not connected")
                elif op == "read":
                    value = await io.read_raw()
                elif op == "write":
                    await io.write(message[1], message[2])
                elif op == "close":
                    await io.close()
                else:
                    raise PlantIOError(f"transport process: unknown message {op!r}")
                answer: tuple[str, Any] = ("ok", value)
            except PlantIOError as exc:
                answer = ("error", str(exc))
            except Exception as exc:  # noqa: BLE001 - reported to the runtime, which handles it as a lost link
                answer = ("error", f"transport process: {type(exc).__name__}: {exc}")
            try:
                send(_frame(answer))
            except OSError:  # the runtime is gone (killed mid-request): its end of the stream is read next
                pass
    finally:
        if early is not None:
            early.cancel()
        if io is not None:
            await io.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m adaptive_ies.runtime.iohost RUN.toml [--insecure]`` (started by :class:`ProcessIO`)."""
    import logging
    import signal

    args = sys.argv[1:] if argv is None else argv
    # a Ctrl-C at the terminal reaches the whole process group: the runtime stops after its tick and
    # closes the pipe, which ends this process (its last write must still find it)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("asyncua").setLevel(logging.CRITICAL)
    try:
        asyncio.run(_serve(args[0], "--insecure" in args[1:]))
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
