"""The blob server running for real (uvicorn on a loopback port) inside a test."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from gridcourier.hub.blob_server import running


@contextmanager
def blob_server(db: Path | str = ":memory:", **options: object) -> Iterator[str]:
    """Serve a blob store; yield the base URL (``http://127.0.0.1:PORT``)."""
    with running(db, **options) as url:
        yield url
