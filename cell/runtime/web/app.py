"""The dashboard's routes (Starlette).

======================================  ==================================================
``GET /``                               the runs list
``GET /events``                         the runs list's stream (:mod:`.stream`)
``GET /runs.json``                      every run's status object (``paperbot status --json``'s, and more)
``GET /run/NAME``                       a run's page, kept live by its event stream
``GET /run/NAME/events``                the stream (:mod:`.stream`)
``GET /run/NAME/status.json``           the run's status object
``GET /run/NAME/tree?tick=N``           the tree at tick N (``trial=N``: when trial N ended), as ``log --at-tick``
``GET /run/NAME/log?trial=&node=...``   the tick log with ``paperbot log``'s filters
``GET /run/NAME/files/PATH``            a file inside the run directory (:mod:`.guard`)
``POST /run/NAME/stop``                 stop it (``after_trial=1``: after the trial); needs the token
======================================  ==================================================

Who may do what: a client on loopback, or one that gave the token (``?token=`` in the URL, or
the ``X-Paperbot-Token`` header), sees the controls; any other client gets the pages read-only.
Every POST needs the token in its form or header, whoever sends it. On a loopback bind the
``Host`` header must name loopback, so a page of another site cannot reach the dashboard by
renaming itself to 127.0.0.1 (DNS rebinding).
"""

from __future__ import annotations

import ipaddress
from collections.abc import AsyncIterator, Awaitable, Callable
from html import escape
from pathlib import Path
from urllib.parse import urlencode, urlsplit

import anyio.to_thread
from starlette.applications import Starlette
from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Route
from starlette.types import Receive, Scope, Send

from cell.runtime.rundir import RunDirError
from cell.runtime.stop_request import request_stop
from cell.runtime.tree_at_tick import TickNotInLog
from cell.runtime.web import render, stream
from cell.runtime.web.guard import inside
from cell.runtime.web.runs import find_runs, log_lines, query_number, summary, tree_then, view
from cell.runtime.web.token import HEADER, Token

NOTICES = {
    "after_trial": "Asked the run to stop once the trial in progress is recorded; it then parks and pauses.",
    "now": "Asked the run to stop: it finishes the running skill, parks and pauses.",
}


def event_stream(chunks: AsyncIterator[str]) -> StreamingResponse:
    """A server-sent event stream of ``chunks``, uncached and unbuffered by proxies."""
    return StreamingResponse(
        chunks,
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


def is_loopback(host: str | None) -> bool:
    """Whether ``host`` (an address, or a name) is loopback."""
    if host in (None, ""):
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def create_app(roots: list[Path], token: Token, bind_host: str = "127.0.0.1") -> LoopbackHostOnly:
    """The dashboard of the runs in ``roots`` (run directories, or folders of them)."""

    def trusted(request: Request) -> bool:
        """Loopback clients, and those that gave the token, see the controls."""
        client = request.client.host if request.client else None
        offered = request.query_params.get("token") or request.headers.get(HEADER)
        return is_loopback(client) or token.matches(offered)

    def query_of(request: Request) -> str:
        offered = request.query_params.get("token")
        return "?" + urlencode({"token": offered}) if token.matches(offered) else ""

    def of_a_run(
        handler: Callable[[Request, str, Path], Awaitable[Response]],
    ) -> Callable[[Request], Awaitable[Response]]:
        """``handler(request, name, path)`` for a served run's routes; 404 for a name that is none."""

        async def route(request: Request) -> Response:
            name = request.path_params["name"]
            path = find_runs(roots).get(name)
            if path is None:
                return PlainTextResponse("no such run", status_code=404)
            return await handler(request, name, path)

        return route

    def all_summaries() -> dict[str, dict]:
        return {n: summary(p) for n, p in find_runs(roots).items()}

    async def index(request: Request) -> Response:
        runs = await anyio.to_thread.run_sync(all_summaries)
        query = query_of(request)
        body = f"<h1>paperbot runs</h1><div id='runs'>{render.runs_table(runs, query)}</div>"
        return HTMLResponse(render.page("paperbot runs", body, events_url=f"/events{query}"))

    async def index_events(request: Request) -> Response:
        query = query_of(request)

        def read(mark: tuple) -> tuple[tuple, dict]:
            return mark, {"html": {"runs": render.runs_table(all_summaries(), query)}}

        marks = stream.changes(
            lambda: stream.list_fingerprint(lambda: find_runs(roots)), read, request.is_disconnected
        )
        return event_stream(marks)

    async def runs_json(request: Request) -> Response:
        return JSONResponse(await anyio.to_thread.run_sync(all_summaries))

    async def run_page(request: Request, name: str, path: Path) -> Response:
        run_view = await anyio.to_thread.run_sync(view, path)
        shown = token.value if trusted(request) else None
        notice = NOTICES.get(request.query_params.get("asked", ""))
        error = request.query_params.get("refused")
        if error:
            notice = "The stop was refused: " + error[:300]
        return HTMLResponse(render.run_page(name, run_view, shown, query_of(request), notice))

    async def run_status(request: Request, name: str, path: Path) -> Response:
        return JSONResponse(await anyio.to_thread.run_sync(summary, path))

    async def run_events(request: Request, name: str, path: Path) -> Response:
        return event_stream(stream.events(name, path, query_of(request), request.is_disconnected))

    async def run_tree(request: Request, name: str, path: Path) -> Response:
        try:
            tick, trial = (query_number(k, request.query_params.get(k)) for k in ("tick", "trial"))
            if tick is None and trial is None:
                raise ValueError("give a tick or a trial")
            root, at, running, what = await anyio.to_thread.run_sync(tree_then, path, tick, trial)
        except (TickNotInLog, RunDirError, ValueError) as exc:
            return HTMLResponse(
                render.sub_page(name, "the tree", f"<p>{escape(str(exc))}</p>"), status_code=404
            )
        body = f"<p>{escape(what)}</p>" + render.tree(root, running, at)
        return HTMLResponse(render.sub_page(name, f"the tree at tick {at}", body, query_of(request)))

    async def run_log(request: Request, name: str, path: Path) -> Response:
        try:
            lines, matched = await anyio.to_thread.run_sync(log_lines, path, dict(request.query_params))
        except ValueError as exc:
            return HTMLResponse(
                render.sub_page(name, "the tick log", f"<p>{escape(str(exc))}</p>"), status_code=400
            )
        said = f"<p>{matched} matching lines" + (
            f", the last {len(lines)} shown" if matched > len(lines) else ""
        )
        body = said + "</p>" + render.latest(lines)
        return HTMLResponse(render.sub_page(name, "the tick log", body, query_of(request)))

    async def run_file(request: Request, name: str, path: Path) -> Response:
        target = inside(path, request.path_params["path"])
        if target is None:
            return PlainTextResponse("not a file of this run", status_code=404)
        return FileResponse(target)

    async def run_stop(request: Request, name: str, path: Path) -> Response:
        form = await request.form()
        offered = form.get("token") or request.headers.get(HEADER)
        if not token.matches(offered if isinstance(offered, str) else None):
            return PlainTextResponse("the controls need the dashboard's token", status_code=403)
        after_trial = form.get("after_trial") in ("1", "true", "on")
        back = f"/run/{name}"
        query = {"token": offered} if request.query_params.get("token") else {}
        try:
            said = await anyio.to_thread.run_sync(lambda: request_stop(path, after_trial=after_trial))
        except RunDirError as exc:
            if "application/json" in request.headers.get("accept", ""):
                return JSONResponse({"error": str(exc)}, status_code=409)
            return RedirectResponse(f"{back}?{urlencode({**query, 'refused': str(exc)})}", status_code=303)
        if "application/json" in request.headers.get("accept", ""):
            return JSONResponse({"asked": said})
        asked = "after_trial" if after_trial else "now"
        return RedirectResponse(f"{back}?{urlencode({**query, 'asked': asked})}", status_code=303)

    routes = [
        Route("/", index),
        Route("/runs.json", runs_json),
        Route("/events", index_events),
        Route("/run/{name}", of_a_run(run_page)),
        Route("/run/{name}/status.json", of_a_run(run_status)),
        Route("/run/{name}/events", of_a_run(run_events)),
        Route("/run/{name}/tree", of_a_run(run_tree)),
        Route("/run/{name}/log", of_a_run(run_log)),
        Route("/run/{name}/files/{path:path}", of_a_run(run_file)),
        Route("/run/{name}/stop", of_a_run(run_stop), methods=["POST"]),
    ]
    return LoopbackHostOnly(Starlette(routes=routes), bind_host)


class LoopbackHostOnly:
    """On a loopback bind, refuse a request whose ``Host`` header names anything but loopback (DNS rebinding)."""

    def __init__(self, app: Starlette, bind_host: str) -> None:
        """Wrap ``app``, bound to ``bind_host``."""
        self.app = app
        self.bind_host = bind_host
        self.loopback = is_loopback(bind_host)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Answer 400 to a foreign host name on a loopback bind, else pass the request on."""
        if self.loopback and scope["type"] == "http":
            host = urlsplit("//" + Headers(scope=scope).get("host", "")).hostname
            if host and not is_loopback(host) and host != self.bind_host:
                response = PlainTextResponse(
                    "this dashboard answers only to a loopback host name", status_code=400
                )
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)
