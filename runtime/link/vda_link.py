"""The VDA 5050 link: one MQTT connection for ``uagv/v2/<manufacturer>/<serial>/...``, beside ours.

::

    connect (last will: connection CONNECTIONBROKEN, QoS 1, retained)
      --> subscribe order, instantActions --> connection ONLINE (retained) --> factsheet, state
      --> receive: each message to the vehicle (it never waits on one); transmit: the outbox
    a clean exit --> connection OFFLINE (retained), then disconnect

The standard's QoS: 1 for ``connection``, 0 for the rest. While the broker is away the outbox
keeps nothing (the state is sent whole again once connected); the vehicle keeps its order and
drives its base (section 6.2). Reconnects with capped backoff and jitter
(:func:`gridcourier.mqtt.keep_connected`); the robot's own topics and its e-stop ride on their
own connections (:mod:`gridcourier.runtime.link.mqtt_link`), whatever this one does.
"""

from __future__ import annotations

import asyncio
import logging
import ssl
from collections import deque
from typing import Any

from gridcourier.mqtt import (
    Backoff,
    MqttError,
    connection,
    failover_window,
    keep_connected,
    last_will,
    publish,
    serve_both,
    subscribe,
)
from gridcourier.mqtt_url import Brokers
from gridcourier.protocol.vda5050 import vda_topic
from gridcourier.runtime.link.vda5050 import VdaVehicle

log = logging.getLogger(__name__)

#: Messages waiting to go out at most (the newest are kept).
MAX_OUTBOX = 200


class VdaLink:
    """Keeps ``vehicle`` connected to its broker; ``run()`` until cancelled."""

    def __init__(self, url: str, vehicle: VdaVehicle, *, client_id: str,
                 tls_context: ssl.SSLContext | None = None, backoff: Backoff | None = None,
                 password: str | None = None) -> None:
        self.address = Brokers.parse(url)
        if password is not None:
            self.address = self.address.with_password(password)
        self.vehicle = vehicle
        self.client_id = client_id
        self.tls_context = tls_context or self.address.tls_context()
        self.backoff = backoff or Backoff(initial_s=0.5, max_s=30.0)
        self.connected = False
        """Whether the connection is up, order and instantActions subscribed."""
        self._outbox: deque[tuple[str, str, int, bool]] = deque(maxlen=MAX_OUTBOX)
        self._wake = asyncio.Event()
        vehicle.publish = self.publish

    def topic(self, name: str) -> str:
        """The full topic of ``name`` for this vehicle."""
        return vda_topic(self.vehicle.manufacturer, self.vehicle.serial, name)

    def publish(self, name: str, payload: str, qos: int, retain: bool) -> None:
        """Queue a message (dropped while the broker is away: the next state says it all again)."""
        if not self.connected:
            return
        self._outbox.append((name, payload, qos, retain))
        self._wake.set()

    async def run(self) -> None:
        """Connect, serve and reconnect with backoff, until cancelled; OFFLINE on a clean exit."""

        def lost(exc: Exception, wait_s: float) -> None:
            self.connected = False
            log.warning("VDA 5050 link to %s lost: %s; retrying in %.1fs", self.address, exc, wait_s)

        await keep_connected(self._session, backoff=self.backoff, on_lost=lost,
                             failover_s=failover_window(self.address))

    async def _session(self) -> None:
        will = last_will(self.topic("connection"), self.vehicle.connection("CONNECTIONBROKEN").encode())
        async with connection(self.address, self.tls_context, logger=log, will=will, keepalive=10,
                              identifier=self.client_id) as client:
            await subscribe(client, self.topic("order"), qos=1)
            await subscribe(client, self.topic("instantActions"), qos=1)
            await publish(client, self.topic("connection"), self.vehicle.connection("ONLINE"), qos=1,
                          retain=True)
            self.connected = True
            log.info("VDA 5050 connected to %s as %s/%s", self.address, self.vehicle.manufacturer,
                     self.vehicle.serial)
            self.vehicle.on_connected()
            try:
                await serve_both(self._receive(client), self._transmit(client),
                                 goodbye=lambda: self._say_offline(client))
            finally:
                self.connected = False
                self._outbox.clear()

    async def _receive(self, client: Any) -> None:
        mine = {self.topic("order"): "order", self.topic("instantActions"): "instantActions"}
        async for msg in client.messages:
            name = mine.get(str(msg.topic))
            if name is None:
                continue
            payload = msg.payload if isinstance(msg.payload, bytes) else str(msg.payload).encode()
            self.vehicle.on_message(name, payload, bool(msg.retain))

    async def _transmit(self, client: Any) -> None:
        while True:
            while self._outbox:
                name, payload, qos, retain = self._outbox[0]
                await publish(client, self.topic(name), payload.encode(), qos=qos, retain=retain)
                self._outbox.popleft()
            self._wake.clear()
            await self._wake.wait()

    async def _say_offline(self, client: Any) -> None:
        """``connection`` OFFLINE (retained) before a clean disconnect; 2 s at most."""
        try:
            await asyncio.wait_for(asyncio.shield(client.publish(
                self.topic("connection"), self.vehicle.connection("OFFLINE"), qos=1, retain=True)), 2.0)
        except (MqttError, TimeoutError, OSError, asyncio.CancelledError) as exc:
            log.info("could not announce VDA 5050 OFFLINE: %r", exc)
