"""``/tokens``: list, make and revoke the API's tokens (``admin``)."""

from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response

from .. import tokens
from ..deps import RegistryDep, require_role
from ..pages import Page, linked, page_of
from ..schemas import AUTH_ERRORS, NewToken, RecordId, TokenRecord, TokenRequest, errors

router = APIRouter(tags=["tokens"], dependencies=[require_role("admin")], responses=AUTH_ERRORS)


@router.get("/tokens", response_model=list[TokenRecord], responses=errors({422: "a malformed cursor"}))
def list_tokens(registry: RegistryDep, request: Request, response: Response,
                page: Annotated[Page, Depends(page_of)]) -> list[dict]:
    """The tokens, oldest first (no secrets); `limit` at a time (more: the `Link` header's next page)."""
    records, cursor = tokens.listed_page(registry, page)
    linked(request, response, page, cursor)
    return records


@router.post("/tokens", status_code=201, response_model=NewToken,
             responses=errors({422: "an unknown role, or a name that is not 1 to 128 printable characters"},
                             ))
def create_token(request: TokenRequest, registry: RegistryDep, response: Response, http: Request) -> dict:
    """A new token: the answer holds it, once (only its salted hash is kept), and is never cached."""
    token, record = tokens.create(registry, request.name, request.role)
    response.headers["Cache-Control"] = "no-store"
    response.headers["Location"] = f"{http.app.root_path}/api/v1/tokens/{record['id']}"
    return dict(record, token=token)


@router.delete("/tokens/{token_id}", response_model=TokenRecord,
               responses=errors({404: "no such token", 409: "a token revoked already"}))
def revoke_token(token_id: RecordId, registry: RegistryDep) -> dict:
    return tokens.revoke(registry, token_id)


__all__ = ["router"]
