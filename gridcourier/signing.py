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
from dataclasses import replace
from pathlib import Path

from gridcourier.errors import ConfigError, PlanError
from gridcourier.protocol import Plan

SCHEME = "hmac-sha256"
#: Shortest key accepted, in bytes.
MIN_KEY_BYTES = 16


def canonical(plan: Plan) -> bytes:
    """The bytes that are signed."""
    data = plan.to_dict()
    data.pop("signature", None)
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode("ascii")


def signature_of(plan: Plan, key: bytes) -> str:
    """The signature ``plan`` should carry under ``key``."""
    return f"{SCHEME}:{hmac.new(key, canonical(plan), hashlib.sha256).hexdigest()}"


def sign(plan: Plan, key: bytes) -> Plan:
    """``plan`` with its signature."""
    return replace(plan, signature=signature_of(plan, key))


def verify(plan: Plan, key: bytes) -> None:
    """Raise PlanError unless ``plan`` carries a good signature under ``key``."""
    if not plan.signature:
        raise PlanError("plan is not signed, and this robot accepts only signed plans")
    if not plan.signature.startswith(f"{SCHEME}:"):
        raise PlanError(f"plan signature must start with {SCHEME}:")
    if not hmac.compare_digest(plan.signature, signature_of(plan, key)):
        raise PlanError("plan signature does not match: changed after signing, or signed with another key")


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file (the key is the file's bytes, surrounding whitespace removed)."""
    p = Path(path)
    try:
        key = p.read_bytes().strip()
    except FileNotFoundError as exc:
        raise ConfigError(f"key file {str(p)!r} does not exist") from exc
    except OSError as exc:
        raise ConfigError(f"cannot read key file {str(p)!r}: {exc.strerror}") from exc
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"key file {str(p)!r} holds {len(key)} bytes; a key needs at least {MIN_KEY_BYTES}")
    return key
