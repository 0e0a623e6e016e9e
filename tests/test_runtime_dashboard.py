"""The dashboard in a real headless browser (Debian's chromium driven by Playwright): it reports
"live", a plotted value changes as the plant moves, and the mode is switched from the page."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
_missing = []
try:
    import asyncua  # noqa: F401
except ImportError:
    _missing.append("pip install 'adaptive-ies[plant]'")
try:
    from playwright.sync_api import sync_playwright
except ImportError:
    _missing.append("pip install playwright")
if not os.path.exists(CHROMIUM):
    _missing.append("apt-get install chromium")
if _missing and os.environ.get("CI") != "true":
    pytest.skip("the dashboard test needs a browser: " + "; ".join(_missing) + " (never `playwright install`: "
                "it uses Debian's chromium)", allow_module_level=True)

from adaptive_ies.runtime.journal import read_log  # noqa: E402

from runtime_helpers import ServerThread, free_port, write_files  # noqa: E402

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TOKEN = "dashboard-test-token"


def _post(url, body, token=None):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json",
                                          **({"Authorization": f"Bearer {token}"} if token else {})})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_the_page_is_live_plots_the_plant_and_switches_the_mode(tmp_path):
    if _missing:  # in CI (.ci/run installs them) a missing browser is a failure, not a skip
        pytest.fail("the dashboard test needs: " + "; ".join(_missing))
    dash_port = free_port()
    plant_file, run_file = write_files(tmp_path, port=free_port(), lockstep=False, speed=20.0, n_samples=3000,
                                       dashboard=f"127.0.0.1:{dash_port}",
                                       extra_run='token_env = "AIES_TEST_DASHBOARD_TOKEN"')
    env = {**os.environ, "AIES_TEST_DASHBOARD_TOKEN": TOKEN}
    base = f"http://127.0.0.1:{dash_port}"
    with ServerThread(plant_file, lockstep=False):
        proc = subprocess.Popen([sys.executable, "-m", "adaptive_ies", "run", str(run_file), "--insecure",
                                 "--duration", "2000"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                try:
                    urllib.request.urlopen(base + "/api/state", timeout=2).read()
                    break
                except OSError:
                    assert proc.poll() is None, proc.stderr.read().decode()
                    time.sleep(0.2)
            # writes need the token
            assert _post(base + "/api/mode", {"mode": "nominal"}) == 401
            assert _post(base + "/api/mode", {"mode": "nominal"}, token="wrong") == 401
            # a run that follows a reference CSV has no set points to change: a clear refusal
            assert _post(base + "/api/set_points", {"x_ref": [0.4, 150.0], "u_ref": [0.6, 0.7]}, token=TOKEN) == 400
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                page = browser.new_page()
                page.goto(base + "/")
                page.wait_for_function("document.getElementById('health').textContent === 'live'", timeout=30000)
                canvas = page.locator("#state-1")  # Q_ghx
                page.wait_for_function("Number(document.getElementById('state-1').dataset.points || 0) > 5")
                first = float(canvas.get_attribute("data-last"))
                page.wait_for_function(f"document.getElementById('state-1').dataset.last !== '{first!r}' && "
                                       f"Number(document.getElementById('state-1').dataset.last) !== {first!r}",
                                       timeout=20000)
                second = float(canvas.get_attribute("data-last"))
                assert second != first
                page.fill("#token", TOKEN)
                page.fill("#manual", "0.3, 0.4")
                page.click("#mode-manual")
                page.wait_for_function("document.getElementById('mode').textContent === 'manual'", timeout=20000)
                assert page.text_content("#reply") == "sent"
                page.click("#mode-auto")
                page.wait_for_function("document.getElementById('mode').textContent === 'auto'", timeout=20000)
                browser.close()
        finally:
            proc.terminate()
            proc.wait(30)
    records = read_log(tmp_path / "out" / "run.jsonl")
    modes = [(r["new"], r["by"]) for r in records if r.get("event") == "mode"]
    assert modes == [("manual", "dashboard"), ("auto", "dashboard")]
    manual = [r for r in records if r.get("source") == "manual"]
    assert manual and all(r["u_cmd"] == [0.3, 0.4] for r in manual)
    refused = [r for r in records if r.get("event") == "refused_write"]
    assert len(refused) == 2
