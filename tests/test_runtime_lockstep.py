"""A lockstep run through a real OPC UA server equals simulate_sampled on the same plant,
controller and reference (states to 1e-9)."""

from __future__ import annotations

import asyncio
import tomllib

import numpy as np
import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from adaptive_ies.online.sampled import simulate_sampled  # noqa: E402
from adaptive_ies.runtime.config import load_plant_config, load_run_config  # noqa: E402
from adaptive_ies.runtime.journal import read_log  # noqa: E402
from adaptive_ies.runtime.loop import Runtime  # noqa: E402
from adaptive_ies.runtime.plant import PlantServer  # noqa: E402
from adaptive_ies.studies.scenario import parse_scenario  # noqa: E402

from runtime_helpers import free_port, tick_records, write_files  # noqa: E402

DURATION = 600.0


async def _lockstep_run(plant_file, run_file, duration):
    server = PlantServer(load_plant_config(plant_file, insecure=True), lockstep=True)
    await server.start()
    try:
        rt = Runtime(load_run_config(run_file, insecure=True))
        await rt.run(duration)
    finally:
        await server.stop()
    return rt, server


def test_a_600_s_lockstep_run_over_opc_ua_equals_simulate_sampled(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=int(DURATION) + 1)
    rt, server = asyncio.run(_lockstep_run(plant_file, run_file, DURATION))
    recs = tick_records(read_log(tmp_path / "out" / "run.jsonl"))
    assert [r["tick"] for r in recs] == list(range(int(DURATION) + 1))
    # the independent computation: the batch sampled-data loop on the scenario's own objects
    doc = tomllib.loads(plant_file.read_text(encoding="utf-8"))
    doc.pop("server")
    sc = parse_scenario(doc, plant_file.parent)
    res = simulate_sampled([sc.plant], [sc.controller], sc.reference, actuators=sc.actuators)
    run = res.runs[0]
    assert run.t.size == len(recs)
    x = np.array([r["x"] for r in recs])
    x_r = np.array([r["x_r"] for r in recs])
    u_applied = np.array([r["u_applied"] for r in recs[1:]])
    np.testing.assert_allclose(x, run.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x_r, run.x_r, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([r["u_cmd"] for r in recs]), run.extra["u_cmd"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(u_applied, run.u[:-1], rtol=0, atol=1e-9)
    # the run moved: the plant left its start and the actuators were exercised
    assert np.ptp(x[:, 1]) > 10.0 and np.ptp(run.u[:, 1]) > 0.01
    assert server.sim.tick == int(DURATION) + 1
    assert all(r["source"] == "auto" and not r["refused"] for r in recs)
