"""A self-hostable server with jsonblob.com's HTTP interface, on Starlette and uvicorn.

=========  =========================  ==========================================================
method     path                       answer
=========  =========================  ==========================================================
POST       /api/jsonBlob              201, ``Location: <base>/api/jsonBlob/<id>``, the blob
GET        /api/jsonBlob/<id>         200 and the blob (``ETag``; 304 for a matching
                                      ``If-None-Match``), or 404
PUT        /api/jsonBlob/<id>         200 and the new blob, or 404
DELETE     /api/jsonBlob/<id>         200, or 404
HEAD       /api/jsonBlob/<id>         GET's status and headers, no body; never writes
GET        /health                    200 ``{"status": "ok"}`` once the store answers, else 503
=========  =========================  ==========================================================

As jsonblob.com does, a created blob's id is also in ``X-jsonblob`` (and ``X-jsonblob-id``), and
browser clients are answered with CORS headers (``--cors-origin``; with a write token ``*`` by
default, since the API uses no cookies and every write needs the token), the ids and ``ETag``
exposed.

Beyond jsonblob: blobs persist in SQLite (nothing expires), bodies over ``max_bytes`` get 413,
bodies that are not JSON get 400, a write's ``Content-Type`` must be ``application/json`` when
it has one (415: a cross-site form or ``text/plain`` POST is not), and with a write token POST,
PUT and DELETE need ``Authorization: Bearer <token>`` (401 without one, 403 with a wrong one).
Without a token the server listens on loopback only, sends no CORS headers unless told to, and
refuses every write that a browser made from another origin (403). ``max_blobs`` and
``max_total_bytes`` cap what it stores (507 with the reason). This module owns the starlette and
uvicorn imports.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import hmac
import ipaddress
import logging
import os
import secrets
import socket
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.cors import CORSMiddleware
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

from gridcourier.errors import ConfigError, GridcourierError, PlanError
from gridcourier.signing import read_secret
from gridcourier.untrusted import load_json

log = logging.getLogger(__name__)

#: Largest blob accepted by default, in bytes.
DEFAULT_MAX_BYTES = 1_000_000

#: Most blobs stored, by default.
DEFAULT_MAX_BLOBS = 1000

#: Most bytes stored in all, by default.
DEFAULT_MAX_TOTAL_BYTES = 200_000_000


class StoreFull(GridcourierError, OSError):
    """The store holds as many blobs, or bytes, as it may (HTTP 507)."""


class BlobStore:
    """Blobs in one SQLite file (``:memory:`` for none); safe to share between threads."""

    def __init__(self, path: str | Path) -> None:
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("CREATE TABLE IF NOT EXISTS blobs (id TEXT PRIMARY KEY, body BLOB NOT NULL, "
                         "created REAL NOT NULL, updated REAL NOT NULL)")

    def get(self, blob_id: str) -> bytes | None:
        """The body of ``blob_id``, or None."""
        with self._lock:
            row = self._db.execute("SELECT body FROM blobs WHERE id = ?", (blob_id,)).fetchone()
        return None if row is None else bytes(row[0])

    def create(self, body: bytes, *, max_blobs: int | None = None, max_total_bytes: int | None = None) -> str:
        """Store a new blob; return its id. StoreFull when it would pass a cap."""
        blob_id = secrets.token_hex(12)
        now = time.time()
        with self._lock:
            self._check_room(len(body), 1, max_blobs, max_total_bytes)
            self._db.execute("INSERT INTO blobs VALUES (?, ?, ?, ?)", (blob_id, body, now, now))
        return blob_id

    def update(self, blob_id: str, body: bytes, *, max_total_bytes: int | None = None) -> bool:
        """Replace a blob's body; False if there is no such blob. StoreFull past the byte cap."""
        with self._lock:
            row = self._db.execute("SELECT LENGTH(body) FROM blobs WHERE id = ?", (blob_id,)).fetchone()
            if row is None:
                return False
            self._check_room(len(body) - int(row[0]), 0, None, max_total_bytes)
            cur = self._db.execute("UPDATE blobs SET body = ?, updated = ? WHERE id = ?",
                                   (body, time.time(), blob_id))
        return cur.rowcount == 1

    def _check_room(self, more_bytes: int, more_blobs: int, max_blobs: int | None,
                    max_total_bytes: int | None) -> None:
        """StoreFull unless ``more_blobs`` and ``more_bytes`` fit under the caps (lock held)."""
        if max_blobs is None and max_total_bytes is None:
            return
        count, total = self._db.execute(
            "SELECT COUNT(*), COALESCE(SUM(LENGTH(body)), 0) FROM blobs").fetchone()
        if max_blobs is not None and count + more_blobs > max_blobs:
            raise StoreFull(f"the store holds {count} blobs, the most it may: delete some first")
        if max_total_bytes is not None and total + more_bytes > max_total_bytes:
            raise StoreFull(f"the store holds {total} bytes; with this blob it would pass its "
                            f"{max_total_bytes} bytes: delete some first")

    def delete(self, blob_id: str) -> bool:
        """Remove a blob; False if there was none."""
        with self._lock:
            cur = self._db.execute("DELETE FROM blobs WHERE id = ?", (blob_id,))
        return cur.rowcount == 1

    def close(self) -> None:
        """Close the database."""
        with self._lock:
            self._db.close()


def etag(body: bytes) -> str:
    """A strong ETag for ``body``."""
    return '"' + hashlib.sha256(body).hexdigest()[:32] + '"'


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"message": message}, status_code=status)


#: Seconds a client has to send the body it announced; a slow or stalled sender gets 408.
BODY_TIMEOUT_S = 10.0

#: Deepest nesting a stored blob may have (plans need 4).
MAX_BLOB_DEPTH = 32


def create_app(store: BlobStore, *, max_bytes: int = DEFAULT_MAX_BYTES, write_token: str | None = None,
               base_url: str = "http://127.0.0.1:8080", body_timeout_s: float = BODY_TIMEOUT_S,
               cors_origins: Sequence[str] | None = None, max_blobs: int = DEFAULT_MAX_BLOBS,
               max_total_bytes: int = DEFAULT_MAX_TOTAL_BYTES) -> Starlette:
    """The ASGI application over ``store``; ``Location`` headers are built from ``base_url``, never
    from the client's ``Host`` header. ``cors_origins`` None: ``*`` with a write token, none without."""
    base = base_url.rstrip("/")
    origins = list(cors_origins) if cors_origins is not None else (["*"] if write_token else [])

    def blob_response(body: bytes, status: int = 200, **headers: str) -> Response:
        return Response(body, status_code=status, media_type="application/json",
                        headers={"ETag": etag(body), **headers})

    async def read_body(request: Request) -> bytes | Response:
        declared = request.headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > max_bytes:
            return _error(413, f"blob is larger than {max_bytes} bytes")
        chunks: list[bytes] = []
        size = 0
        try:
            async with asyncio.timeout(body_timeout_s):
                async for chunk in request.stream():
                    chunks.append(chunk)
                    size += len(chunk)
                    if size > max_bytes:
                        return _error(413, f"blob is larger than {max_bytes} bytes")
        except TimeoutError:
            return _error(408, f"the body did not arrive within {body_timeout_s:g} s")
        body = b"".join(chunks)
        try:
            load_json(body, "body", max_bytes=max_bytes, max_depth=MAX_BLOB_DEPTH, error=PlanError)
        except PlanError as exc:
            return _error(400, str(exc))
        return body

    def authorised(request: Request) -> Response | None:
        kind = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
        if request.method in ("POST", "PUT") and kind != "application/json":
            return _error(415, f"a blob must be sent as Content-Type: application/json, got {kind!r:.60}")
        if write_token is None:
            origin = request.headers.get("origin")
            if origin is not None and origin not in origins:
                # a page on another site, in the operator's browser: without a token nothing else
                # tells it from the operator
                return _error(403, f"writes from origin {origin!r:.80} need a write token on this server")
            return None
        header = request.headers.get("authorization", "")
        if not header.startswith("Bearer "):
            return _error(401, "a write token is required (Authorization: Bearer <token>)")
        if not hmac.compare_digest(header[7:].encode(), write_token.encode()):
            return _error(403, "the write token is wrong")
        return None

    async def create(request: Request) -> Response:
        denied = authorised(request)
        if denied is not None:
            return denied
        body = await read_body(request)
        if isinstance(body, Response):
            return body
        try:
            blob_id = store.create(body, max_blobs=max_blobs, max_total_bytes=max_total_bytes)
        except StoreFull as exc:
            return _error(507, str(exc))
        location = f"{base}/api/jsonBlob/{blob_id}"
        log.info("blob %s created (%d bytes)", blob_id, len(body))
        ids = {"X-jsonblob": blob_id, "X-jsonblob-id": blob_id}
        return blob_response(body, 201, Location=location, **ids)

    async def blob(request: Request) -> Response:
        blob_id = request.path_params["blob_id"]
        if request.method in ("GET", "HEAD"):  # HEAD: the same headers, and it never writes
            stored = store.get(blob_id)
            if stored is None:
                return _error(404, f"no blob {blob_id}")
            tag = etag(stored)
            if tag in [t.strip() for t in request.headers.get("if-none-match", "").split(",")]:
                return Response(status_code=304, headers={"ETag": tag})
            return blob_response(stored)
        denied = authorised(request)
        if denied is not None:
            return denied
        if request.method == "DELETE":
            if not store.delete(blob_id):
                return _error(404, f"no blob {blob_id}")
            return Response(status_code=200)
        if request.method != "PUT":  # the route allows no other method; never write on one
            return _error(405, f"method {request.method} is not allowed here")
        body = await read_body(request)
        if isinstance(body, Response):
            return body
        try:
            updated = store.update(blob_id, body, max_total_bytes=max_total_bytes)
        except StoreFull as exc:
            return _error(507, str(exc))
        if not updated:
            return _error(404, f"no blob {blob_id}")
        return blob_response(body)

    async def health(request: Request) -> Response:
        try:
            store.get("health-check")
        except sqlite3.Error as exc:
            return JSONResponse({"status": "unavailable", "message": str(exc)}, status_code=503)
        return JSONResponse({"status": "ok"})

    routes = [
        Route("/api/jsonBlob", create, methods=["POST"]),
        Route("/api/jsonBlob/{blob_id}", blob, methods=["GET", "HEAD", "PUT", "DELETE"], name="blob"),
        Route("/health", health, methods=["GET", "HEAD"]),
    ]
    middleware = [Middleware(CORSMiddleware, allow_origins=origins,
                             allow_methods=["GET", "HEAD", "POST", "PUT", "DELETE"],
                             allow_headers=["Authorization", "Content-Type", "If-None-Match"],
                             expose_headers=["Location", "ETag", "X-jsonblob", "X-jsonblob-id"])]
    return Starlette(routes=routes, middleware=middleware)


def serve(host: str, port: int, db: str, *, base_url: str | None = None, **options: Any) -> None:
    """Run the server with uvicorn until interrupted (``options``: :func:`create_app`'s)."""
    import uvicorn

    store = BlobStore(db)
    try:
        app = create_app(store, base_url=base_url or f"http://{host}:{port}", **options)
        uvicorn.run(app, host=host, port=port, log_level="warning")
    finally:
        store.close()


@contextmanager
def running(db: str | Path = ":memory:", *, host: str = "127.0.0.1", port: int = 0,
            **options: Any) -> Iterator[str]:
    """Serve a blob store from a background thread; yield its base URL (``http://host:port``).

    Port 0 picks a free one. Used by ``gridcourier demo`` and the tests.
    """
    import uvicorn

    if port == 0:
        with socket.socket() as s:
            s.bind((host, 0))
            port = int(s.getsockname()[1])
    store = BlobStore(db)
    options.setdefault("base_url", f"http://{host}:{port}")
    config = uvicorn.Config(create_app(store, **options), host=host, port=port, log_level="warning",
                            lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="blob-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        if not server.started:
            raise ConfigError(f"blob server did not start on {host}:{port}")
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        store.close()


def _loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def cmd_blob_server(args: argparse.Namespace) -> int:
    """``gridcourier blob-server``: serve until Ctrl-C."""
    token = os.environ.get("GRIDCOURIER_BLOB_TOKEN") or None
    if args.token_file:
        token = read_secret(args.token_file, "token")
    if not 1 <= args.port <= 65535:
        raise ConfigError(f"--port must be 1-65535, got {args.port}")
    if args.max_bytes < 2:
        raise ConfigError(f"--max-bytes must be at least 2, got {args.max_bytes}")
    if token is None and not _loopback(args.host):
        raise ConfigError(f"without a write token the blob server listens on loopback only, not {args.host}: "
                          "give --token-file (or GRIDCOURIER_BLOB_TOKEN) to serve a network")
    try:
        with socket.create_server((args.host, args.port)):
            pass  # the address is free (uvicorn would exit 3 with its own log line)
    except OSError as exc:
        raise ConfigError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}") from exc
    if args.db != ":memory:":
        Path(args.db).parent.mkdir(parents=True, exist_ok=True)
    print(f"blob server on http://{args.host}:{args.port}/api/jsonBlob (db {args.db}"
          f"{', write token required' if token else ''})", flush=True)
    if args.base_url is not None and not args.base_url.startswith(("http://", "https://")):
        raise ConfigError(f"--base-url must start with http:// or https://, got {args.base_url!r:.80}")
    origins = [o.strip() for o in args.cors_origin.split(",") if o.strip()] \
        if args.cors_origin is not None else None
    for origin in origins or []:
        if origin != "*" and not origin.startswith(("http://", "https://")):
            raise ConfigError(f"--cors-origin takes *, or origins such as https://host, got {origin!r:.80}")
    for name in ("max_blobs", "max_total_bytes"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    serve(args.host, args.port, args.db, max_bytes=args.max_bytes, write_token=token, base_url=args.base_url,
          cors_origins=origins, max_blobs=args.max_blobs, max_total_bytes=args.max_total_bytes)
    return 0
