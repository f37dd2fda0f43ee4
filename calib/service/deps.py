"""The routes' dependencies: the application's registry, capture store and job runner, and the caller's token.

:func:`create_app <calib.service.app.create_app>` keeps what the routes share on ``app.state``; a route names
what it needs by the ``Annotated`` aliases here. Authentication is a dependency too: :func:`require_role`, given
to a router or a route, refuses a request without a good token (401) or with a role below ``role`` (403).
"""

from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request, params
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from . import tokens
from .jobs import JobRunner
from .registry import Registry, Token
from .store import CaptureStore

bearer = HTTPBearer(auto_error=False, description="a token made by 'calib token create'")


# The application's objects: async, since they only read app.state (a plain def would be run in a thread).

async def registry_of(request: Request) -> Registry:
    """The application's registry (``app.state.registry``)."""
    return request.app.state.registry


async def store_of(request: Request) -> CaptureStore:
    """The application's capture store (``app.state.store``)."""
    return request.app.state.store


async def runner_of(request: Request) -> JobRunner:
    """The application's job runner (``app.state.runner``)."""
    return request.app.state.runner


async def upload_limit_of(request: Request) -> int:
    """The largest upload accepted, in bytes (``--max-upload-mb``)."""
    return request.app.state.max_upload_bytes


async def version_of(request: Request) -> str:
    """The installed version the service reports (``app.state.version``)."""
    return request.app.state.version


RegistryDep = Annotated[Registry, Depends(registry_of)]
StoreDep = Annotated[CaptureStore, Depends(store_of)]
RunnerDep = Annotated[JobRunner, Depends(runner_of)]
UploadLimit = Annotated[int, Depends(upload_limit_of)]
Version = Annotated[str, Depends(version_of)]


def caller(request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
           registry: RegistryDep) -> Token:
    """The token of the request (a plain def: checking its hash is work for a thread); 401 if there is none
    or it is unknown or revoked."""
    if credentials is None:
        raise HTTPException(401, "no bearer token: send the header 'Authorization: Bearer TOKEN'",
                            headers={"WWW-Authenticate": "Bearer"})
    token = tokens.authenticate(registry, credentials.credentials)
    if token is None:
        raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
    request.state.token_id = token.id           # the request's log line names the token (never its secret)
    return token


Caller = Annotated[Token, Depends(caller)]
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=128,
                                               description="a key of the request: a retry with the same key (from "
                                                           "the same token) answers the job the first made")]


def require_role(role: str) -> params.Depends:
    """A dependency (``Depends``) that lets through a token of ``role`` or above, else answers 403. The caller
    is looked up once a request, however many of these a route has (a router's and its own)."""
    def check(token: Caller) -> Token:
        if not tokens.allows(token.role, role):
            raise HTTPException(403, f"a {token.role!r} token may not do this: it needs the role {role!r}"
                                     f"{' or above' if role != 'admin' else ''}")
        return token

    check.__name__ = check.__qualname__ = f"require_{role}"
    return Depends(check)


__all__ = ["Caller", "IdempotencyKey", "RegistryDep", "RunnerDep", "StoreDep", "UploadLimit", "Version", "bearer",
           "caller", "registry_of", "require_role", "runner_of", "store_of", "upload_limit_of", "version_of"]
