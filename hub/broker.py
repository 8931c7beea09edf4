"""An in-process MQTT broker (amqtt; the only module that imports it), for the demo and the tests.

Anonymous, loopback, no persistence: a broker for one laptop's demo, not for a fleet (use
mosquitto there). Retained messages and last wills work, which is all the contract needs.
"""

from __future__ import annotations

import contextlib
import logging
import socket
from collections.abc import AsyncIterator

from gridcourier.errors import ConfigError

log = logging.getLogger(__name__)


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def embedded_broker(host: str = "127.0.0.1", port: int = 0) -> AsyncIterator[str]:
    """Run an amqtt broker in this event loop; yield its ``mqtt://host:port`` URL."""
    from amqtt.broker import Broker

    port = port or _free_port(host)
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
    log.info("embedded MQTT broker on %s:%d", host, port)
    try:
        yield f"mqtt://{host}:{port}"
    finally:
        with contextlib.suppress(Exception):  # shutting down; nothing left to save
            await broker.shutdown()
