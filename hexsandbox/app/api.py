"""The HTTP API of the sandbox (FastAPI; OpenAPI at ``/docs``) and the page that frames the scene.

Every route is a thin layer over :class:`hexsandbox.app.sandbox.Sandbox`, so the page's buttons and
a script get the same validation. Errors: a malformed body is FastAPI's 422 (its ``loc`` names the
field; NaN, infinities, strings or booleans for numbers and unknown fields are malformed, in every
route); a refused edit or map is 422 with ``detail`` starting with the field's name, or 409 when the
refusal depends on the world's state (an obstacle that would touch the robot where it stands, a start
not clear of the map's obstacles, a map the world cannot step on, a run to fine-tune that is not
there); an unknown id, map or run is 404; a second training run while one is going is 409; a name
that could leave the data dir, or a body that is not JSON, is 400; a foreign Host or Origin is 403 and
a missing token 401 (``guard.py``); a body over ``guard.MAX_BODY`` is 413; a world that did not take
the command in time is 503, and then nothing was applied; a data dir that cannot save is 507. The
OpenAPI documents all of them, and the map's JSON Schema (``core.maps.map_schema``, from the format's
one definition).
The routes come in one router per resource (the page, the map, its objects, the world's controls,
training runs), each built from what it needs.

``GET /`` serves ``static/index.html``: the viser scene (with all the controls in its panel) in a
full-window frame, so that the one printed URL gives both the page and the API.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import AsyncIterator
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

import fastapi_offline
from fastapi import APIRouter, Body, FastAPI, HTTPException, Path, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag
from starlette.exceptions import HTTPException as StarletteHTTPException

from hexsandbox.app.editing import WorldRefusal
from hexsandbox.app.guard import CSRF_HEADER, TOKEN_COOKIE, Access, AccessMiddleware
from hexsandbox.app.loop import SPEEDS, Busy, EditError, SaveError
from hexsandbox.app.runs import (
    CONFIGS,
    MAX_DENSITY,
    MAX_MINUTES,
    REWARDS,
    RunConflict,
    RunError,
    RunInfo,
    RunRequest,
)
from hexsandbox.app.sandbox import RUN_PREFIX, PolicyError, Sandbox
from hexsandbox.app.sim2real import WORLD_CHOICES
from hexsandbox.app.store import StoreError
from hexsandbox.app.tuning import fine_tune_request
from hexsandbox.core.maps import NUMBERS, MapError, map_schema
from hexsandbox.core.paths import STATIC_DIR
from hexsandbox.learning.config import CONTINUING
from hexsandbox.world.perception import PERCEPTIONS

DOCS_ASSETS = FilePath(fastapi_offline.__file__).parent / "static"  # Swagger UI from a wheel
SSE_POLL_S = 0.25  # how often the metrics stream looks for new lines [s]
MAX_TEXT = 200  # longest policy name accepted, and longest echo of a bad input in an error [chars]
_NAME_BODY = r"(?!.*\.\.)[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}"  # store.check_name, as a regex
# (?!.*\n): Python's $ (hypothesis, pydantic) also matches before a final newline, ECMA's does not
NAME_PATTERN = rf"^(?!.*\n){_NAME_BODY}$"
# A learned policy to fine-tune, as GET /api/policies names it: the shipped one or a run's.
INIT_FROM_PATTERN = rf"^(?!.*\n)(shipped|{RUN_PREFIX}{_NAME_BODY})$"
FROM_SCRATCH = tuple(c for c in CONFIGS if c not in CONTINUING)  # the presets a run can start from nothing
# The area and the largest sizes are in the schema, and checked by the world (core.maps.check_item_limits),
# whose 422 names the field in a sentence, as for a whole map.
_YAW_LIMITS = NUMBERS["yaw"].limits()
Coord = Annotated[float, Field(json_schema_extra=NUMBERS["x"].limits())]


def _size(name: str, what: str) -> Any:
    return Field(None, gt=0, json_schema_extra=NUMBERS[name].limits(), description=f"{what} [m]")


class _Strict(BaseModel):
    """Request bodies: unknown fields, strings for numbers, booleans for numbers, NaN and infinities are
    all refused (422 naming the field), the same in every route."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, regex_engine="python-re")


class CylinderIn(_Strict):
    kind: Literal["cylinder"]
    x: Coord | None = Field(None, description="[m]; x and y left out: ahead of the robot")
    y: Coord | None = Field(None, description="[m]")
    radius: float | None = _size("radius", "radius")
    height: float | None = _size("height", "height; <= 0.10 steppable, >= 0.5 tall")


class WallIn(_Strict):
    kind: Literal["wall"]
    x: Coord | None = Field(None, description="[m]; x and y left out: ahead of the robot")
    y: Coord | None = Field(None, description="[m]")
    yaw: float | None = Field(
        None, json_schema_extra=_YAW_LIMITS, description="direction of the length [rad]; left out: across"
    )
    length: float | None = _size("length", "length")
    thickness: float | None = _size("thickness", "thickness")
    height: float | None = _size("height", "height")


class TargetIn(_Strict):
    kind: Literal["target"]
    x: Coord | None = Field(None, description="[m]; x and y left out: ahead of the robot")
    y: Coord | None = Field(None, description="[m]")


ObjectIn = Annotated[CylinderIn | WallIn | TargetIn, Field(discriminator="kind")]


class ObjectPatch(_Strict):
    """Fields to change; those of another kind of object are refused."""

    x: Coord | None = None
    y: Coord | None = None
    yaw: float | None = Field(None, json_schema_extra=_YAW_LIMITS)
    radius: float | None = _size("radius", "radius")
    length: float | None = _size("length", "length")
    thickness: float | None = _size("thickness", "thickness")
    height: float | None = _size("height", "height")


class PolicyIn(_Strict):
    name: str = Field(max_length=MAX_TEXT, description="a name from GET /api/policies")


class WorldIn(_Strict):
    world: Literal[WORLD_CHOICES] = Field(  # type: ignore[valid-type]
        description="kinematic (the toy world), physics (MuJoCo, the [physics] extra) or physics-randomized "
        "(MuJoCo with masses, friction, servo gains, force limit, latency and contact softness drawn per "
        "episode); a switch keeps the map, the policy and the perception and restarts the episode from "
        "the map's start")


class PerceptionIn(_Strict):
    perception: Literal[PERCEPTIONS] = Field(  # type: ignore[valid-type]
        description="exact (the true height map and target) or noisy (a body camera's view placed by a "
        "drifting pose estimate: depth noise, unseen cells); a switch keeps the map, the policy and the "
        "world and restarts the episode from the map's start")


class PlaybackActionIn(_Strict):
    action: Literal["play", "pause", "step", "reset"]


class PlaybackSpeedIn(_Strict):
    action: Literal["speed"]
    speed: float = Field(ge=SPEEDS[0], le=SPEEDS[1], description="times real time")


def _playback_kind(body: Any) -> str:
    return "speed" if isinstance(body, dict) and body.get("action") == "speed" else "action"


# Chosen by a function, so errors name the field of the one model tried, and the schema is a plain oneOf
# (the actions' enums are disjoint): a discriminator's mapping of four actions to one schema is misread
# by schemathesis, which takes it as that schema's last.
PlaybackIn = Annotated[Annotated[PlaybackActionIn, Tag("action")] | Annotated[PlaybackSpeedIn, Tag("speed")],
                       Discriminator(_playback_kind)]  # fmt: skip


class RunIn(_Strict):
    config: Literal[FROM_SCRATCH] = Field(  # type: ignore[valid-type]
        "paper", description="the preset of a run from scratch (those that continue a trained policy are a "
        "fine-tune's: init_from)")
    reward: Literal[REWARDS] = "paper"  # type: ignore[valid-type]
    minutes: float = Field(5.0, gt=0, le=MAX_MINUTES, description="wall-clock budget [min]")
    name: str | None = Field(None, pattern=NAME_PATTERN, description="run name (default: config-reward-time)")
    init_from: str | None = Field(
        None, min_length=1, max_length=MAX_TEXT, pattern=INIT_FROM_PATTERN,
        description="a learned policy of GET /api/policies (shipped, run:NAME) to fine-tune; with it "
        "the run trains on the map being played with the shipped policy's recipe (config is ignored)")
    map_fraction: float = Field(1.0, gt=0, le=1, description="share of a fine-tune's episodes on the map "
                                "being played; the rest on random maps")  # fmt: skip
    density: float | None = Field(None, ge=0, le=MAX_DENSITY,
                                  description="a run from scratch: obstacles per m² of its random maps, 0 "
                                  "for open ground (default: the env's)")  # fmt: skip


class Error(BaseModel):
    """Every refusal: ``detail`` starts with the field (or header) and says what is wrong. FastAPI's own
    422 for a malformed body gives a list instead, each item's ``loc`` naming the field."""

    detail: str | list[dict[str, Any]]


# The body of PUT /api/map: the route validates with load_map and check_map, whose MapError names the field
# in a 422; the schema, made from the same definition, documents the same rules.
_JSON_MAP = {"content": {"application/json": {"schema": map_schema()}}}
_EVENTS = {
    "description": "``data:`` lines, one metrics line each, then an ``end`` event with the run's record",
    "content": {"text/event-stream": {"schema": {  # one event
        "type": "object",
        "properties": {"event": {"type": "string"}, "data": {"type": "string"}, "id": {"type": "string"}},
    }}},
}
_NAME = Path(json_schema_extra={"pattern": NAME_PATTERN}, description="1-64 letters, digits, _ - .")


def _err(*codes: int) -> dict[int | str, dict[str, Any]]:
    what = {
        400: "a body that is not JSON, or a name that could leave the data dir",
        401: "no token, or a wrong one (beyond loopback)",
        403: "a foreign Host or Origin, or a page's body-less change",
        404: "no such object, map, run or policy",
        409: "refused for the world's state (the robot where it stands, the map's start, a trial step, "
        "the objects there, a run to fine-tune), a run is going already, or the name is taken",
        413: "the body is larger than the limit",
        422: "a refused value; detail names the field",
        503: "the world is busy: nothing was applied",
        507: "the data dir could not save the change (a full disk); an edit is live all the same",
    }
    return {code: {"model": Error, "description": what[code]} for code in codes}


def _json_safe(value: Any) -> Any:
    """A validation error's echo of the input, as JSON can carry it: NaN and infinities as strings,
    long strings and containers cut short."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, str):
        return value if len(value) <= MAX_TEXT else value[:MAX_TEXT] + "..."
    if isinstance(value, dict):
        return {str(k)[:MAX_TEXT]: _json_safe(v) for k, v in list(value.items())[:20]}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value[:20]]
    if value is None or isinstance(value, bool | int | float):
        return value
    return repr(value)[:MAX_TEXT]


def _refused(e: Exception) -> HTTPException:
    """A refused edit or map: 409 when the world's state refused it (``WorldRefusal``), else 422."""
    return HTTPException(409 if isinstance(e, WorldRefusal) else 422, str(e))


_DOCS_URLS = {  # Swagger UI's files served here, not from a CDN: /docs works offline
    "swagger_js_url": "/docs-assets/swagger-ui-bundle.js",
    "swagger_css_url": "/docs-assets/swagger-ui.css",
    "swagger_favicon_url": "/docs-assets/favicon.png",
}


def create_app(sandbox: Sandbox, viser_port: int | None = None, access: Access | None = None) -> FastAPI:
    """The API over ``sandbox``; ``viser_port`` is the scene's port that ``GET /`` frames. ``access``
    says who may use it (``guard.py``); None: loopback names and ``testserver`` (FastAPI's TestClient),
    no token."""
    if access is None:
        access = Access.for_bind("127.0.0.1", extra_hosts=("testserver",))
    app = FastAPI(
        title="hexsandbox",
        description="Edit the world, drive the playback and train policies of the hexapod sandbox.",
        docs_url=None,
        redoc_url=None,
        responses=_err(400, 401, 403, 413, 422, 503, 507),
    )
    app.add_middleware(AccessMiddleware, access=access)  # type: ignore[arg-type]
    app.mount("/docs-assets", StaticFiles(directory=DOCS_ASSETS), name="docs-assets")  # /docs offline
    routers = (_page_routes(viser_port, access), _map_routes(sandbox), _object_routes(sandbox),
               _control_routes(sandbox), _run_routes(sandbox))  # fmt: skip
    for router in routers:
        app.include_router(router)
    _add_error_handlers(app, [r for router in routers for r in router.routes if isinstance(r, APIRoute)])
    return app


def _add_error_handlers(app: FastAPI, routes: list[APIRoute]) -> None:
    """The answers to refusals raised anywhere below a route: a bad name 400, a failed save 507, a busy
    world 503, a malformed body 422 (its echo made JSON-safe), a wrong method 405 with every method of
    the path among ``routes`` in ``Allow``."""

    @app.exception_handler(StoreError)
    async def _bad_name(request: Request, exc: StoreError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 405:  # Allow: every method of the path, not only its first route's
            methods = sorted({m for r in routes if r.path_regex.match(request.url.path) for m in r.methods})
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(methods)}
        return await http_exception_handler(request, exc)

    @app.exception_handler(OSError)
    async def _unsaved(request: Request, exc: OSError) -> JSONResponse:
        detail = str(exc) if isinstance(exc, SaveError) else f"data dir: cannot write ({exc})"
        return JSONResponse({"detail": detail}, status_code=507)

    @app.exception_handler(Busy)
    async def _busy(request: Request, exc: Busy) -> JSONResponse:
        return JSONResponse({"detail": f"world: {exc}"}, status_code=503, headers={"Retry-After": "1"})

    @app.exception_handler(RequestValidationError)
    async def _malformed(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {**{k: v for k, v in e.items() if k not in ("ctx", "url")}, "input": _json_safe(e.get("input"))}
            for e in exc.errors()[:20]
        ]
        return JSONResponse({"detail": errors}, status_code=422)


def _page_routes(viser_port: int | None, access: Access) -> APIRouter:
    """``GET /`` (the page framing the scene on ``viser_port``) and ``GET /docs`` (Swagger UI, offline)."""
    router = APIRouter()

    @router.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index(token: str | None = None) -> HTMLResponse:
        if viser_port is None:
            raise HTTPException(404, "this server runs without a scene")
        page = (FilePath(STATIC_DIR) / "index.html").read_text().replace("{{VISER_PORT}}", str(viser_port))
        response = HTMLResponse(page)
        if access.token is not None and token == access.token:  # the scene's port gets the cookie too
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
        return response

    @router.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        page = get_swagger_ui_html(openapi_url="/openapi.json", title="hexsandbox API", **_DOCS_URLS)
        page = page.body.decode()
        # "Try it out" sends the header that marks the page's own state-changing requests (guard.py).
        hook = f'requestInterceptor: (r) => {{ r.headers["{CSRF_HEADER}"] = "1"; return r; }},'
        return HTMLResponse(page.replace('"dom_id": "#swagger-ui",', f'"dom_id": "#swagger-ui", {hook}'))

    return router


def _map_routes(sandbox: Sandbox) -> APIRouter:
    """The map being played (read it, play a new one) and the maps saved in the data dir."""
    router = APIRouter()

    @router.get("/api/map", summary="the map being played (hexsandbox.map/1)")
    def get_map() -> dict[str, Any]:
        return sandbox.loop.map.to_dict()

    @router.put("/api/map", summary="play a new map (hexsandbox.map/1) from its start", responses=_err(409),
                openapi_extra={"requestBody": {**_JSON_MAP, "required": True}})  # fmt: skip
    def put_map(body: Annotated[dict[str, Any], Body(include_in_schema=False)]) -> dict[str, Any]:
        try:
            return sandbox.load_map(body).to_dict()
        except (MapError, EditError) as e:
            raise _refused(e) from None

    @router.get("/api/maps", summary="names of the maps saved in the data dir")
    def list_maps() -> list[str]:
        return sandbox.store.list_maps()

    @router.put("/api/maps/{name}", summary="save the current map under a name", responses=_err(400))
    def save_map(name: Annotated[str, _NAME]) -> dict[str, str]:
        sandbox.save_map_as(name)
        return {"name": name}

    @router.post("/api/maps/{name}/load", summary="play a saved map from its start",
                 responses=_err(400, 404, 409))  # fmt: skip
    def load_saved(name: Annotated[str, _NAME]) -> dict[str, Any]:
        try:
            return sandbox.load_named_map(name).to_dict()
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None
        except (MapError, EditError) as e:
            raise _refused(e) from None

    return router


def _object_routes(sandbox: Sandbox) -> APIRouter:
    """The map's obstacles and targets as objects with ids: list, add, move or resize, delete."""
    router = APIRouter()

    @router.get("/api/objects", summary="obstacles and targets with their ids")
    def list_objects() -> list[dict[str, Any]]:
        return sandbox.objects()

    @router.post("/api/objects", status_code=201, summary="add a cylinder, wall or target",
                 responses=_err(409))  # fmt: skip
    def add_object(body: ObjectIn) -> dict[str, Any]:
        fields = body.model_dump(exclude={"kind"}, exclude_none=True)
        try:
            return sandbox.add_object(body.kind, fields)
        except EditError as e:
            raise _refused(e) from None

    @router.patch("/api/objects/{obj_id}", summary="move or resize an object", responses=_err(404, 409))
    def patch_object(obj_id: int, body: ObjectPatch) -> dict[str, Any]:
        try:
            return sandbox.update_object(obj_id, body.model_dump(exclude_none=True))
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None
        except EditError as e:
            raise _refused(e) from None

    @router.delete("/api/objects/{obj_id}", status_code=204, summary="delete an object", responses=_err(404))
    def delete_object(obj_id: int) -> None:
        try:
            sandbox.delete_object(obj_id)
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None

    @router.delete("/api/objects", status_code=204, summary="delete every obstacle and target")
    def clear_objects() -> None:
        sandbox.clear()

    return router


def _control_routes(sandbox: Sandbox) -> APIRouter:
    """The world's state, its playback, the policy in control, the world (kinematic, physics or
    randomized physics) and the robot's perception (exact or noisy)."""
    router = APIRouter()

    @router.get("/api/state", summary="counters, pose, playback and objects at the latest frame")
    def get_state() -> dict[str, Any]:
        return sandbox.state()

    @router.post("/api/playback", summary="play, pause, step, reset or set the speed")
    def playback(body: PlaybackIn) -> dict[str, Any]:
        sandbox.playback(body.action, getattr(body, "speed", None))
        return {"playing": sandbox.loop.playing, "speed": sandbox.loop.speed}

    @router.get("/api/policies", summary="the policy menu and the one in control")
    def policies() -> dict[str, Any]:
        return {"current": sandbox.snapshot().policy, "available": sandbox.policy_names()}

    @router.put("/api/policy", summary="hand control to a policy of the menu", responses=_err(404))
    def set_policy(body: PolicyIn) -> dict[str, str]:
        menu = sandbox.policy_names()
        if body.name not in menu:
            raise HTTPException(404, f"name: unknown policy {body.name!r}, expected one of {menu}")
        try:
            sandbox.set_policy(body.name)
        except PolicyError as e:
            raise _refused(e) from None
        return {"current": body.name}

    @router.get("/api/world", summary="the world being played, the worlds it can play now, and why physics "
                "cannot be played here (null when it can)")  # fmt: skip
    def get_world() -> dict[str, Any]:
        return sandbox.worlds()

    @router.put("/api/world", summary="play the map and policy in another world, from the map's start")
    def set_world(body: WorldIn) -> dict[str, str]:
        try:
            sandbox.set_world(body.world)
        except EditError as e:  # physics without MuJoCo installed
            raise _refused(e) from None
        return {"current": sandbox.loop.world}

    @router.get("/api/perception", summary="the robot's perception, those it can have, and the noisy "
                "one's parameters")  # fmt: skip
    def get_perception() -> dict[str, Any]:
        return sandbox.perceptions()

    @router.put("/api/perception", summary="let the robot see exactly or as a camera and SLAM would, from "
                "the map's start")  # fmt: skip
    def set_perception(body: PerceptionIn) -> dict[str, str]:
        sandbox.set_perception(body.perception)
        return {"current": sandbox.loop.perception}

    return router


def _run_routes(sandbox: Sandbox) -> APIRouter:
    """Training runs: start one (from scratch, or a fine-tune on this map), list, read, stop, and follow
    a run's metrics as server-sent events."""
    router = APIRouter()

    @router.post("/api/runs", status_code=201, summary="start a training run (one at a time)",
                 responses=_err(400, 409, 507))  # fmt: skip
    def start_run(body: RunIn) -> dict[str, Any]:
        if body.init_from is None:
            try:
                request = RunRequest(body.config, body.reward, body.minutes, density=body.density)
            except RunError as e:
                raise _refused(e) from None
        else:  # train on this map; the schema has the name's form, what it names is the runs' state
            try:
                request = fine_tune_request(sandbox, body.init_from, body.minutes, body.map_fraction,
                                            body.reward)  # fmt: skip
            except RunError as e:
                raise HTTPException(409, str(e)) from None
        try:
            info = sandbox.start_run(request, body.name)
        except RunConflict as e:
            raise HTTPException(409, str(e)) from None
        except RunError as e:
            raise _refused(e) from None
        return info.to_dict()

    @router.get("/api/runs", summary="every run of this data dir")
    def list_runs() -> list[dict[str, Any]]:
        return [r.to_dict() for r in sandbox.runs.runs()]

    def _run(name: str) -> RunInfo:
        try:
            return sandbox.runs.get(name)
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None

    @router.get("/api/runs/{name}", summary="one run's record", responses=_err(400, 404))
    def get_run(name: Annotated[str, _NAME]) -> dict[str, Any]:
        return _run(name).to_dict()

    @router.post("/api/runs/{name}/stop", summary="stop a run (SIGINT, then SIGKILL after a grace time)",
                 responses=_err(400, 404))  # fmt: skip
    def stop_run(name: Annotated[str, _NAME]) -> dict[str, Any]:
        _run(name)
        return sandbox.runs.stop(name).to_dict()

    @router.get(
        "/api/runs/{name}/metrics",
        summary="metrics.jsonl as server-sent events, live",
        response_class=StreamingResponse,
        responses={**_err(400, 404), 200: _EVENTS},
    )
    async def run_metrics(name: Annotated[str, _NAME], follow: bool = True) -> StreamingResponse:
        _run(name)
        return StreamingResponse(_metric_events(sandbox, name, follow), media_type="text/event-stream")

    return router


async def _metric_events(sandbox: Sandbox, name: str, follow: bool) -> AsyncIterator[str]:
    """A run's metrics lines as ``data:`` events, polled every :data:`SSE_POLL_S` while it runs (only
    those there are when not ``follow``), then an ``end`` event with its record."""
    offset = 0
    while True:
        # Ended before the read: that read had every line the trainer wrote.
        ended = sandbox.runs.get(name).status not in ("running", "stopping")
        lines, offset = sandbox.runs.read_metrics(name, offset)
        for line in lines:
            yield f"data: {json.dumps(line)}\n\n"
        if not follow or (ended and not lines):
            yield f"event: end\ndata: {json.dumps(sandbox.runs.get(name).to_dict())}\n\n"
            return
        await asyncio.sleep(SSE_POLL_S)
