"""Operations: liveness, readiness and Prometheus metrics. No API key (probes and scrapers)."""

from __future__ import annotations

from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, Response

from scenepolicy.service.core import ServiceCore
from scenepolicy.service.deps import get_core
from scenepolicy.service.schemas import ReadyResponse

router = APIRouter(tags=["ops"])


@router.get("/healthz", operation_id="getHealth", summary="Liveness")
async def get_health():
    return {"status": "ok"}


@router.get("/readyz", operation_id="getReadiness", response_model=ReadyResponse,
            summary="Readiness: bundle loaded, warmed up, store reachable",
            responses={503: {"model": ReadyResponse, "description": "not ready (see detail)"}})
async def get_readiness(request: Request, core: Annotated[ServiceCore, Depends(get_core)]):
    # its own small thread budget: requests waiting for busy robots never delay readiness probes
    info = await anyio.to_thread.run_sync(core.readiness, limiter=request.app.state.ops_limiter)
    return JSONResponse(info, status_code=200 if info["ready"] else 503)


@router.get("/metrics", operation_id="getMetrics", response_class=Response, summary="Prometheus metrics")
def get_metrics(core: Annotated[ServiceCore, Depends(get_core)]):
    return Response(core.metrics.render(), media_type=core.metrics.content_type)
