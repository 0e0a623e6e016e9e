"""Shared set-up of the runtime tests: plant and run files in a folder, a free loopback port."""

from __future__ import annotations

import socket
from pathlib import Path

from adaptive_ies.models.data import synthetic_experiment
from adaptive_ies.models.linear import ghx_model

PLANT_TABLES = """
[scenario]
name = "GHX test bed"

[nominal]
model = "ghx"

[plant]
multiplier = 1.5
entries = ["A[1,0]/mu", "B[1,0]/mu", "B[1,1]/mu", "D[1]*mu"]
basis = "sin"
theta_nl = [[1.0, 0.0], [0.0, 1.0]]

[reference]
kind = "lqr"
data = "synthetic"
n_samples = {n_samples}

[actuators]
preset = "ghx"

[controller]
kind = "mrac"
Q = 10.0
R = 1000.0
gamma = 1e-4
q_lyap = 1e-6
explicit_d = true
initial = "nominal"
"""


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_files(folder: Path, *, port: int, secure: bool = False, lockstep: bool = True, speed: float = 1e6,
                n_samples: int = 700, extra_server: str = "", extra_run: str = "", set_points: bool = False,
                noise: str = "[0.0, 0.0]", dashboard: str = "") -> tuple[Path, Path]:
    """``plant.toml`` and ``run.toml`` (and ``reference.csv``) in ``folder``."""
    from adaptive_ies.runtime.config import reference_to_csv

    url = f"opc.tcp://127.0.0.1:{port}/adaptive-ies/"
    folder.mkdir(parents=True, exist_ok=True)
    server_sec = client_sec = 'policy = "none"'
    if secure:
        server_sec = ('certificate = "certs/plant.der"\nprivate_key = "certs/plant.pem"\n'
                      'peer_certificates = ["certs/runtime.der"]\nuser = "operator"\n'
                      'password_env = "AIES_TEST_PLANT_PASSWORD"')
        client_sec = ('certificate = "certs/runtime.der"\nprivate_key = "certs/runtime.pem"\n'
                      'peer_certificates = ["certs/plant.der"]\nuser = "operator"\n'
                      'password_env = "AIES_TEST_RUN_PASSWORD"')
    plant = folder / "plant.toml"
    plant.write_text(PLANT_TABLES.format(n_samples=n_samples) + f"""
[server]
endpoint = "{url}"
period = 1.0
speed = {speed}
noise = {noise}
seed = 3
{extra_server}

[server.security]
{server_sec}
""", encoding="utf-8")
    ref = synthetic_experiment().reference(501, 2).truncate(n_samples)
    model = ghx_model()
    reference_to_csv(folder / "reference.csv", ref, model.state_names, model.input_names)
    reference = 'x_ref = [0.4, 150.0]\nu_ref = [0.5, 0.5]' if set_points else 'csv = "reference.csv"'
    run = folder / "run.toml"
    run.write_text(f"""
[run]
scenario = "plant.toml"
period = 1.0
speed = {speed}
lockstep = {'true' if lockstep else 'false'}

[endpoint]
url = "{url}"

[endpoint.security]
{client_sec}

[reference]
{reference}

[limits]
state_lower = [-5.0, -500.0]
state_upper = [5.0, 1500.0]

[files]
log = "out/run.jsonl"
checkpoint = "out/run.checkpoint.json"

[dashboard]
address = "{dashboard}"
{extra_run}
""", encoding="utf-8")
    return plant, run


def tick_records(records: list[dict]) -> list[dict]:
    """The tick records of a log (not the events)."""
    return [r for r in records if "event" not in r]


class ServerThread:
    """A :class:`~adaptive_ies.runtime.plant.PlantServer` in a thread with its own event loop."""

    def __init__(self, plant_file: Path, *, lockstep: bool = True, insecure: bool = True):
        import asyncio
        import threading

        from adaptive_ies.runtime.config import load_plant_config
        from adaptive_ies.runtime.plant import PlantServer

        self.server = PlantServer(load_plant_config(plant_file, insecure=insecure), lockstep=lockstep)
        self._loop = asyncio.new_event_loop()
        self._stop = None
        started = threading.Event()
        self.error: BaseException | None = None

        async def main() -> None:
            self._stop = asyncio.Event()
            try:
                await self.server.start()
            except BaseException as exc:  # reported to the test below
                self.error = exc
                started.set()
                return
            started.set()
            ticking = None if lockstep else asyncio.ensure_future(self.server.run())  # free running: its timer
            await self._stop.wait()
            if ticking is not None:
                ticking.cancel()
            await self.server.stop()

        self._thread = threading.Thread(target=self._loop.run_until_complete, args=(main(),), daemon=True)
        self._thread.start()
        if not started.wait(60):
            raise TimeoutError("the plant server did not start within 60 s")
        if self.error is not None:
            raise self.error

    def stop(self) -> None:
        """Stop the server and its thread."""
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30)

    def __enter__(self) -> "ServerThread":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
