"""Cursor pagination for every list the API answers: ``?limit=N`` (1 to :data:`MAX_LIMIT`) and ``?cursor=C``.

A list's body stays a JSON array, at most ``limit`` long; where more follow, the answer carries
``Link: <...?cursor=C&limit=N>; rel="next"`` (RFC 8288) and ``X-Next-Cursor: C``. A cursor is the position
after the page's last row, ``(created_at, id)`` (or ``id`` alone for a list in the order of ids), opaque to
clients (URL-safe base64): it stays right while rows are added, where an offset would skip or repeat them.
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import re
from dataclasses import dataclass
from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import Query, Request, Response
from sqlalchemy import and_, or_

from calib.core.errors import InputError

DEFAULT_LIMIT = 100
MAX_LIMIT = 1000
ROW_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")


@dataclass(frozen=True)
class Page:
    """A request's page: how many rows, and after which (``None``: from the first)."""

    limit: int
    after: tuple[dt.datetime | None, str] | None = None


def encode(created_at: dt.datetime | None, row_id: str) -> str:
    """The cursor after a row of ``created_at`` (``None``: a list by id alone) and ``row_id``."""
    stamp = created_at.isoformat() if created_at is not None else ""
    return base64.urlsafe_b64encode(f"{stamp}|{row_id}".encode()).decode().rstrip("=")


def decode(cursor: str) -> tuple[dt.datetime | None, str]:
    """The position a cursor names; :class:`InputError` for one this server did not write."""
    try:
        text = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        stamp, _, row_id = text.partition("|")
        when = dt.datetime.fromisoformat(stamp) if stamp else None
        if when is not None:
            if when.tzinfo is None:
                raise ValueError("no time zone")
            when = when.astimezone(dt.UTC)
    except (binascii.Error, UnicodeDecodeError, ValueError, OverflowError):
        raise InputError("cursor is not one this server wrote: take it from the last answer's Link or "
                         "X-Next-Cursor header") from None
    if not ROW_ID.fullmatch(row_id):
        raise InputError("cursor is not one this server wrote: take it from the last answer's Link or "
                         "X-Next-Cursor header")
    return when, row_id


def page_of(limit: Annotated[int, Query(ge=1, le=MAX_LIMIT, description="rows at most")] = DEFAULT_LIMIT,
            cursor: Annotated[str | None, Query(max_length=200, pattern=r"^[A-Za-z0-9_-]+$",
                                                description="where the last page ended (its Link header)")] = None,
            ) -> Page:
    """The route's page (a FastAPI dependency of every list)."""
    return Page(limit=limit, after=None if cursor is None else decode(cursor))


def after_newest_first(query: Any, created: Any, ident: Any, page: Page) -> Any:
    """``query`` ordered newest first (then by id) from the page's position, one row more than the page (to
    know whether another follows)."""
    if page.after is not None:
        when, row_id = page.after
        query = query.where(or_(created < when, and_(created == when, ident > row_id)))
    return query.order_by(created.desc(), ident).limit(page.limit + 1)


def after_oldest_first(query: Any, created: Any, ident: Any, page: Page) -> Any:
    """``query`` ordered oldest first (then by id) from the page's position, one row more than the page."""
    if page.after is not None:
        when, row_id = page.after
        query = query.where(or_(created > when, and_(created == when, ident > row_id)))
    return query.order_by(created, ident).limit(page.limit + 1)


def cut(rows: list[Any], page: Page, position: Any) -> tuple[list[Any], str | None]:
    """The page's rows (of the ``limit + 1`` fetched) and the cursor after them where more follow;
    ``position(row)`` is a row's ``(created_at, id)``."""
    if len(rows) <= page.limit:
        return rows, None
    kept = rows[: page.limit]
    return kept, encode(*position(kept[-1]))


def linked(request: Request, response: Response, page: Page, cursor: str | None) -> None:
    """The ``Link`` and ``X-Next-Cursor`` headers of a page that has a next one."""
    if cursor is None:
        return
    params = [(k, v) for k, v in request.query_params.multi_items() if k not in ("cursor", "limit")]
    params += [("cursor", cursor), ("limit", str(page.limit))]
    url = f"{request.app.root_path}{request.url.path}?{urlencode(params)}"
    response.headers["Link"] = f'<{url}>; rel="next"'
    response.headers["X-Next-Cursor"] = cursor


__all__ = ["DEFAULT_LIMIT", "MAX_LIMIT", "Page", "after_newest_first", "after_oldest_first", "cut", "decode",
           "encode", "linked", "page_of"]
