"""The blob server running for real (uvicorn on a loopback port) inside a test."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import uvicorn

from gridcourier.blob_server import BlobStore, create_app


@contextmanager
def blob_server(db: Path | str = ":memory:", **options: object) -> Iterator[str]:
    """Serve a blob store; yield the base URL (``http://127.0.0.1:PORT``)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    store = BlobStore(db)
    config = uvicorn.Config(create_app(store, **options), host="127.0.0.1", port=port,  # type: ignore[arg-type]
                            log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        store.close()
