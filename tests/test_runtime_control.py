"""The operator's OPC UA method: ``SetMode`` on the runtime's own server, secured, logged, bumpless."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from asyncua import Client, ua  # noqa: E402
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256  # noqa: E402

from adaptive_ies.exceptions import ScenarioError  # noqa: E402
from adaptive_ies.models.actuators import ghx_actuators  # noqa: E402
from adaptive_ies.runtime.config import Security, load_plant_config, load_run_config  # noqa: E402
from adaptive_ies.runtime.control import CONTROL_NAMESPACE, ControlServer  # noqa: E402
from adaptive_ies.runtime.journal import read_log  # noqa: E402
from adaptive_ies.runtime.loop import Runtime  # noqa: E402
from adaptive_ies.runtime.plant import PlantServer  # noqa: E402
from adaptive_ies.runtime.security import OPERATOR_URI, make_pair, make_test_bed_certificates  # noqa: E402

from runtime_helpers import free_port, tick_records, write_files  # noqa: E402

PASSWORD = "operator's secret"
RATE = ghx_actuators().rate


async def _operator(url, certs, *, password=PASSWORD, secure=True, own=None):
    """A connected operator client with the certificate in ``own`` (``certs``) (the caller disconnects it)."""
    own = certs if own is None else own
    client = Client(url, timeout=15)
    client.application_uri = OPERATOR_URI
    if secure:
        client.set_user("operator")
        client.set_password(password)
        await client.set_security(SecurityPolicyBasic256Sha256, str(own / "operator.der"), str(own / "operator.pem"),
                                  server_certificate=str(certs / "runtime.der"),
                                  mode=ua.MessageSecurityMode.SignAndEncrypt)
    await client.connect()
    return client


async def _set_mode(client, *args):
    idx = await client.get_namespace_index(CONTROL_NAMESPACE)
    obj = await client.nodes.objects.get_child(f"{idx}:Runtime")
    return await obj.call_method(f"{idx}:SetMode", *args)


async def _read_mode(client):
    idx = await client.get_namespace_index(CONTROL_NAMESPACE)
    return await (await client.nodes.objects.get_child([f"{idx}:Runtime", f"{idx}:Mode"])).read_value()


def test_set_mode_over_opc_ua_is_secured_logged_refuses_bad_names_and_stays_bumpless(tmp_path, monkeypatch):
    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=120)
    certs = tmp_path / "certs"
    make_test_bed_certificates(certs)  # the runtime's pair serves; the operator's calls
    make_pair(tmp_path / "intruder", "operator", OPERATOR_URI)  # a valid certificate the runtime does not trust
    monkeypatch.setenv("AIES_TEST_CONTROL_PASSWORD", PASSWORD)
    url = f"opc.tcp://127.0.0.1:{free_port()}/adaptive-ies/runtime/"
    # the plant link without security (not what this test is about), the operator's method secured
    cfg = dataclasses.replace(load_run_config(run_file, insecure=True), control_endpoint=url, control_security=Security(
        certificate=certs / "runtime.der", private_key=certs / "runtime.pem",
        peer_certificates=(certs / "operator.der",), user="operator", password_env="AIES_TEST_CONTROL_PASSWORD"))
    manual = [0.2, 0.3]
    seen: dict = {"refused": []}

    async def main():
        plant = PlantServer(load_plant_config(plant_file, insecure=True), lockstep=True)
        await plant.start()
        rt = Runtime(cfg)
        control = ControlServer(rt)
        await control.start()

        async def on_tick(rt, rec):
            await control.publish()
            k = rec["tick"]
            if k == 10:  # refused before any session: no security, a wrong password, an untrusted certificate
                for how in ("insecure", "password", "certificate"):
                    try:
                        if how == "certificate":
                            c = await _operator(url, certs, own=tmp_path / "intruder")
                        else:
                            c = await _operator(url, certs, password="guess", secure=how != "insecure")
                        await _set_mode(c, "manual")
                        await c.disconnect()
                    except Exception as exc:  # noqa: BLE001 - each refusal's kind is recorded below
                        seen["refused"].append(str(exc))
                seen["mode_10"] = rt.mode
                seen["client"] = await _operator(url, certs)
            if k == 20:
                seen["answer"] = await _set_mode(seen["client"], "manual", manual)
            if k == 30:
                seen["mode_30"] = await _read_mode(seen["client"])
                with pytest.raises(ua.UaStatusCodeError) as err:
                    await _set_mode(seen["client"], "Auto!")
                seen["bad"] = err.value.code
            if k == 31:
                seen["mode_31"] = (rt.mode, await _read_mode(seen["client"]))
            if k == 40:
                await _set_mode(seen["client"], "auto")
            if k == 45:
                seen["mode_45"] = await _read_mode(seen["client"])
                await seen["client"].disconnect()

        try:
            await rt.run(60.0, on_tick=on_tick)
        finally:
            await control.stop()
            await plant.stop()

    asyncio.run(main())
    insecure, password, certificate = seen["refused"]
    assert "BadUserAccessDenied" in password and "BadCertificateUntrusted" in certificate
    assert "No matching endpoints" in insecure
    assert seen["mode_10"] == "auto"
    assert seen["answer"] == "manual" and seen["mode_30"] == "manual"
    assert seen["bad"] == ua.StatusCodes.BadInvalidArgument and seen["mode_31"] == ("manual", "manual")
    assert seen["mode_45"] == "auto"
    records = read_log(tmp_path / "out" / "run.jsonl")
    recs = {r["tick"]: r for r in tick_records(records)}
    assert all(recs[k]["source"] == "manual" and recs[k]["u_cmd"] == manual for k in range(21, 41))
    modes = [(r["old"], r["new"], r["by"]) for r in records if r.get("event") == "mode"]
    assert modes == [("auto", "manual", "opcua:operator"), ("manual", "auto", "opcua:operator")]
    refused = [r for r in records if r.get("event") == "refused_write"]
    assert len(refused) == 1 and refused[0]["path"] == "opcua:SetMode" and "Auto!" in refused[0]["reason"]
    # the switch back to auto is bumpless: the first automatic command moves by at most the rate limit
    assert recs[41]["source"] == "auto"
    assert np.all(np.abs(np.array(recs[41]["u_cmd"]) - manual) <= RATE * 1.0 + 1e-12)


def test_the_control_server_needs_insecure_on_loopback_for_no_security(tmp_path):
    _, run_file = write_files(tmp_path, port=free_port(), secure=True, n_samples=50)
    text = run_file.read_text(encoding="utf-8")
    for endpoint, insecure, message in (
            ("opc.tcp://127.0.0.1:48401/", False, r"control\.security\.policy: 'none' \(no security\) needs --insecure"),
            ("opc.tcp://10.0.0.5:48401/", True, r"control\.security\.policy: no security is allowed on loopback addresses only")):
        run_file.write_text(text + f'\n[control]\nendpoint = "{endpoint}"\n\n[control.security]\npolicy = "none"\n',
                            encoding="utf-8")
        with pytest.raises(ScenarioError, match=message):
            load_run_config(run_file, insecure=insecure)
    run_file.write_text(text + '\n[control]\nendpoint = "opc.tcp://127.0.0.1:48401/"\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"control\.security\.certificate"):
        load_run_config(run_file)


def test_run_runtime_serves_set_mode_after_the_first_tick_anonymous_only_with_insecure(tmp_path):
    from adaptive_ies.runtime.loop import run_runtime

    plant_file, run_file = write_files(tmp_path, port=free_port(), n_samples=50)
    url = f"opc.tcp://127.0.0.1:{free_port()}/adaptive-ies/runtime/"
    run_file.write_text(run_file.read_text(encoding="utf-8") + f'\n[control]\nendpoint = "{url}"\n', encoding="utf-8")
    cfg = load_run_config(run_file, insecure=True)
    assert not cfg.control_security.secure
    rt = Runtime(cfg)
    announced = []

    async def operator():
        for _ in range(200):  # the server starts after the first tick
            try:
                client = await _operator(url, None, secure=False)
                break
            except Exception:  # noqa: BLE001 - not listening yet
                await asyncio.sleep(0.05)
        try:
            await _set_mode(client, "nominal")
            for _ in range(200):
                if await _read_mode(client) == "nominal":
                    break
                await asyncio.sleep(0.02)
        finally:
            await client.disconnect()
            rt.stop()

    async def main():
        plant = PlantServer(load_plant_config(plant_file, insecure=True), lockstep=True)
        await plant.start()
        try:
            task = asyncio.ensure_future(operator())
            await asyncio.wait_for(run_runtime(cfg, None, runtime=rt,
                                               announce=lambda what, where: announced.append(what)), 120)
            await task
        finally:
            await plant.stop()

    asyncio.run(main())
    # the first tick is announced before the services start after it
    assert announced == ["first tick", "SetMode"] and rt.mode == "nominal"
    records = read_log(tmp_path / "out" / "run.jsonl")
    assert [(r["old"], r["new"], r["by"]) for r in records if r.get("event") == "mode"] == [("auto", "nominal", "opcua")]
    first_nominal = min(r["tick"] for r in tick_records(records) if r["mode"] == "nominal")
    assert first_nominal > 0
