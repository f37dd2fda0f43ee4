"""``GET /healthz``: whether the service answers and reaches its database; no token needed."""

from fastapi import APIRouter
from sqlalchemy import text

from ..deps import RegistryDep, Version
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(registry: RegistryDep, version: Version) -> dict:
    """`ok` and the installed version, once the database has answered a query."""
    with registry.engine.connect() as connection:
        connection.execute(text("SELECT 1"))
    return {"status": "ok", "version": version}
