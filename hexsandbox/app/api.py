"""The HTTP API of the sandbox (FastAPI; OpenAPI at ``/docs``) and the page that frames the scene.

Every route is a thin layer over :class:`hexsandbox.app.sandbox.Sandbox`, so the page's buttons and
a script get the same validation. Errors: a malformed body is FastAPI's 422 (its ``loc`` names the
field); a refused edit or map is 422 with ``detail`` starting with the field's name; an unknown id,
map or run is 404; a second training run while one is going is 409; a name that could leave the data
dir is 400.

``GET /`` serves ``static/index.html``: the viser scene (with all the controls in its panel) in a
full-window frame, so that the one printed URL gives both the page and the API.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated, Any, Literal

import fastapi_offline
from fastapi import Body, FastAPI, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from hexsandbox.app.guard import CSRF_HEADER, TOKEN_COOKIE, Access, AccessMiddleware
from hexsandbox.app.loop import SPEEDS, EditError
from hexsandbox.app.runs import CONFIGS, MAX_MINUTES, REWARDS, RunConflict, RunError, RunInfo, RunRequest
from hexsandbox.app.sandbox import PolicyError, Sandbox
from hexsandbox.app.store import StoreError
from hexsandbox.app.tuning import fine_tune_request
from hexsandbox.core.maps import MapError
from hexsandbox.core.paths import STATIC_DIR

DOCS_ASSETS = Path(fastapi_offline.__file__).parent / "static"  # Swagger UI from a wheel
SSE_POLL_S = 0.25  # how often the metrics stream looks for new lines [s]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CylinderIn(_Strict):
    kind: Literal["cylinder"]
    x: float | None = Field(None, description="[m]; x and y left out: ahead of the robot")
    y: float | None = Field(None, description="[m]")
    radius: float | None = Field(None, gt=0, description="[m]")
    height: float | None = Field(None, gt=0, description="[m]; <= 0.10 steppable, >= 0.5 tall")


class WallIn(_Strict):
    kind: Literal["wall"]
    x: float | None = Field(None, description="[m]; x and y left out: ahead of the robot")
    y: float | None = Field(None, description="[m]")
    yaw: float | None = Field(None, description="direction of the length [rad]; left out: across the path")
    length: float | None = Field(None, gt=0, description="[m]")
    thickness: float | None = Field(None, gt=0, description="[m]")
    height: float | None = Field(None, gt=0, description="[m]")


class TargetIn(_Strict):
    kind: Literal["target"]
    x: float | None = Field(None, description="[m]; x and y left out: ahead of the robot")
    y: float | None = Field(None, description="[m]")


ObjectIn = Annotated[CylinderIn | WallIn | TargetIn, Field(discriminator="kind")]


class ObjectPatch(_Strict):
    """Fields to change; those of another kind of object are refused."""

    x: float | None = None
    y: float | None = None
    yaw: float | None = None
    radius: float | None = Field(None, gt=0)
    length: float | None = Field(None, gt=0)
    thickness: float | None = Field(None, gt=0)
    height: float | None = Field(None, gt=0)


class PolicyIn(_Strict):
    name: str = Field(description="a name from GET /api/policies")


class PlaybackIn(_Strict):
    action: Literal["play", "pause", "step", "reset", "speed"]
    speed: float | None = Field(None, ge=SPEEDS[0], le=SPEEDS[1], description="times real time")


class RunIn(_Strict):
    config: Literal[CONFIGS] = "fast"  # type: ignore[valid-type]
    reward: Literal[REWARDS] = "paper"  # type: ignore[valid-type]
    minutes: float = Field(5.0, gt=0, le=MAX_MINUTES, description="wall-clock budget [min]")
    name: str | None = Field(None, description="run name (default: config-reward-time)")
    init_from: str | None = Field(
        None, description="a learned policy of GET /api/policies (shipped, run:NAME) to fine-tune; with it "
        "the run trains on the map being played with the shipped policy's recipe (config is ignored)")
    map_fraction: float = Field(1.0, gt=0, le=1, description="share of a fine-tune's episodes on the map "
                                "being played; the rest on random maps")  # fmt: skip


def _refused(e: Exception) -> HTTPException:
    return HTTPException(422, str(e))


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
    )
    app.add_middleware(AccessMiddleware, access=access)  # type: ignore[arg-type]
    app.mount("/docs-assets", StaticFiles(directory=DOCS_ASSETS), name="docs-assets")  # /docs offline

    @app.exception_handler(StoreError)
    async def _bad_name(request: Request, exc: StoreError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    # --- the page -----------------------------------------------------------------------

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index(token: str | None = None) -> HTMLResponse:
        if viser_port is None:
            raise HTTPException(404, "this server runs without a scene")
        page = (Path(STATIC_DIR) / "index.html").read_text().replace("{{VISER_PORT}}", str(viser_port))
        response = HTMLResponse(page)
        if access.token is not None and token == access.token:  # the scene's port gets the cookie too
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
        return response

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        page = get_swagger_ui_html(openapi_url="/openapi.json", title="hexsandbox API", **_DOCS_URLS)
        page = page.body.decode()
        # "Try it out" sends the header that marks the page's own state-changing requests (guard.py).
        hook = f'requestInterceptor: (r) => {{ r.headers["{CSRF_HEADER}"] = "1"; return r; }},'
        return HTMLResponse(page.replace('"dom_id": "#swagger-ui",', f'"dom_id": "#swagger-ui", {hook}'))

    # --- the map ------------------------------------------------------------------------

    @app.get("/api/map", summary="the map being played (hexsandbox.map/1)")
    def get_map() -> dict[str, Any]:
        return sandbox.loop.map.to_dict()

    @app.put("/api/map", summary="play a new map (hexsandbox.map/1) from its start")
    def put_map(body: Annotated[dict[str, Any], Body()]) -> dict[str, Any]:
        try:
            return sandbox.load_map(body).to_dict()
        except (MapError, EditError) as e:
            raise _refused(e) from None

    @app.get("/api/maps", summary="names of the maps saved in the data dir")
    def list_maps() -> list[str]:
        return sandbox.store.list_maps()

    @app.put("/api/maps/{name}", summary="save the current map under a name")
    def save_map(name: str) -> dict[str, str]:
        sandbox.save_map_as(name)
        return {"name": name}

    @app.post("/api/maps/{name}/load", summary="play a saved map from its start")
    def load_saved(name: str) -> dict[str, Any]:
        try:
            return sandbox.load_named_map(name).to_dict()
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None
        except (MapError, EditError) as e:
            raise _refused(e) from None

    # --- objects ------------------------------------------------------------------------

    @app.get("/api/objects", summary="obstacles and targets with their ids")
    def list_objects() -> list[dict[str, Any]]:
        return sandbox.objects()

    @app.post("/api/objects", status_code=201, summary="add a cylinder, wall or target")
    def add_object(body: ObjectIn) -> dict[str, Any]:
        fields = body.model_dump(exclude={"kind"}, exclude_none=True)
        try:
            return sandbox.add_object(body.kind, fields)
        except EditError as e:
            raise _refused(e) from None

    @app.patch("/api/objects/{obj_id}", summary="move or resize an object")
    def patch_object(obj_id: int, body: ObjectPatch) -> dict[str, Any]:
        try:
            return sandbox.update_object(obj_id, body.model_dump(exclude_none=True))
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None
        except EditError as e:
            raise _refused(e) from None

    @app.delete("/api/objects/{obj_id}", status_code=204, summary="delete an object")
    def delete_object(obj_id: int) -> None:
        try:
            sandbox.delete_object(obj_id)
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None

    @app.delete("/api/objects", status_code=204, summary="delete every obstacle and target")
    def clear_objects() -> None:
        sandbox.clear()

    # --- world, playback, policies --------------------------------------------------------

    @app.get("/api/state", summary="counters, pose, playback and objects at the latest frame")
    def get_state() -> dict[str, Any]:
        return sandbox.state()

    @app.post("/api/playback", summary="play, pause, step, reset or set the speed")
    def playback(body: PlaybackIn) -> dict[str, Any]:
        if body.action == "speed" and body.speed is None:
            raise HTTPException(422, "speed: required with action 'speed'")
        sandbox.playback(body.action, body.speed)
        return {"playing": sandbox.loop.playing, "speed": sandbox.loop.speed}

    @app.get("/api/policies", summary="the policy menu and the one in control")
    def policies() -> dict[str, Any]:
        return {"current": sandbox.snapshot().policy, "available": sandbox.policy_names()}

    @app.put("/api/policy", summary="hand control to a policy of the menu")
    def set_policy(body: PolicyIn) -> dict[str, str]:
        menu = sandbox.policy_names()
        if body.name not in menu:
            raise HTTPException(404, f"name: unknown policy {body.name!r}, expected one of {menu}")
        try:
            sandbox.set_policy(body.name)
        except PolicyError as e:
            raise _refused(e) from None
        return {"current": body.name}

    # --- training runs -------------------------------------------------------------------

    @app.post("/api/runs", status_code=201, summary="start a training run (one at a time)")
    def start_run(body: RunIn) -> dict[str, Any]:
        try:
            request = RunRequest(body.config, body.reward, body.minutes)
            if body.init_from is not None:  # train on this map
                request = fine_tune_request(sandbox, body.init_from, body.minutes, body.map_fraction,
                                            body.reward)  # fmt: skip
            info = sandbox.start_run(request, body.name)
        except RunConflict as e:
            raise HTTPException(409, str(e)) from None
        except RunError as e:
            raise _refused(e) from None
        return info.to_dict()

    @app.get("/api/runs", summary="every run of this data dir")
    def list_runs() -> list[dict[str, Any]]:
        return [r.to_dict() for r in sandbox.runs.runs()]

    def _run(name: str) -> RunInfo:
        try:
            return sandbox.runs.get(name)
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None

    @app.get("/api/runs/{name}", summary="one run's record")
    def get_run(name: str) -> dict[str, Any]:
        return _run(name).to_dict()

    @app.post("/api/runs/{name}/stop", summary="stop a run (SIGINT, then SIGKILL after a grace time)")
    def stop_run(name: str) -> dict[str, Any]:
        _run(name)
        return sandbox.runs.stop(name).to_dict()

    @app.get("/api/runs/{name}/metrics", summary="metrics.jsonl as server-sent events, live")
    async def run_metrics(name: str, follow: bool = True) -> StreamingResponse:
        _run(name)

        async def events() -> AsyncIterator[str]:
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

        return StreamingResponse(events(), media_type="text/event-stream")

    return app
