"""Polls a jsonblob-style URL for plans (the only module that imports httpx).

404, 5xx, timeouts and bodies that are not JSON all mean "no new plan"; the last good plan stays.
Redirects are followed (jsonblob.com answers http with a redirect to https). ``ETag`` and
``If-None-Match`` keep polls cheap against servers that support them.
"""

from __future__ import annotations

import asyncio
import logging
import random
from collections.abc import Awaitable, Callable
from typing import Any

import httpx

from gridcourier.errors import PlanError
from gridcourier.protocol import MAX_PLAN_BYTES, MAX_PLAN_DEPTH
from gridcourier.untrusted import load_json

log = logging.getLogger(__name__)

OnDocument = Callable[[Any], Awaitable[None]]


class BlobPoller:
    """GET ``url`` every ``interval_s`` (with backoff and jitter after failures) until cancelled."""

    def __init__(self, url: str, interval_s: float, on_document: OnDocument, *,
                 transport: httpx.AsyncBaseTransport | None = None, max_backoff_s: float = 60.0,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep) -> None:
        self.url = url
        self.interval_s = interval_s
        self.on_document = on_document
        self.transport = transport
        self.max_backoff_s = max_backoff_s
        self._sleep = sleep
        self._etag: str | None = None
        self._last_body: bytes | None = None

    async def poll_once(self, client: httpx.AsyncClient) -> bool:
        """One poll; True if it went well (whether or not the plan changed)."""
        headers = {"Accept": "application/json"}
        if self._etag:
            headers["If-None-Match"] = self._etag
        try:
            response = await client.get(self.url, headers=headers)
        except httpx.HTTPError as exc:
            log.info("poll of %s failed: %s", self.url, exc)
            return False
        if response.status_code == 304:
            return True
        if response.status_code != 200:
            log.info("poll of %s: HTTP %d, no new plan", self.url, response.status_code)
            return response.status_code == 404
        body = response.content
        if len(body) > MAX_PLAN_BYTES:
            log.info("poll of %s: %d bytes, more than a plan may have; no new plan", self.url, len(body))
            return False
        if body == self._last_body:
            return True
        try:  # bounded, and off the loop that runs the encoder-PID task
            document = await asyncio.to_thread(load_json, body, "blob", max_bytes=MAX_PLAN_BYTES,
                                               max_depth=MAX_PLAN_DEPTH)
        except PlanError as exc:
            log.info("poll of %s: %s; no new plan", self.url, exc)
            return False
        self._etag = response.headers.get("ETag")
        self._last_body = body
        await self.on_document(document)
        return True

    async def run(self) -> None:
        """Poll forever."""
        delay = self.interval_s
        async with httpx.AsyncClient(follow_redirects=True, timeout=5.0, transport=self.transport) as client:
            while True:
                ok = await self.poll_once(client)
                delay = self.interval_s if ok else min(self.max_backoff_s, delay * 2)
                # jitter, so a fleet of robots restarted together does not poll in lockstep
                await self._sleep(delay * random.uniform(0.9, 1.1))
