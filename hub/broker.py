"""An in-process MQTT broker (amqtt; the only module that imports it), for the demo and the tests.

Anonymous, loopback, no persistence: a broker for one laptop's demo, not for a fleet (use
mosquitto there). Retained messages and last wills work, which is all the contract needs.

amqtt has no packet-size limit, so clients reach it through a small front that reads each
packet's fixed header and closes the connection of a client that announces one larger than
``max_packet_bytes`` (as mosquitto's ``max_packet_size`` does), before any of it reaches a robot::

    client --> front (public port: checks each packet's length) --> amqtt (a private port)
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import AsyncIterator

from gridcourier.errors import ConfigError
from gridcourier.protocol import MAX_PLAN_BYTES

log = logging.getLogger(__name__)


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


#: The largest packet the broker takes by default: a robot's largest plan or job and its header
#: (the shipped mosquitto snippet's ``max_packet_size``).
MAX_PACKET_BYTES = MAX_PLAN_BYTES + 4096


class PacketTooLarge(ConnectionError):
    """A client announced a packet over the limit."""


async def _packet_lengths(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, limit: int) -> None:
    """Copy MQTT packets from ``reader`` to ``writer``; PacketTooLarge for one over ``limit`` bytes.

    A packet is a type byte, its remaining length (1-4 bytes, 7 bits each, low first) and that
    many bytes: the length is known before the body is read, so a large body is never taken in.
    """
    while True:
        first = await reader.read(1)
        if not first:
            return
        header = bytearray(first)
        length, shift = 0, 0
        for _ in range(4):
            byte = (await reader.readexactly(1))[0]
            header.append(byte)
            length |= (byte & 0x7F) << shift
            shift += 7
            if not byte & 0x80:
                break
        else:
            raise PacketTooLarge("a remaining length of more than 4 bytes")
        if len(header) + length > limit:
            raise PacketTooLarge(f"a packet of {len(header) + length} bytes (the most is {limit})")
        writer.write(bytes(header))
        while length:
            chunk = await reader.read(min(length, 65536))
            if not chunk:
                return
            writer.write(chunk)
            length -= len(chunk)
            await writer.drain()
        await writer.drain()


async def _copy(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    while chunk := await reader.read(65536):
        writer.write(chunk)
        await writer.drain()


@contextlib.asynccontextmanager
async def _front(host: str, port: int, inner: int, limit: int) -> AsyncIterator[None]:
    """Serve ``host:port``, passing each connection to the broker at ``inner`` within ``limit``."""
    connections: set[asyncio.Task[None]] = set()

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(host, inner)
        except OSError:
            writer.close()
            return
        ups = asyncio.create_task(_packet_lengths(reader, up_writer, limit))
        downs = asyncio.create_task(_copy(up_reader, writer))
        both = {ups, downs}
        connections.update(both)
        try:
            await asyncio.wait(both, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in both:
                task.cancel()
            await asyncio.gather(*both, return_exceptions=True)
            connections.difference_update(both)
            for w in (writer, up_writer):
                w.close()
        if not ups.cancelled() and isinstance(ups.exception(), PacketTooLarge):
            log.warning("embedded broker: closed a client's connection: %s", ups.exception())

    server = await asyncio.start_server(handle, host, port)
    try:
        yield
    finally:
        server.close()
        for task in list(connections):
            task.cancel()
        await asyncio.gather(*connections, return_exceptions=True)


@contextlib.asynccontextmanager
async def embedded_broker(host: str = "127.0.0.1", port: int = 0, *,
                          max_packet_bytes: int = MAX_PACKET_BYTES) -> AsyncIterator[str]:
    """Run an amqtt broker in this event loop, behind the packet-size front; yield its
    ``mqtt://host:port`` URL."""
    from amqtt.broker import Broker

    public = port or _free_port(host)
    port = _free_port(host)
    # amqtt logs every packet at INFO; the demo's screen is the console's.
    for name in ("amqtt", "transitions"):
        logging.getLogger(name).setLevel(logging.WARNING)
    broker = Broker({
        "listeners": {"default": {"type": "tcp", "bind": f"{host}:{port}"}},
        "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
    })
    try:
        await broker.start()
    except Exception as exc:  # amqtt raises its own BrokerError or an OSError
        raise ConfigError(f"embedded MQTT broker could not listen on {host}:{port}: {exc}") from exc
    log.info("embedded MQTT broker on %s:%d", host, public)
    try:
        async with contextlib.AsyncExitStack() as stack:
            try:
                await stack.enter_async_context(_front(host, public, port, max_packet_bytes))
            except OSError as exc:
                raise ConfigError(f"embedded MQTT broker could not listen on {host}:{public}: {exc}") from exc
            yield f"mqtt://{host}:{public}"
    finally:
        with contextlib.suppress(Exception):  # shutting down; nothing left to save
            await broker.shutdown()
