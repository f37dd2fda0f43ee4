"""``GET /healthz``, ``/readyz`` and ``/metrics``: whether the service answers, whether it is ready for work, and
its Prometheus metrics; no token needed (a deployment keeps ``/metrics`` on its own network)."""

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from sqlalchemy import text

from ..deps import RegistryDep, RunnerDep, Version
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, response_model_exclude_none=True)
def healthz(registry: RegistryDep, version: Version) -> dict:
    """`ok` and the installed version, once the database has answered a query: the process is alive."""
    with registry.engine.connect() as connection:
        connection.execute(text("SELECT 1"))
    return {"status": "ok", "version": version}


@router.get("/readyz", response_model=Health, responses={503: {"model": Health, "description": "not ready: why"}})
def readyz(registry: RegistryDep, runner: RunnerDep, version: Version) -> Response:
    """`ready` when the database answers, the job dispatcher runs and the server is not draining (a load
    balancer sends work here), with this server's `instance` (the name on its jobs' leases); 503 with the
    reason otherwise."""
    try:
        with registry.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception as exc:                 # the database unreachable: not ready, said why
        return JSONResponse({"status": f"not ready: the registry does not answer ({type(exc).__name__})",
                             "version": version}, status_code=503)
    problem = runner.not_ready()
    if problem:
        return JSONResponse({"status": f"not ready: {problem}", "version": version}, status_code=503)
    return JSONResponse({"status": "ready", "version": version, "instance": runner.instance})


@router.get("/metrics", include_in_schema=False)
def metrics(request: Request) -> Response:
    """The server's metrics in Prometheus' text format (:class:`calib.service.observe.Metrics`)."""
    body, kind = request.app.state.metrics.exposition()
    return Response(body, media_type=kind)
