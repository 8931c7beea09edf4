"""Inputs at and just past every documented limit: the first is taken, the second gets a clear error."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx
import pytest

from gridcourier.errors import CourseError, PlanError
from gridcourier.grid import MAX_SIDE, Course
from gridcourier.hub.blob_server import BlobStore, create_app
from gridcourier.protocol import MAX_MESSAGE_BYTES, MAX_PLAN_BYTES, MAX_PLAN_MOVES, Command, Plan, load_plan
from gridcourier.rl.course import load_course

pytestmark = pytest.mark.reliability


def test_course_side_at_and_past_the_limit(tmp_path: Path) -> None:
    at = Course(rows=MAX_SIDE, cols=MAX_SIDE, source=(0, 0), destination=(MAX_SIDE - 1, MAX_SIDE - 1))
    path = tmp_path / "big.json"
    path.write_text(json.dumps(at.to_dict()))
    assert load_course(path).rows == MAX_SIDE
    path.write_text(json.dumps(at.to_dict() | {"cols": MAX_SIDE + 1}))
    with pytest.raises(CourseError, match=f"cols must be between 1 and {MAX_SIDE}, got {MAX_SIDE + 1}"):
        load_course(path)


def test_plan_moves_and_bytes_at_and_past_the_limit(tmp_path: Path) -> None:
    assert len(Plan.from_dict({"array": ["2", "0"] * (MAX_PLAN_MOVES // 2)}).directions) == MAX_PLAN_MOVES
    with pytest.raises(PlanError, match=f"the most is {MAX_PLAN_MOVES}"):
        Plan.from_dict({"array": ["2"] * (MAX_PLAN_MOVES + 1)})
    huge = tmp_path / "huge.json"
    huge.write_bytes(b'{"array": [], "algo": "' + b"x" * MAX_PLAN_BYTES + b'"}')
    with pytest.raises(PlanError, match=f"the most is {MAX_PLAN_BYTES}"):
        load_plan(huge)
    with pytest.raises(PlanError, match=f"the most is {MAX_PLAN_BYTES}"):
        Plan.from_json(b" " * (MAX_PLAN_BYTES + 1))


def test_command_at_and_past_the_message_limit() -> None:
    padded = json.dumps({"command": "estop"}).ljust(MAX_MESSAGE_BYTES)
    assert Command.from_json(padded).command == "estop"
    with pytest.raises(PlanError, match=f"the most is {MAX_MESSAGE_BYTES}"):
        Command.from_json(padded + " ")


def test_blob_body_at_and_past_max_bytes() -> None:
    limit = 1000

    async def go() -> list[int]:
        app = create_app(BlobStore(":memory:"), max_bytes=limit)
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://b") as http:
            body = b'{"a": "' + b"x" * (limit - 9) + b'"}'
            assert len(body) == limit
            ok = await http.post("/api/jsonBlob", content=body)
            too_big = await http.post("/api/jsonBlob", content=body[:-2] + b'x"}')
            return [ok.status_code, too_big.status_code]

    assert asyncio.run(go()) == [201, 413]
