"""What the service labels with: the bundle's labels, the policy's actions and their angles."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from scenepolicy.actions import ACTIONS, ANGLES
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.deps import authenticated, get_core
from scenepolicy.service.schemas import LabelsResponse, error_responses

router = APIRouter(tags=["info"])


@router.get("/v1/labels", operation_id="getLabels", response_model=LabelsResponse, responses=error_responses("unauthorized"),
            summary="Labels, actions and angles of the served bundle", dependencies=[Depends(authenticated)])
def get_labels(core: Annotated[ServiceCore, Depends(get_core)]):
    return {"labels": list(core.runtime.labels), "actions": list(ACTIONS), "angles_deg": list(ANGLES),
            "bundle": core.runtime.describe()}
