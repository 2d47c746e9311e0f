"""The dashboard's ASGI app (Starlette): one page, a few JSON endpoints, no write path.

| route | what |
|---|---|
| ``GET /`` | the page (``static/index.html``); the browser polls the endpoints below |
| ``GET /api/now`` | the last step (:meth:`LogReader.latest`) and the last ``hours`` of level, intake, power |
| ``GET /api/history?start=ISO&end=ISO`` | any window of the log (:meth:`LogReader.window`) |
| ``GET /api/summary`` | today and the last 7 days; the rules' figures from ``--report`` when given |
| ``GET /api/events?limit=N`` | the newest service events |
| ``GET /static/plotly.min.js`` | plotly.js, from the ``plotly`` Python package (no CDN) |
| ``GET /report/…`` | the evaluation report folder (``--report``), as written by ``wetwell evaluate`` |
| ``GET/POST /login``, ``GET /logout`` | only when a login is required (:mod:`wetwell.dashboard.access`) |
"""

from __future__ import annotations

import html
import json
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.base import BaseHTTPMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from wetwell.config import Station
from wetwell.dashboard.access import SESSION_COOKIE, SESSION_S, AccessPolicy, Sessions
from wetwell.dashboard.store import LogReader, iso_utc, parse_utc
from wetwell.errors import DataError

STATIC = Path(__file__).parent / "static"
OPEN_PATHS = ("/login", "/static/style.css")


def plotly_js() -> Path:
    """plotly.min.js as shipped inside the ``plotly`` Python package."""
    import plotly

    p = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not p.is_file():
        raise DataError(f"{p}: missing from the installed plotly package; reinstall it (pip install plotly)")
    return p


def rules_reference(report_dir: Path | None) -> dict[str, Any] | None:
    """The rule control's per-day figures from ``report/evaluation.json``, when there are any."""
    if report_dir is None:
        return None
    f = report_dir / "evaluation.json"
    if not f.is_file():
        return None
    doc = json.loads(f.read_text())
    rules = doc.get("scenarios", {}).get("rules", {})
    side = "plant" if "plant" in rules else "emulator" if "emulator" in rules else None
    days = float(doc.get("test_days") or 0.0)
    if side is None or days <= 0:
        return None
    fig = rules[side]
    return {
        "source": f"{f} (rules on the {side}, {days:.1f} test days)",
        "energy_kwh_per_day": fig.get("energy_mwh", 0.0) * 1000.0 / days,
        "alarm_records_per_day": fig.get("alarm_records", 0) / days,
        "starts_per_day": fig.get("starts_per_day"),
        "kwh_per_m3": fig.get("kwh_per_m3"),
    }


def create_app(
    reader: LogReader,
    station: Station,
    policy: AccessPolicy,
    *,
    report_dir: Path | None = None,
    poll_s: float = 2.0,
    window_h: float = 6.0,
    quantiles: list[float] | None = None,
) -> Starlette:
    """The app over one log. ``quantiles`` labels the forecast rows (the log does not hold them)."""
    sessions = Sessions(policy.users)
    page_config = {
        "station": station.name,
        "pumps": [p.name for p in station.pumps],
        "rated_kw": [p.rated_power_kw for p in station.pumps],
        "levels": station.levels.model_dump(),
        "step_s": station.step_s,
        "poll_ms": int(poll_s * 1000),
        "window_h": window_h,
        "report": report_dir is not None and (report_dir / "index.html").is_file(),
        "login": policy.login,
        "quantiles": quantiles,
    }
    index_html = (
        (STATIC / "index.html").read_text().replace("__CONFIG__", html.escape(json.dumps(page_config)))
    )
    ref = rules_reference(report_dir)

    def index(request: Request) -> Response:
        return HTMLResponse(index_html, headers={"Cache-Control": "no-store"})

    def now(request: Request) -> Response:
        hours = float(request.query_params.get("hours", window_h))
        t0 = time.perf_counter()
        latest = reader.latest()
        recent = reader.recent(hours) if latest is not None else None
        return _json({"now": latest, "recent": recent, "query_ms": (time.perf_counter() - t0) * 1e3})

    def history(request: Request) -> Response:
        try:
            start = iso_utc(parse_utc(request.query_params["start"]))
            end = iso_utc(parse_utc(request.query_params["end"]))
        except (KeyError, ValueError):
            return _json({"error": "give start and end as ISO 8601 times, e.g. 2026-06-01T00:00Z"}, 400)
        t0 = time.perf_counter()
        out = reader.window(start, end)
        out["query_ms"] = (time.perf_counter() - t0) * 1e3
        return _json(out)

    def summary(request: Request) -> Response:
        out = dict(reader.summary())
        out["rules"] = ref
        return _json(out)

    def events(request: Request) -> Response:
        limit = max(1, min(int(request.query_params.get("limit", 50)), 500))
        return _json({"events": reader.events(limit)})

    def plotly(request: Request) -> Response:
        return FileResponse(
            plotly_js(), media_type="text/javascript", headers={"Cache-Control": "max-age=86400"}
        )

    async def login(request: Request) -> Response:
        if request.method == "GET":
            return HTMLResponse(_login_page(""))
        form = parse_qs((await request.body()).decode(errors="replace"))
        user = form.get("username", [""])[0]
        token = sessions.login(user, form.get("password", [""])[0])
        if token is None:
            return HTMLResponse(_login_page("Wrong user name or password."), status_code=401)
        resp = RedirectResponse("/", status_code=303)
        resp.set_cookie(
            SESSION_COOKIE, token, max_age=int(SESSION_S), httponly=True, samesite="strict", secure=policy.tls
        )
        return resp

    def logout(request: Request) -> Response:
        sessions.logout(request.cookies.get(SESSION_COOKIE))
        resp = RedirectResponse("/login", status_code=303)
        resp.delete_cookie(SESSION_COOKIE)
        return resp

    routes: list[Route | Mount] = [
        Route("/", index),
        Route("/api/now", now),
        Route("/api/history", history),
        Route("/api/summary", summary),
        Route("/api/events", events),
        Route("/static/plotly.min.js", plotly),
        Route("/login", login, methods=["GET", "POST"]),
        Route("/logout", logout),
        Mount("/static", StaticFiles(directory=STATIC)),
    ]
    if report_dir is not None:
        routes.append(Mount("/report", StaticFiles(directory=report_dir, html=True, check_dir=False)))

    async def require_login(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        if request.url.path in OPEN_PATHS or sessions.user(request.cookies.get(SESSION_COOKIE)):
            return await call_next(request)
        if request.url.path.startswith("/api/"):
            return _json({"error": "login required"}, 401)
        return RedirectResponse("/login", status_code=303)

    async def headers(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
        resp = await call_next(request)
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["X-Frame-Options"] = "SAMEORIGIN"
        return resp

    middleware = [Middleware(BaseHTTPMiddleware, dispatch=headers)]
    if policy.login:
        middleware.append(Middleware(BaseHTTPMiddleware, dispatch=require_login))
    app = Starlette(routes=routes, middleware=middleware)
    return app


def _json(obj: Any, status: int = 200) -> Response:
    # allow_nan=False: a NaN in the log is stored as NULL already; one here would be a bug.
    return Response(json.dumps(obj, allow_nan=False), status_code=status, media_type="application/json")


def _login_page(message: str) -> str:
    msg = f'<p class="error" id="login-error">{html.escape(message)}</p>' if message else ""
    return f"""<!doctype html><html lang="en"><head><meta charset="utf-8"><title>wetwell — log in</title>
<link rel="stylesheet" href="/static/style.css"></head><body class="login">
<form method="post" action="/login"><h1>wetwell dashboard</h1>{msg}
<label>User <input name="username" id="username" autocomplete="username" required></label>
<label>Password <input name="password" id="password" type="password" autocomplete="current-password" required></label>
<button type="submit" id="login-submit">Log in</button></form></body></html>"""
