"""The HTTP API, assembled: ``create_app`` builds the service core and includes the routers of
``service.routes`` (one per resource), the exception handlers (``service.handlers``), the ASGI
middleware (``service.middleware``) and the schema's examples (``service.openapi``). The routes'
dependencies are in ``service.deps``.

Run with ``scenepolicy serve --bundle DIR`` or ``uvicorn --factory scenepolicy.service.app:create_app``
(settings from ``SCENEPOLICY_*`` environment variables)."""

from __future__ import annotations

import asyncio
import contextlib

import anyio
from fastapi import FastAPI, Security
from fastapi.routing import APIRoute
from starlette.formparsers import MultiPartParser

from scenepolicy.service import handlers, openapi, protocol
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.deps import api_key
from scenepolicy.service.fairshare import FairQueue
from scenepolicy.service.middleware import (BodyBudgetMiddleware, BodyLimitMiddleware, ConnectionCloseMiddleware,
                                            FramingMiddleware, MetricsMiddleware, SideRouteKeyMiddleware)
from scenepolicy.service.routes import bench_echo, docs, fleet, health, labels, maps, nodes
from scenepolicy.service.runtime import Runtime
from scenepolicy.service.settings import Settings
from scenepolicy.service.store import BaseStore
from scenepolicy.versions import API_VERSION

SMALL_FRAME_PLACES = 2  # fair-queue places kept for camera-sized frames

DESCRIPTION = (
    "Labels each node of a robot's topological map with its scene type. A DQN policy decides per node: "
    "inherit the previous label, or rotate by -60/-30/0/+30/+60 degrees and classify. Angles: negative = "
    "counter-clockwise, positive = clockwise, seen from above. Every error answers "
    "`{\"error\": code, \"detail\": ...}` and leaves the robot's session unchanged."
)


def operation_id(route: APIRoute) -> str:
    """The routes of the schema name their ``operation_id`` (``postNode``...); others get their name."""
    return route.name


@contextlib.asynccontextmanager
async def _lifespan(app: FastAPI):
    protocol.quiet_accept_errors(asyncio.get_running_loop())  # no traceback per accept that found no descriptor
    yield
    app.state.core.close()


def create_app(settings: Settings | None = None, runtime: Runtime | None = None, store: BaseStore | None = None) -> FastAPI:
    settings = settings or Settings()
    core = ServiceCore(settings, runtime=runtime, store=store)
    app = FastAPI(title="scenepolicy", version=API_VERSION, description=DESCRIPTION,
                  lifespan=_lifespan, docs_url=None, redoc_url=None, generate_unique_id_function=operation_id)
    app.state.core = core
    app.state.ops_limiter = anyio.CapacityLimiter(2)  # /readyz's own threads
    steps = core.steps
    app.state.frames = FairQueue(settings.max_frames_in_progress or 2 * (steps.decoding.n + steps.inference.n))
    app.state.small_frames = FairQueue(SMALL_FRAME_PLACES)  # kept for camera-sized frames (routes/nodes.py)
    core.metrics.watch_slots({"frames": app.state.frames, "small_frames": app.state.small_frames})
    handlers.install(app)
    openapi.install(app)
    app.add_middleware(ConnectionCloseMiddleware, metrics=core.metrics)  # innermost: sees the routes' own reads
    app.add_middleware(BodyBudgetMiddleware, budget_bytes=settings.max_body_bytes_in_flight)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)  # a body over the limit: 413 first
    app.add_middleware(SideRouteKeyMiddleware, auth=core.auth, public_docs=settings.public_docs,
                       metrics_key=settings.metrics_key, openapi_url=app.openapi_url)
    app.add_middleware(FramingMiddleware)
    app.add_middleware(MetricsMiddleware, metrics=core.metrics)
    MultiPartParser.spool_max_size = settings.max_body_bytes  # an image part stays in memory, in the bodies' budget
    # every route but the ops ones takes a key, so the schema always declares the key schemes (a
    # client generated from a keyless server's schema can still send one); without keys the
    # schema marks them optional (service.openapi) and the dependency lets every request through
    for router in (nodes.router, maps.router, labels.router):
        app.include_router(router, dependencies=[Security(api_key)])
    fleet.install(app, core)  # /v1/robots (keyed) and the fleet page /ui
    app.include_router(health.router)
    app.include_router(docs.router)
    bench_echo.install(app, settings.bench_endpoints)
    return app
