"""Signed plans: HMAC-SHA256 over a canonical encoding of the plan (stdlib only).

The canonical encoding is the plan's JSON form (:meth:`Plan.to_dict`) without ``signature``, with
sorted keys, no spaces and ASCII escapes, so the console and the robot compute the same bytes
whatever order or spacing the document travelled in. The signature travels in the plan as
``"signature": "hmac-sha256:<64 hex digits>"``. A robot with the key rejects plans that are
unsigned, signed with another key or changed after signing; replays of older plans are caught by
their ``plan_id``/``revision``/``created_at`` (see :mod:`runtime.service`), which are signed too.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol, TypeVar

from gridcourier.errors import ConfigError, PlanError
from gridcourier.protocol import parse_time
from gridcourier.untrusted import read_bounded


class Signable(Protocol):
    """What can be signed: a plan or a job (a frozen dataclass with these)."""

    @property
    def signature(self) -> str | None: ...

    @property
    def created_at(self) -> str | None: ...

    def to_dict(self) -> dict[str, Any]: ...


S = TypeVar("S", bound=Signable)


def _what(document: Signable) -> str:
    """What the document is called in an error: a job, a lease, a checkpoint, else a plan."""
    name = type(document).__name__
    return name.lower() if name in ("Job", "Lease", "Checkpoint") else "plan"


SCHEME = "hmac-sha256"
#: Shortest key accepted, in bytes.
MIN_KEY_BYTES = 16


def canonical(plan: Signable) -> bytes:
    """The bytes that are signed."""
    data = plan.to_dict()
    data.pop("signature", None)
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode("ascii")


def signature_of(plan: Signable, key: bytes) -> str:
    """The signature ``plan`` should carry under ``key``."""
    return f"{SCHEME}:{hmac.new(key, canonical(plan), hashlib.sha256).hexdigest()}"


def sign(plan: S, key: bytes) -> S:
    """``plan`` (or a job) with its signature."""
    signed: S = replace(plan, signature=signature_of(plan, key))  # type: ignore[type-var]
    return signed


def verify(plan: Signable, key: bytes) -> None:
    """Raise PlanError unless ``plan`` (or a job) carries a good signature under ``key``."""
    what = _what(plan)
    if not plan.signature:
        raise PlanError(f"{what} is not signed, and this robot accepts only signed {what}s")
    if not plan.signature.startswith(f"{SCHEME}:"):
        raise PlanError(f"{what} signature must start with {SCHEME}:")
    # compared as bytes: compare_digest refuses a str with non-ASCII characters (a TypeError)
    given = plan.signature.encode("utf-8", "surrogatepass")
    if not hmac.compare_digest(given, signature_of(plan, key).encode("ascii")):
        raise PlanError(f"{what} signature does not match: changed after signing, or signed with another key")
    if plan.created_at is None or parse_time(plan.created_at) is None:
        raise PlanError(f"signed {what} has no readable created_at, so a replay of it could not be "
                        "told apart")


def check_private(path: str | os.PathLike[str], what: str) -> None:
    """ConfigError unless only the owner can read ``path`` (as ssh insists for its keys)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise ConfigError(f"{what} file {str(path)!r} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} file {str(path)!r}: {exc.strerror}") from None
    if mode & 0o077:
        raise ConfigError(f"{what} file {str(path)!r} can be read by others (mode {stat.S_IMODE(mode):o}); "
                          f"make it private: chmod 600 {path}")


def read_secret(path: str | os.PathLike[str], what: str) -> str:
    """A password or token from a file only its owner can read (UTF-8, surrounding whitespace
    removed; at most 4 KiB); ConfigError naming the problem."""
    check_private(path, what)
    raw = read_bounded(path, what, 4096, ConfigError)
    try:
        secret = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ConfigError(f"{what} file {str(path)!r} is not UTF-8") from None
    if not secret:
        raise ConfigError(f"{what} file {str(path)!r} is empty")
    return secret


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file (the key is the file's bytes, surrounding whitespace removed); owner-only."""
    p = Path(path)
    check_private(p, "key")
    key = read_bounded(p, "key", 4096, ConfigError).strip()
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"key file {str(p)!r} holds {len(key)} bytes; a key needs at least {MIN_KEY_BYTES}")
    return key
