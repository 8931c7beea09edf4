"""A VDA 5050 master control for tests: sends orders and instant actions on a real broker, and keeps
every message the vehicle publishes, each one validated against the official 2.1 schema of its topic
(``tests/fixtures/vda5050``, unchanged, under its MIT licence)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator, Callable
from functools import cache
from pathlib import Path
from typing import Any

import aiomqtt
import jsonschema

from gridcourier.grid import Cell, Course
from gridcourier.places import MapFrame

SCHEMAS = Path(__file__).resolve().parent / "fixtures" / "vda5050"


@cache
def validator(topic: str) -> jsonschema.protocols.Validator:
    """The official 2.1 schema of ``topic``'s messages."""
    schema = json.loads((SCHEMAS / f"{topic}.schema").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def schema_problems(topic: str, message: Any) -> list[str]:
    """What makes ``message`` break the official schema of ``topic`` (empty: it validates)."""
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
            for e in validator(topic).iter_errors(message)]


def node_at(course: Course, cell: Cell, seq: int, *, released: bool = True, node_id: str | None = None,
            **position: Any) -> dict[str, Any]:
    """An order node at the centre of ``cell`` of ``course``'s map."""
    frame = course.frame or MapFrame(cell_m=0.30)
    x, y = frame.centre_of(cell, course.rows)
    return {"nodeId": node_id or f"n{cell[0]}-{cell[1]}", "sequenceId": seq, "released": released,
            "nodePosition": {"x": round(x, 6), "y": round(y, 6), "mapId": course.name, **position},
            "actions": []}


def order_of(course: Course, cells: list[Cell], *, released: int, order_id: str = "order-1",
             update: int = 0, first_seq: int = 0, serial: str = "R1", manufacturer: str = "ACME",
             header_id: int = 0) -> dict[str, Any]:
    """An order (or update) through ``cells``: the first ``released`` nodes released, the rest horizon."""
    nodes, edges = [], []
    for k, cell in enumerate(cells):
        seq = first_seq + 2 * k
        nodes.append(node_at(course, cell, seq, released=k < released))
        if k:
            edges.append({"edgeId": f"e{seq - 1}", "sequenceId": seq - 1, "released": k < released,
                          "startNodeId": nodes[k - 1]["nodeId"], "endNodeId": nodes[k]["nodeId"],
                          "actions": []})
    return {"headerId": header_id, "timestamp": "2026-12-17T10:00:00.00Z", "version": "2.1.0",
            "manufacturer": manufacturer, "serialNumber": serial, "orderId": order_id,
            "orderUpdateId": update, "nodes": nodes, "edges": edges}


def instant(*kinds: str, serial: str = "R1", manufacturer: str = "ACME") -> dict[str, Any]:
    """An instantActions message of one action of each kind."""
    return {"headerId": 0, "timestamp": "2026-12-17T10:00:00.00Z", "version": "2.1.0",
            "manufacturer": manufacturer, "serialNumber": serial,
            "actions": [{"actionId": f"{kind}-{i}", "actionType": kind, "blockingType": "NONE"}
                        for i, kind in enumerate(kinds)]}


class Master:
    """Our own observer and master on the broker: every message the vehicle sends is kept and validated."""

    def __init__(self, client: aiomqtt.Client, prefix: str) -> None:
        self.client = client
        self.prefix = prefix
        self.messages: dict[str, list[dict[str, Any]]] = {}
        self.retained: dict[str, bool] = {}
        self.invalid: list[str] = []
        self.changed = asyncio.Event()

    async def send(self, name: str, message: dict[str, Any] | bytes, *, retain: bool = False) -> None:
        payload = message if isinstance(message, bytes) else json.dumps(message).encode()
        await self.client.publish(f"{self.prefix}/{name}", payload, qos=1, retain=retain)

    def states(self) -> list[dict[str, Any]]:
        return self.messages.get("state", [])

    @property
    def state(self) -> dict[str, Any]:
        return self.states()[-1] if self.states() else {}

    async def until(self, check: Callable[[dict[str, Any]], object], what: str,
                    timeout_s: float = 20) -> dict[str, Any]:
        """The newest state once ``check`` holds for it, waiting for it."""
        return await self.until_message("state", check, what, timeout_s)

    async def until_message(self, topic: str, check: Callable[[dict[str, Any]], object], what: str,
                            timeout_s: float = 20) -> dict[str, Any]:
        """The newest message on ``topic`` once ``check`` holds for it, waiting for it."""
        async def wait() -> dict[str, Any]:
            while True:
                latest = self.messages.get(topic, [])
                if latest and check(latest[-1]):
                    return latest[-1]
                self.changed.clear()
                await self.changed.wait()
        try:
            return await asyncio.wait_for(wait(), timeout_s)
        except TimeoutError:
            last = self.messages.get(topic, [None])[-1]
            raise AssertionError(f"no {topic} message with {what} in {timeout_s} s; the last: "
                                 f"{last}") from None

    async def _listen(self) -> None:
        async for msg in self.client.messages:
            name = str(msg.topic).rsplit("/", 1)[-1]
            if name in ("order", "instantActions"):  # the master's own (some of them broken on purpose)
                continue
            assert isinstance(msg.payload, bytes)
            message = json.loads(msg.payload)
            for problem in schema_problems(name, message):
                self.invalid.append(f"{name}: {problem}")
            self.messages.setdefault(name, []).append(message)
            self.retained[name] = bool(msg.retain)
            self.changed.set()


@contextlib.asynccontextmanager
async def master(port: int, manufacturer: str = "ACME", serial: str = "R1") -> AsyncIterator[Master]:
    """A :class:`Master` on the broker at ``port``, subscribed to every topic of the vehicle."""
    prefix = f"uagv/v2/{manufacturer}/{serial}"
    async with aiomqtt.Client("127.0.0.1", port) as client:
        await client.subscribe(f"{prefix}/+", qos=1)
        m = Master(client, prefix)
        task = asyncio.create_task(m._listen())
        try:
            yield m
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        assert not m.invalid, m.invalid[:5]
