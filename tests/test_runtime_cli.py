"""The runtime's commands: bad input is one line on stderr and exit status 2; the shipped example
files parse; `adaptive-ies certs` writes a usable pair."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("asyncua", reason="the runtime tests need the [plant] extra: pip install 'adaptive-ies[plant]'")

from cryptography import x509  # noqa: E402

from adaptive_ies.runtime.adapter import RUNTIME_URI  # noqa: E402
from adaptive_ies.runtime.config import is_loopback, load_plant_config, load_run_config  # noqa: E402
from adaptive_ies.runtime.plant import SERVER_URI  # noqa: E402

from runtime_helpers import free_port, write_files  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "adaptive_ies", *args], capture_output=True, text=True, timeout=120)


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    from adaptive_ies.cli import main

    plant_file, run_file = write_files(tmp_path, port=free_port())
    bad_key = tmp_path / "bad.toml"
    bad_key.write_text(plant_file.read_text(encoding="utf-8").replace("seed = 3", "seed = 3\nspeeed = 2"),
                       encoding="utf-8")
    bad_sync = tmp_path / "bad_sync.toml"
    bad_sync.write_text(run_file.read_text(encoding="utf-8").replace(
        'checkpoint = "out/run.checkpoint.json"', 'checkpoint = "out/run.checkpoint.json"\nsync = "never"'),
        encoding="utf-8")
    cases = [
        (("run", str(tmp_path / "missing.toml"), "--insecure"), "no such file"),
        (("run", str(bad_sync), "--insecure"), "files.sync: expected 'overlapped' or 'before_command'"),
        (("run", str(run_file), "--insecure", "--standby", "--fresh"), "--standby"),
        (("plant", "serve", str(bad_key), "--insecure"), "server.speeed: unknown key"),
        (("plant", "serve", str(plant_file), "--insecure", "--speed", "0"), "--speed"),
        (("run", str(run_file), "--insecure", "--duration", "-1"), "--duration"),
        (("run", str(run_file)), "needs --insecure"),
        (("certs", "--out", str(tmp_path / "c"), "--days", "0"), "--days"),
    ]
    for args, text in cases:
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse refuses a flag's value through the parser's exit
            code = exc.code
        lines = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and text in lines[0], (args, lines)


def test_the_shipped_example_pair_parses_secure_on_loopback(monkeypatch):
    plant = load_plant_config(ROOT / "examples" / "live" / "plant.toml")
    run = load_run_config(ROOT / "examples" / "live" / "run.toml")
    assert plant.security.secure and run.security.secure and plant.endpoint == run.endpoint
    assert is_loopback(run.endpoint) and run.dashboard.startswith("127.0.0.1:")
    assert plant.security.password_env == run.security.password_env == "ADAPTIVE_IES_PLANT_PASSWORD"
    assert run.scenario.controller.adaptive and run.set_points is not None


def test_certs_writes_a_pair_per_end_with_the_application_uris(tmp_path):
    done = _cli("certs", "--out", str(tmp_path))  # the console entry, in its own process
    assert done.returncode == 0, done.stderr
    for name, uri in (("plant", SERVER_URI), ("runtime", RUNTIME_URI)):
        cert = x509.load_der_x509_certificate((tmp_path / f"{name}.der").read_bytes())
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert uri in san.get_values_for_type(x509.UniformResourceIdentifier)
        assert (tmp_path / f"{name}.pem").stat().st_mode & 0o077 == 0
