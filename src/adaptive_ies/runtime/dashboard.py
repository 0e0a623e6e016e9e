"""The runtime's live page (aiohttp): states against the reference, commands and applied inputs
with their limits, the mode, the events, "live" / "stale", the tick's timing.

Reading is open (``GET /``, ``GET /api/state``); every write (``POST /api/mode``,
``POST /api/set_points``) needs ``Authorization: Bearer <token>``, the token of the run file's
``dashboard.token_env`` or ``token_file``; without a token configured the page is read-only. It
binds the address of the run file (127.0.0.1 by default).
"""

from __future__ import annotations

import hmac
import json
from typing import Any

from ..exceptions import ValidationError
from .journal import clean_json

__all__ = ["Dashboard", "PAGE"]


class Dashboard:
    """The live page of a :class:`~adaptive_ies.runtime.loop.Runtime`.

    Parameters
    ----------
    runtime : Runtime
        The runtime it shows and commands.
    address : str
        ``host:port`` to bind.
    token : str or None
        The write token (None: read-only).
    """

    def __init__(self, runtime: Any, address: str, token: str | None):
        self.runtime = runtime
        host, _, port = address.rpartition(":")
        self.host, self.port = host, int(port)
        self._token = token
        self._runner: Any = None

    async def start(self) -> None:
        """Bind and serve."""
        from aiohttp import web

        app = web.Application()
        app.router.add_get("/", self._page)
        app.router.add_get("/api/state", self._state)
        app.router.add_post("/api/mode", self._mode)
        app.router.add_post("/api/set_points", self._set_points)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()

    async def stop(self) -> None:
        """Stop serving."""
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    def state(self) -> dict[str, Any]:
        """What the page shows, as JSON-ready values."""
        rt = self.runtime
        cfg = rt.config
        hist = list(rt.history)
        last = hist[-1] if hist else None
        return clean_json({
            "health": rt.health(), "mode": rt.mode, "source": rt.source, "tick": rt.tick,
            "t": None if last is None else last["t"], "period": rt.T, "speed": cfg.speed,
            "state_names": list(rt.state_names), "input_names": list(rt.input_names),
            "limits": {"input_lower": cfg.input_lower, "input_upper": cfg.input_upper,
                       "state_lower": cfg.state_lower, "state_upper": cfg.state_upper},
            "timing": rt.jitter(), "writable": self._token is not None,
            "set_points": None if rt.set_points is None else [rt.set_points[0], rt.set_points[1]],
            "history": [{k: r.get(k) for k in ("t", "x", "x_ref", "x_r", "u_cmd", "u_applied", "source")} for r in hist],
            "events": list(rt.events)[-30:],
            "last": None if last is None else {k: last.get(k) for k in ("refused", "watchdog", "supervisor", "faults",
                                                                        "controller_mode", "timing")},
        })

    async def _page(self, request: Any) -> Any:
        from aiohttp import web

        return web.Response(text=PAGE, content_type="text/html")

    async def _state(self, request: Any) -> Any:
        from aiohttp import web

        return web.json_response(self.state(), dumps=lambda o: json.dumps(o, allow_nan=False))

    def _authorised(self, request: Any) -> str | None:
        """None when the request carries the token, else the reason it is refused."""
        if self._token is None:
            return "this dashboard is read-only (no token configured)"
        got = request.headers.get("Authorization", "")
        if not got.startswith("Bearer ") or not hmac.compare_digest(got[7:].encode(), self._token.encode()):
            return "a valid token is needed (Authorization: Bearer ...)"
        return None

    async def _write(self, request: Any, apply: Any) -> Any:
        from aiohttp import web

        reason = self._authorised(request)
        if reason is not None:
            self.runtime.event("refused_write", path=request.path, reason=reason)
            return web.json_response({"error": reason}, status=401 if self._token is not None else 403)
        try:
            body = await request.json()
            if not isinstance(body, dict):
                raise ValueError("expected a JSON object")
            apply(body)
        except (ValueError, TypeError, ValidationError) as exc:
            return web.json_response({"error": str(exc).splitlines()[0]}, status=400)
        return web.json_response({"ok": True})

    async def _mode(self, request: Any) -> Any:
        return await self._write(request, lambda b: self.runtime.request_mode(b.get("mode"), b.get("manual_u"),
                                                                              who="dashboard"))

    async def _set_points(self, request: Any) -> Any:
        return await self._write(request, lambda b: self.runtime.request_set_points(b.get("x_ref"), b.get("u_ref"),
                                                                                    who="dashboard"))


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>adaptive-ies runtime</title>
<style>
body{font-family:sans-serif;margin:1em;background:#fafafa}
#health{font-weight:bold;padding:2px 8px;border-radius:4px}
.live{background:#bfe8bf}.stale{background:#f3b9b9}
canvas{background:#fff;border:1px solid #ccc;margin:4px}
#events{font-family:monospace;font-size:12px;max-height:14em;overflow:auto;background:#fff;border:1px solid #ccc}
button{margin-right:4px}
</style></head><body>
<h2>adaptive-ies runtime</h2>
<p>Connection: <span id="health" class="stale">stale</span> &middot; mode: <b id="mode">-</b>
 (source <span id="source">-</span>) &middot; t = <span id="t">-</span> s &middot; tick <span id="tick">-</span>
 &middot; lateness p50/p99 <span id="jitter">-</span> ms, missed <span id="missed">-</span></p>
<p>Token: <input id="token" type="password" size="24">
<button id="mode-auto" onclick="setMode('auto')">auto</button>
<button id="mode-nominal" onclick="setMode('nominal')">nominal</button>
<button id="mode-manual" onclick="setMode('manual')">manual</button>
manual inputs: <input id="manual" size="16" placeholder="u1, u2"> <span id="reply"></span></p>
<p id="setpoints">Set points x_ref: <input id="sp-x" size="18" placeholder="x1, x2"> u_ref:
<input id="sp-u" size="18" placeholder="u1, u2"> <button id="sp-send" onclick="setPoints()">set</button>
<span id="sp-now"></span></p>
<div id="charts"></div>
<h3>Events</h3><div id="events"></div>
<script>
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#999"];
let made = false;
function chart(id, title) {
  const c = document.createElement("canvas"); c.id = id; c.width = 640; c.height = 170; c.title = title;
  document.getElementById("charts").appendChild(c); return c;
}
function draw(c, series, labels, bounds) {
  const g = c.getContext("2d"); g.clearRect(0, 0, c.width, c.height);
  let lo = Infinity, hi = -Infinity;
  for (const s of series) for (const v of s) if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  for (const b of bounds) if (b !== null && isFinite(b)) { lo = Math.min(lo, b); hi = Math.max(hi, b); }
  if (!isFinite(lo)) return;
  if (hi - lo < 1e-9) { hi += 1; lo -= 1; }
  const N = Math.max(...series.map(s => s.length)), y = v => c.height - 14 - (v - lo) / (hi - lo) * (c.height - 28);
  series.forEach((s, k) => {
    g.strokeStyle = COLORS[k]; g.beginPath(); let pen = false;
    s.forEach((v, i) => { if (v === null) { pen = false; return; } const x = 40 + i / Math.max(1, N - 1) * (c.width - 50);
      if (pen) g.lineTo(x, y(v)); else g.moveTo(x, y(v)); pen = true; });
    g.stroke();
  });
  g.setLineDash([4, 3]); g.strokeStyle = "#999";
  for (const b of bounds) if (b !== null && isFinite(b)) { g.beginPath(); g.moveTo(40, y(b)); g.lineTo(c.width - 10, y(b)); g.stroke(); }
  g.setLineDash([]); g.fillStyle = "#000"; g.font = "11px sans-serif";
  g.fillText(c.title + ": " + labels.map((l, k) => l).join(", "), 44, 11);
  g.fillText(hi.toPrecision(4), 2, 12); g.fillText(lo.toPrecision(4), 2, c.height - 4);
  const last = series[0].length ? series[0][series[0].length - 1] : null;
  c.dataset.last = last === null ? "" : String(last); c.dataset.points = String(series[0].length);
}
async function refresh() {
  let s;
  try { s = await (await fetch("/api/state", {cache: "no-store"})).json(); }
  catch (e) { const h = document.getElementById("health"); h.textContent = "stale"; h.className = "stale"; return; }
  if (!made) {
    s.state_names.forEach((n, i) => chart("state-" + i, n)); s.input_names.forEach((n, i) => chart("input-" + i, n));
    made = true;
  }
  const h = document.getElementById("health"); h.textContent = s.health; h.className = s.health;
  document.getElementById("mode").textContent = s.mode; document.getElementById("source").textContent = s.source;
  document.getElementById("t").textContent = s.t === null ? "-" : s.t.toFixed(1);
  document.getElementById("tick").textContent = s.tick;
  document.getElementById("jitter").textContent = s.timing.late_p50_ms.toFixed(2) + " / " + s.timing.late_p99_ms.toFixed(2);
  document.getElementById("missed").textContent = s.timing.missed;
  document.getElementById("setpoints").style.display = s.set_points === null ? "none" : "";
  if (s.set_points !== null) document.getElementById("sp-now").textContent = "now " + JSON.stringify(s.set_points);
  const H = s.history, col = (k, i) => H.map(r => r[k] === null ? null : r[k][i]);
  s.state_names.forEach((n, i) => draw(document.getElementById("state-" + i), [col("x", i), col("x_ref", i), col("x_r", i)],
    ["measured", "reference", "reference model"], [s.limits.state_lower[i], s.limits.state_upper[i]]));
  s.input_names.forEach((n, i) => draw(document.getElementById("input-" + i), [col("u_cmd", i), col("u_applied", i)],
    ["command", "applied"], [s.limits.input_lower[i], s.limits.input_upper[i]]));
  document.getElementById("events").innerHTML = s.events.slice().reverse().map(e =>
    "<div>t=" + (e.t === null ? "-" : e.t.toFixed(1)) + " " + e.event + " " +
    JSON.stringify(Object.fromEntries(Object.entries(e).filter(([k]) => !["t", "tick", "event", "wall"].includes(k)))) + "</div>").join("");
}
async function setMode(mode) {
  const body = {mode: mode}, m = document.getElementById("manual").value.trim();
  if (mode === "manual" && m) body.manual_u = m.split(",").map(Number);
  const r = await fetch("/api/mode", {method: "POST", headers: {"Content-Type": "application/json",
    "Authorization": "Bearer " + document.getElementById("token").value}, body: JSON.stringify(body)});
  document.getElementById("reply").textContent = r.ok ? "sent" : "refused (" + r.status + ")";
}
async function setPoints() {
  const nums = id => document.getElementById(id).value.split(",").map(Number);
  const r = await fetch("/api/set_points", {method: "POST", headers: {"Content-Type": "application/json",
    "Authorization": "Bearer " + document.getElementById("token").value},
    body: JSON.stringify({x_ref: nums("sp-x"), u_ref: nums("sp-u")})});
  document.getElementById("reply").textContent = r.ok ? "sent" : "refused (" + r.status + ")";
}
refresh(); setInterval(refresh, 500);
</script></body></html>
"""
