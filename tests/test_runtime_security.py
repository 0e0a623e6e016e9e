"""Security: Basic256Sha256 SignAndEncrypt, certificates and user/password at both ends; every
refused client leaves the plant unchanged; no security only with --insecure on loopback."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from asyncua import Client, ua  # noqa: E402
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256  # noqa: E402

from adaptive_ies.exceptions import ScenarioError  # noqa: E402
from adaptive_ies.runtime.adapter import RUNTIME_URI  # noqa: E402
from adaptive_ies.runtime.config import load_plant_config, load_run_config  # noqa: E402
from adaptive_ies.runtime.loop import Runtime  # noqa: E402
from adaptive_ies.runtime.security import make_pair, make_test_bed_certificates  # noqa: E402

from runtime_helpers import ServerThread, free_port, tick_records, write_files  # noqa: E402

PASSWORD = "correct horse battery staple"


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("secure")
    port = free_port()
    plant_file, run_file = write_files(folder, port=port, secure=True, n_samples=50)
    make_test_bed_certificates(folder / "certs")
    make_pair(folder / "intruder", "intruder", RUNTIME_URI)  # a valid certificate the plant does not trust
    mp = pytest.MonkeyPatch()
    mp.setenv("AIES_TEST_PLANT_PASSWORD", PASSWORD)
    mp.setenv("AIES_TEST_RUN_PASSWORD", PASSWORD)
    with ServerThread(plant_file, insecure=False) as srv:
        yield {"folder": folder, "url": f"opc.tcp://127.0.0.1:{port}/adaptive-ies/", "server": srv.server,
               "plant": plant_file, "run": run_file}
    mp.undo()


def _snapshot(server):
    sim = server.sim
    cmd = [server._server.read_attribute_value(nid).Value.Value for nid in server._cmd_ids]
    return sim.tick, sim.x.copy(), cmd, server.writes


async def _attack(url, *, cert=None, key=None, server_cert=None, user=None, password=None):
    """Connect as told and try to write a command and advance the plant; the exception if refused."""
    client = Client(url, timeout=15)
    client.application_uri = RUNTIME_URI
    if user is not None:
        client.set_user(user)
        client.set_password(password)
    try:
        if cert is not None:
            await client.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key), server_certificate=str(server_cert),
                                      mode=ua.MessageSecurityMode.SignAndEncrypt)
        await client.connect()
        cmd = await client.nodes.root.get_child("0:Objects/2:Plant/2:PV006_cmd")
        tick = await client.nodes.root.get_child("0:Objects/2:Plant/2:Tick")
        await cmd.write_value(ua.DataValue(ua.Variant(0.123, ua.VariantType.Double)))
        await tick.write_value(ua.DataValue(ua.Variant(1, ua.VariantType.Int64)))
    except Exception as exc:  # the refusal this test wants to see
        return exc
    finally:
        try:
            await client.disconnect()
        except Exception:
            pass
    return None


async def _plaintext_login(url):
    """A hand-rolled no-security client: a None channel (the one asyncua opens for endpoint discovery),
    a session, the right user name and password in plain text, then a write of the tick counter."""
    client = Client(url, timeout=15)
    try:
        await client.connect_socket()
        await client.send_hello()
        await client.open_secure_channel()
        params = ua.CreateSessionParameters()
        params.ClientNonce, params.EndpointUrl, params.SessionName = b"0" * 32, url, "plain"
        params.RequestedSessionTimeout, params.MaxResponseMessageSize = 60000, 0
        params.ClientDescription = ua.ApplicationDescription(ApplicationUri="urn:plain",
                                                             ApplicationType=ua.ApplicationType.Client)
        await client.uaclient.create_session(params)
        token = ua.UserNameIdentityToken(PolicyId="username", UserName="operator", Password=PASSWORD.encode())
        await client.uaclient.activate_session(ua.ActivateSessionParameters(UserIdentityToken=token))
        tick = await client.nodes.root.get_child("0:Objects/2:Plant/2:Tick")
        await tick.write_value(ua.DataValue(ua.Variant(1, ua.VariantType.Int64)))
    except Exception as exc:  # the refusal this test wants to see
        return exc
    finally:
        try:
            client.disconnect_socket()
        except Exception:
            pass
    return None


EXPECTED = {"unauthenticated": "BadIdentityTokenRejected", "wrong password": "BadUserAccessDenied",
            "untrusted certificate": "BadCertificateUntrusted", "no security": "No matching endpoints",
            "plain-text login on a no-security channel": "BadUserAccessDenied"}


@pytest.mark.parametrize("case", list(EXPECTED))
def test_refused_clients_leave_the_plant_unchanged(bed, case):
    certs, intruder = bed["folder"] / "certs", bed["folder"] / "intruder"
    good = {"cert": certs / "runtime.der", "key": certs / "runtime.pem", "server_cert": certs / "plant.der"}
    kwargs = {
        "unauthenticated": dict(good),
        "wrong password": dict(good, user="operator", password="not the password"),
        "untrusted certificate": dict(cert=intruder / "intruder.der", key=intruder / "intruder.pem",
                                      server_cert=certs / "plant.der", user="operator", password=PASSWORD),
        "no security": dict(user="operator", password=PASSWORD),
    }.get(case, {})
    before = _snapshot(bed["server"])
    if case.startswith("plain-text"):
        refused = asyncio.run(_plaintext_login(bed["url"]))
    else:
        refused = asyncio.run(_attack(bed["url"], **kwargs))
    assert refused is not None, f"{case}: the plant accepted the client"
    assert EXPECTED[case] in f"{type(refused).__name__} {refused}"
    after = _snapshot(bed["server"])
    assert after[0] == before[0] and np.array_equal(after[1], before[1]) and after[2] == before[2]
    assert after[3] == before[3]  # not one write of the tick counter reached the plant


def test_the_runtime_runs_over_basic256sha256_with_certificates_and_password(bed):
    before = bed["server"].sim.tick
    ok = asyncio.run(_attack(bed["url"], cert=bed["folder"] / "certs" / "runtime.der",
                             key=bed["folder"] / "certs" / "runtime.pem",
                             server_cert=bed["folder"] / "certs" / "plant.der", user="operator", password=PASSWORD))
    # the same client with the right material is let in (a positive control for the refusals above)
    assert ok is None and bed["server"].sim.tick == before + (1 if before == 0 else 0)
    cfg = load_run_config(bed["run"])
    assert cfg.security.secure and cfg.security.policy == "Basic256Sha256_SignAndEncrypt"
    rt = Runtime(cfg)
    rt.tick = bed["server"].sim.tick
    asyncio.run(rt.run(rt.tick + 5.0, resume=False))
    recs = tick_records([r for r in rt.history])
    assert len(recs) == 6 and all(r["watchdog"]["connected"] and not r["refused"] for r in recs)


def test_no_security_needs_insecure_and_loopback(tmp_path):
    plant_file, run_file = write_files(tmp_path, port=free_port())
    with pytest.raises(ScenarioError, match="--insecure"):
        load_plant_config(plant_file)
    with pytest.raises(ScenarioError, match="--insecure"):
        load_run_config(run_file)
    with pytest.raises(ScenarioError, match="loopback"):
        load_plant_config(plant_file, endpoint="opc.tcp://10.1.2.3:4840/", insecure=True)
    text = run_file.read_text(encoding="utf-8").replace('policy = "none"', 'policy = "none"\npassword = "secret"')
    run_file.write_text(text, encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "adaptive_ies", "run", str(run_file), "--insecure"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "never written in the file" in lines[0]
