"""Modes, bumpless transfer, the watchdog and reconnection, against a real OPC UA plant server."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from adaptive_ies.models.actuators import ghx_actuators  # noqa: E402
from adaptive_ies.runtime.config import load_plant_config, load_run_config, read_reference_csv  # noqa: E402
from adaptive_ies.runtime.journal import read_log  # noqa: E402
from oracle import GHX_A, GHX_B, lqr_gain  # noqa: E402
from adaptive_ies.runtime.loop import Runtime  # noqa: E402
from adaptive_ies.runtime.plant import PlantServer  # noqa: E402

from runtime_helpers import free_port, tick_records, write_files  # noqa: E402

RATE = ghx_actuators().rate  # the GHX actuators' rate limits [unit/s], the run file's default input_rate


async def _run(plant_file, run_file, duration, on_tick=None):
    server = PlantServer(load_plant_config(plant_file, insecure=True), lockstep=True)
    await server.start()
    holder = {"server": server}
    rt = Runtime(load_run_config(run_file, insecure=True))
    try:
        await rt.run(duration, on_tick=None if on_tick is None else (lambda r, rec: on_tick(r, rec, holder)))
    finally:
        if holder["server"] is not None:
            await holder["server"].stop()
    return rt


def test_manual_freezes_adaptation_and_the_switch_back_to_auto_is_bumpless(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=301)
    manual = np.array([0.2, 0.3])

    def on_tick(rt, rec, holder):
        if rec["tick"] == 100:
            rt.request_mode("manual", manual, who="test")
        if rec["tick"] == 130:
            rt.request_mode("auto", who="test")

    asyncio.run(_run(plant_file, run_file, 200.0, on_tick))
    records = read_log(tmp_path / "out" / "run.jsonl")
    recs = {r["tick"]: r for r in tick_records(records)}
    assert all(recs[k]["source"] == "manual" and recs[k]["u_cmd"] == manual.tolist() for k in range(101, 131))
    # the plant applied the operator's inputs (through its own rate limits)
    np.testing.assert_allclose(recs[130]["u_applied"], manual, atol=1e-12)
    # adaptation frozen in manual, running in auto
    theta = {k: np.array(recs[k]["theta"]) for k in recs}
    assert all(np.array_equal(theta[k], theta[101]) for k in range(101, 131))
    assert not np.array_equal(theta[90], theta[100]) and not np.array_equal(theta[140], theta[131])
    # bumpless: the first automatic command moves by at most the rate limit in one period ...
    first = np.array(recs[131]["u_cmd"])
    assert recs[131]["source"] == "auto"
    assert np.all(np.abs(first - manual) <= RATE * 1.0 + 1e-12)
    # ... although the adaptive law's own command is further away than that
    assert np.any(np.abs(np.array(recs[131]["u_auto"]) - manual) > RATE * 1.0)
    # and the gap closes: later the command is the adaptive law's
    assert recs[200]["u_cmd"] == recs[200]["u_auto"]
    modes = [(r["old"], r["new"]) for r in records if r.get("event") == "mode"]
    assert modes == [("auto", "manual"), ("manual", "auto")]


def test_the_watchdog_holds_then_takes_the_safe_action_and_bad_values_are_refused(tmp_path):
    inject = """
[[server.inject]]
t = 50.0
state = 0
value = "bad"
periods = 6

[[server.inject]]
t = 80.0
state = 0
value = "nan"

[[server.inject]]
t = 90.0
state = 1
value = "inf"

[[server.inject]]
t = 100.0
state = 1
value = 1e6
"""
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=201, extra_server=inject)
    rt = asyncio.run(_run(plant_file, run_file, 120.0))
    records = read_log(tmp_path / "out" / "run.jsonl")
    recs = {r["tick"]: r for r in tick_records(records)}
    last_good = recs[49]
    for k in (50, 51, 52):  # hold_periods = 3: the last command, held
        assert recs[k]["source"] == "hold" and recs[k]["u_cmd"] == last_good["u_cmd"]
        assert recs[k]["refused"] == {"m_dot_bypass": "bad status"}
    # then the safe action: the nominal law on the last good state, reached at the rate limit
    K = lqr_gain(GHX_A, GHX_B)  # spec 4.1's gain from scipy, not the package's design
    ref = read_reference_csv(tmp_path / "reference.csv", 2, 2)
    prev = np.array(last_good["u_cmd"])
    for k in (53, 54, 55):
        assert recs[k]["source"] == "safe"
        expect = -K @ (np.array(last_good["x"]) - ref.x_ref[k]) + ref.u_ref[k]
        np.testing.assert_allclose(recs[k]["u_nominal"], expect, rtol=1e-9, atol=1e-9)
        cmd = np.array(recs[k]["u_cmd"])
        assert np.all(np.abs(cmd - prev) <= RATE + 1e-9)
        prev = cmd
    # adaptation frozen while the measurements are bad
    assert all(recs[k]["theta"] == recs[50]["theta"] for k in range(50, 57))
    assert recs[57]["source"] == "auto" and recs[57]["theta"] != recs[56]["theta"]
    assert recs[80]["refused"] == {"m_dot_bypass": "not finite"} and recs[80]["x"][0] is None
    assert recs[90]["refused"] == {"Q_ghx": "not finite"}
    assert recs[100]["refused"] == {"Q_ghx": "out of range"}
    assert rt.ctl.faults["nonfinite"] == 2 and rt.ctl.faults["out_of_range"] == 1 and rt.ctl.faults["missing"] == 6
    actions = [r["action"] for r in records if r.get("event") == "watchdog"]
    assert actions[:3] == ["hold", "safe", "recovered"]


def test_a_lost_server_is_reconnected_with_back_off_and_the_run_resumes(tmp_path):
    extra = 'state_file = "out/plant_state.json"'
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=201, extra_server=extra,
                                       extra_run="[watchdog]\nreconnect_min = 0.05\nreconnect_max = 0.4\n")

    async def on_tick(rt, rec, holder):
        k = rec["tick"]
        if k == 60:  # the plant server goes away for ten periods
            await holder["server"].stop()
            holder["server"] = None
        elif 60 < k < 70:
            await asyncio.sleep(0.1)
        elif k == 70:
            server = PlantServer(load_plant_config(plant_file, insecure=True), lockstep=True)
            await server.start()
            holder["server"] = server
            for _ in range(200):  # the runtime's back-off brings it back within a few tenths of a second
                if rt.io.connected:
                    break
                await asyncio.sleep(0.05)

    rt = asyncio.run(_run(plant_file, run_file, 150.0, on_tick))
    records = read_log(tmp_path / "out" / "run.jsonl")
    ticks = tick_records(records)
    assert [r["tick"] for r in ticks] == list(range(151))
    recs = {r["tick"]: r for r in ticks}
    kinds = [r["event"] for r in records if "event" in r]
    assert "connection_lost" in kinds and "reconnect_failed" in kinds and kinds.count("connected") >= 2
    retry = [r["retry_in"] for r in records if r.get("event") == "reconnect_failed"]
    assert retry[0] == 0.05 and max(retry) == 0.4 and retry == sorted(retry)
    assert recs[62]["source"] == "hold" and recs[66]["source"] == "safe"
    assert not recs[66]["watchdog"]["connected"]
    resent = [r for r in records if r.get("event") == "resent"]
    assert len(resent) == 1 and resent[0]["periods"] == resent[0]["tick"] - 61
    assert all(recs[k]["source"] == "auto" and not recs[k]["refused"] for k in range(80, 151))
    assert all(recs[k]["plant_time"] == k for k in range(80, 151))
    # the plant, restarted from its state file, went on where it stopped: one advance per tick written
    assert rt.tick == 151


def test_the_supervisor_hands_over_to_the_nominal_gains_and_a_resumed_run_keeps_it_so(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=101,
                                       extra_run="[supervisor]\nmax_error = [0.05, 5.0]\n")
    rt = asyncio.run(_run(plant_file, run_file, 60.0))
    records = read_log(tmp_path / "out" / "run.jsonl")
    trips = [r for r in records if r.get("event") == "supervisor"]
    assert len(trips) == 1 and "tracking error" in trips[0]["reason"]
    recs = {r["tick"]: r for r in tick_records(records)}
    k = trips[0]["tick"]
    assert not recs[k - 1]["supervisor"]["tripped"] and recs[k]["supervisor"]["tripped"]
    # from the trip on: the nominal gains, adaptation frozen
    nominal = rt.ctl._theta_nominal
    assert all(np.array_equal(recs[j]["theta"], nominal) and recs[j]["frozen"] for j in range(k, 61))
    # a run resumed from the checkpoint keeps the supervisor's hand-over
    again = Runtime(load_run_config(run_file, insecure=True))
    again.load_checkpoint(rt.checkpoint_dict())
    assert again.ctl.supervisor.tripped and again.ctl.frozen
    assert np.array_equal(again.ctl.theta.reshape(-1), nominal)


def test_set_points_changed_while_running_are_followed_and_logged(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=101, set_points=True)
    new_x, new_u = [0.3, 200.0], [0.7486, 0.7132]

    def on_tick(rt, rec, holder):
        if rec["tick"] == 20:
            rt.request_set_points(new_x, new_u, who="test")

    asyncio.run(_run(plant_file, run_file, 40.0, on_tick))
    records = read_log(tmp_path / "out" / "run.jsonl")
    recs = {r["tick"]: r for r in tick_records(records)}
    assert recs[20]["x_ref"] == [0.4, 150.0] and recs[21]["x_ref"] == new_x
    K = lqr_gain(GHX_A, GHX_B)  # spec 4.1's gain from scipy, not the package's design
    x = np.array(recs[21]["x"])
    np.testing.assert_allclose(recs[21]["u_nominal"], -K @ (x - np.array(new_x)) + np.array(new_u), rtol=1e-9,
                               atol=1e-9)
    (ev,) = [r for r in records if r.get("event") == "set_points"]
    assert ev["x_ref"] == new_x and ev["by"] == "test"
