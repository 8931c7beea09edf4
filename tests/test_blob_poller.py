"""The jsonblob poller against a real HTTP server on loopback: bad answers mean "no new plan"."""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
import pytest
from http_fixture import Reply, Script, http_server
from robots import make_robot, run_until_arrived

from gridcourier.runtime.link.blob_poller import BlobPoller
from gridcourier.runtime.service import RobotService

PLAN = b'{"array": ["2"]}'


@pytest.mark.reliability
def test_poller_tolerates_errors_follows_redirects_and_uses_etags() -> None:
    script = Script([
        Reply(500, b"oops"),
        Reply(404, b'{"message": "not found"}'),
        Reply(200, b"<html>maintenance</html>", {"Content-Type": "text/html"}),
        Reply(200, PLAN, {"Content-Type": "application/json", "ETag": '"v1"'}),
        Reply(200, PLAN, {"Content-Type": "application/json", "ETag": '"v1"'}),
        Reply(200, b'{"array": ["2", "3"', {"Content-Type": "application/json"}),
    ], redirects={"/old/blob": "/api/jsonBlob/1"})
    got: list[Any] = []

    async def on_document(document: Any) -> None:
        got.append(document)

    async def go(base: str) -> list[bool]:
        poller = BlobPoller(f"{base}/old/blob", 1.0, on_document)
        async with httpx.AsyncClient(follow_redirects=True, timeout=5.0) as client:
            return [await poller.poll_once(client) for _ in range(6)]

    with http_server(script) as base:
        results = asyncio.run(go(base))
    assert got == [{"array": ["2"]}]  # the good plan, once; never the bad bodies
    assert results == [False, True, False, True, True, False]
    fifth_headers = script.requests[9][1]  # every poll is a redirect then the blob
    assert fifth_headers.get("If-None-Match") == '"v1"'
    assert all(path in ("/old/blob", "/api/jsonBlob/1") for path, _ in script.requests)


def test_service_drives_a_plan_fetched_from_the_blob_url() -> None:
    script = Script([Reply(200, b'{"array": ["2", "3"], "plan_id": "blob-1"}',
                           {"Content-Type": "application/json"})])

    async def go(base: str) -> RobotService:
        service, tasks = make_robot(seed=4, poll_interval_s=0.2, jsonblob_url=f"{base}/api/jsonBlob/1")
        await run_until_arrived([(service, tasks)])
        return service

    with http_server(script) as base:
        service = asyncio.run(go(base))
    names = [e["event"] for e in service.events]
    assert names.count("plan_accepted") == 1, names  # polled many times, accepted once
    assert "arrived" in names and service.cell == (1, 1)
