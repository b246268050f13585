"""The console's web side: a Starlette app over a :class:`~amber.console.hub.ConsoleHub`.

Routes:

==========================================  =================================================
``GET /``                                   the page (static HTML + JS, no external assets)
``GET /api/missions``                       stored missions, newest first
``POST /api/missions``                      start: JSON ``{"spec": {...}, "mission_id": ""}``
``POST /api/missions/{id}/cancel|resume``   cancel / resume
``GET /api/missions/{id}/rows``             measurement rows seen for a mission
``GET /api/map``, ``GET /api/map.png``      map metadata and image
``POST /api/login``                         checks operator credentials (HTTP Basic)
``WS /ws``                                  live events: snapshot, progress, row, pose, scan, map
==========================================  =================================================

Commands carry the operator's credentials as HTTP Basic authorisation; the hub sends
them as that user's own Zenoh session, so the router decides (401 when the router gives
no session, 403 when its ACL drops the command). Watching needs no login: it is what a
``viewer`` may do anyway.

Blocking Zenoh calls run in Starlette's thread pool (``run_in_threadpool``), never on the
event loop.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import msgspec
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from amber.common.messages.mission import MissionSpec, valid_mission_id
from amber.console.hub import ConsoleError, ConsoleHub, Event

log = logging.getLogger("amber.console")

STATIC = Path(__file__).resolve().parent / "static"
QUEUE_LIMIT = 2000
"""Most events queued for one page; a page that falls further behind is sent a fresh snapshot."""


def _credentials(request: Request) -> tuple[str | None, str | None]:
    """User and password from an HTTP Basic ``Authorization`` header, else (None, None)."""
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "basic" or not token:
        return None, None
    try:
        user, sep, password = base64.b64decode(token, validate=True).decode().partition(":")
    except (binascii.Error, UnicodeDecodeError):
        return None, None
    return (user, password) if sep else (None, None)


def _error(exc: ConsoleError) -> JSONResponse:
    return JSONResponse({"error": exc.code, "message": exc.message}, status_code=exc.status)


def _mission_id(request: Request) -> str:
    mission_id = str(request.path_params["mission_id"])
    if not valid_mission_id(mission_id):
        raise ConsoleError(f"invalid mission id {mission_id!r}", code="invalid_request")
    return mission_id


def create_app(hub: ConsoleHub) -> Starlette:
    """The console app serving ``hub``."""

    async def index(_request: Request) -> Response:
        return FileResponse(STATIC / "index.html")

    async def missions(_request: Request) -> Response:
        try:
            listing = await run_in_threadpool(hub.missions)
        except ConsoleError as exc:
            return _error(exc)
        return JSONResponse({"missions": listing})

    async def start(request: Request) -> Response:
        user, password = _credentials(request)
        try:
            body = await request.json()
        except json.JSONDecodeError:
            return JSONResponse({"error": "invalid_request", "message": "body is not JSON"}, 400)
        if not isinstance(body, dict):
            return JSONResponse({"error": "invalid_request", "message": "expected an object"}, 400)
        try:
            spec = msgspec.convert(body.get("spec") or {}, MissionSpec)
        except (msgspec.ValidationError, ValueError) as exc:
            return JSONResponse({"error": "invalid_spec", "message": str(exc)}, 400)
        mission_id = str(body.get("mission_id") or "")
        if mission_id and not valid_mission_id(mission_id):
            return JSONResponse({"error": "invalid_request", "message": "invalid mission id"}, 400)
        try:
            progress = await run_in_threadpool(
                hub.start, spec, mission_id, user=user, password=password
            )
        except ConsoleError as exc:
            return _error(exc)
        return JSONResponse(progress)

    async def cancel(request: Request) -> Response:
        user, password = _credentials(request)
        try:
            progress = await run_in_threadpool(
                hub.cancel, _mission_id(request), user=user, password=password
            )
        except ConsoleError as exc:
            return _error(exc)
        return JSONResponse(progress)

    async def resume(request: Request) -> Response:
        user, password = _credentials(request)
        try:
            progress = await run_in_threadpool(
                hub.resume, _mission_id(request), user=user, password=password
            )
        except ConsoleError as exc:
            return _error(exc)
        return JSONResponse(progress)

    async def login(request: Request) -> Response:
        user, password = _credentials(request)
        try:
            await run_in_threadpool(hub.check_login, user, password)
        except ConsoleError as exc:
            return _error(exc)
        return JSONResponse({"user": user, "require_login": hub.require_login})

    async def rows(request: Request) -> Response:
        try:
            mission_id = _mission_id(request)
        except ConsoleError as exc:
            return _error(exc)
        return JSONResponse({"rows": hub.rows_of(mission_id)})

    async def map_info(_request: Request) -> Response:
        await run_in_threadpool(hub.try_map)
        if hub.map_info is None:
            return JSONResponse({"error": "no_map", "message": "map not available yet"}, 503)
        return JSONResponse(hub.map_info)

    async def map_image(_request: Request) -> Response:
        await run_in_threadpool(hub.try_map)
        if hub.map_image is None:
            return Response(status_code=503)
        return Response(hub.map_image, media_type="image/png")

    async def live(websocket: WebSocket) -> None:
        await websocket.accept()
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[Event] = asyncio.Queue(maxsize=QUEUE_LIMIT)

        def on_event(event: Event) -> None:
            def put() -> None:
                if queue.full():  # too far behind: drop the backlog, resend the whole state
                    while not queue.empty():
                        queue.get_nowait()
                    queue.put_nowait(hub.snapshot())
                else:
                    queue.put_nowait(event)

            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(put)

        hub.add_listener(on_event)
        try:
            await run_in_threadpool(hub.try_map)
            await websocket.send_json(hub.snapshot())
            while True:
                event = await queue.get()
                await websocket.send_json(event)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            hub.remove_listener(on_event)

    @contextlib.asynccontextmanager
    async def lifespan(_app: Starlette) -> AsyncIterator[None]:
        yield

    routes: list[Any] = [
        Route("/", index),
        Route("/api/missions", missions, methods=["GET"]),
        Route("/api/missions", start, methods=["POST"]),
        Route("/api/missions/{mission_id}/cancel", cancel, methods=["POST"]),
        Route("/api/missions/{mission_id}/resume", resume, methods=["POST"]),
        Route("/api/missions/{mission_id}/rows", rows, methods=["GET"]),
        Route("/api/login", login, methods=["POST"]),
        Route("/api/map", map_info, methods=["GET"]),
        Route("/api/map.png", map_image, methods=["GET"]),
        WebSocketRoute("/ws", live),
        Mount("/static", app=StaticFiles(directory=STATIC), name="static"),
    ]
    return Starlette(routes=routes, lifespan=lifespan)
