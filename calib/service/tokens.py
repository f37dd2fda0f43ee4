"""API tokens: ``<id>.<secret>``, shown once when made; the registry keeps only a salted hash of the secret.

A request's token is looked up by its id and its secret checked against the hash (PBKDF2-HMAC-SHA256 with
a salt of its own, compared in constant time); a revoked token stays listed, with the time it was revoked,
and no longer authenticates. Roles are ordered, each allowed what those before it are
(:data:`calib.service.registry.ROLES`: read < calibrate < admin).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from sqlalchemy import select

from calib.core.errors import Conflict, InputError, NotFound, check_choice

from .registry import RECORD_ID, ROLES, Registry, Token, new_id, now

SCHEME = "pbkdf2_sha256"
ITERATIONS = 20_000
"""PBKDF2 rounds. The secret is 32 random bytes, so its strength is not the hash's work factor: the rounds only
slow a guess at a stolen hash further, and every request pays them once."""
NAME_LENGTH = 128
TOKEN_ID = RECORD_ID
"""What :func:`create` makes a token's id of. Anything else is no token before it reaches the database: a NUL
character, which SQLite compares and PostgreSQL refuses in a query (an error, not "no such token"), among them."""


def _digest(secret: str, salt: bytes, iterations: int) -> str:
    return hashlib.pbkdf2_hmac("sha256", secret.encode(), salt, iterations).hex()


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
                hash=f"{SCHEME}${ITERATIONS}${_digest(secret, salt, ITERATIONS)}", created_at=now())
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
    if row is None or row.revoked_at is not None:
        return None
    scheme, _, rest = row.hash.partition("$")
    iterations, _, expected = rest.partition("$")
    if scheme != SCHEME:
        return None
    actual = _digest(secret, bytes.fromhex(row.salt), int(iterations))
    return row if hmac.compare_digest(actual, expected) else None


def listed(registry: Registry) -> list[dict]:
    """Every token's record, oldest first (no secrets: the registry has none)."""
    with registry.session() as session:
        return [row.record() for row in session.scalars(select(Token).order_by(Token.created_at, Token.id))]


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
