"""``GET /``: the dashboard's page (:mod:`calib.service.dashboard`); no token needed, and not in the schema."""

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

router = APIRouter(tags=["dashboard"])


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def dashboard_page(request: Request) -> HTMLResponse:
    """The page and its headers, as :func:`calib.service.dashboard.page` made them when the app was created."""
    html, headers = request.app.state.dashboard
    return HTMLResponse(html, headers=headers)
