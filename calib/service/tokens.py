"""API tokens: ``<id>.<secret>``, shown once when made; the registry keeps only a salted hash of the secret.

A request's token is looked up by its id and its secret checked against the hash (HMAC-SHA256 keyed with a
salt of its own, compared in constant time: the secret is 32 random bytes, so a work factor would add nothing
but ~5 ms to every request; tokens made with PBKDF2 before still authenticate). An unknown id, a revoked token
and a wrong secret cost the same work: one lookup and one HMAC, so their answers' timing says nothing. A
revoked token stays listed, with the time it was revoked, and no longer authenticates. Roles are ordered, each
allowed what those before it are
(:data:`calib.service.registry.ROLES`: read < calibrate < admin).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from sqlalchemy import select

from calib.core.errors import Conflict, InputError, NotFound, check_choice

from .pages import Page, after_oldest_first, cut
from .registry import RECORD_ID, ROLES, Registry, Token, new_id, now

SCHEME = "hmac_sha256"
LEGACY = "pbkdf2_sha256"
"""The scheme of tokens made before (PBKDF2-HMAC-SHA256, its rounds in the hash), still checked."""
DUMMY_SALT = "00" * 16
"""What an unknown or revoked token's secret is hashed with, so that it costs what a known one does."""
NAME_LENGTH = 128
TOKEN_ID = RECORD_ID
"""What :func:`create` makes a token's id of. Anything else is no token before it reaches the database: a NUL
character, which SQLite compares and PostgreSQL refuses in a query (an error, not "no such token"), among them."""


def _digest(secret: str, salt: bytes) -> str:
    return hmac.new(salt, secret.encode(), hashlib.sha256).hexdigest()


def _matches(secret: str, salt_hex: str, stored: str) -> bool:
    """Whether ``secret`` hashes to ``stored`` (either scheme), compared in constant time."""
    scheme, _, rest = stored.partition("$")
    salt = bytes.fromhex(salt_hex)
    if scheme == LEGACY:
        iterations, _, expected = rest.partition("$")
        actual = hashlib.pbkdf2_hmac("sha256", secret.encode(), salt, int(iterations)).hex()
    else:
        expected, actual = rest, _digest(secret, salt)
    return hmac.compare_digest(actual, expected) and scheme in (SCHEME, LEGACY)


def allows(role: str, needed: str) -> bool:
    """Whether a token of ``role`` may do what needs ``needed``."""
    return ROLES.index(role) >= ROLES.index(needed)


def create(registry: Registry, name: str, role: str) -> tuple[str, dict]:
    """A new token of ``role`` named ``name`` (who or what holds it): the token, to hand over once, and its
    record (id, name, role, created_at, revoked_at: no secret)."""
    check_choice(role, ROLES, "token role")
    name = (name or "").strip()
    if not name or len(name) > NAME_LENGTH or not name.isprintable():
        raise InputError(f"a token's name must be 1 to {NAME_LENGTH} printable characters, got {name[:40]!r}")
    token_id, secret, salt = new_id(), secrets.token_urlsafe(32), secrets.token_bytes(16)
    row = Token(id=token_id, name=name, role=role, salt=salt.hex(),
                hash=f"{SCHEME}${_digest(secret, salt)}", created_at=now())
    with registry.session() as session, session.begin():
        session.add(row)
    return f"{token_id}.{secret}", row.record()


def authenticate(registry: Registry, token: str) -> Token | None:
    """The token row ``token`` names, if its secret is right and it is not revoked; else ``None``."""
    token_id, dot, secret = (token or "").partition(".")
    if not dot or not TOKEN_ID.fullmatch(token_id) or not secret:
        return None
    with registry.session() as session:
        row = session.get(Token, token_id)
    usable = row is not None and row.revoked_at is None
    salt, stored = (row.salt, row.hash) if row is not None and usable else (DUMMY_SALT, f"{SCHEME}${'0' * 64}")
    right = _matches(secret, salt, stored)          # the same work whether or not the token is there
    return row if usable and right else None


def listed(registry: Registry, page: Page | None = None) -> list[dict]:
    """Every token's record, oldest first (no secrets: the registry has none)."""
    return listed_page(registry, page or Page(limit=10**9))[0]


def listed_page(registry: Registry, page: Page) -> tuple[list[dict], str | None]:
    """A page of the tokens' records, oldest first, and the cursor after it."""
    with registry.session() as session:
        rows = list(session.scalars(after_oldest_first(select(Token), Token.created_at, Token.id, page)))
    kept, cursor = cut(rows, page, lambda row: (row.created_at, row.id))
    return [row.record() for row in kept], cursor


def revoke(registry: Registry, token_id: str) -> dict:
    """Revoke the token ``token_id``; its record, with ``revoked_at``. Revoking a revoked token is refused."""
    with registry.session() as session, session.begin():
        row = session.get(Token, token_id) if TOKEN_ID.fullmatch(token_id) else None
        if row is None:
            raise NotFound(f"no token {token_id[:40]!r} (see 'calib token list')")
        if row.revoked_at is not None:
            raise Conflict(f"token {token_id!r} was revoked already, at {row.record()['revoked_at']}")
        row.revoked_at = now()
        return row.record()


__all__ = ["ROLES", "allows", "authenticate", "create", "listed", "revoke"]
