"""The robot's MQTT link (the runtime's only aiomqtt user): plans and commands in, the rest out.

Connects with a last will of ``offline`` on the retained availability topic, announces
``online`` and the Home Assistant discovery configs (:mod:`gridcourier.runtime.link.discovery`),
subscribes to ``plan``, ``job`` and ``release``, takes ``cmd`` on a second connection of its own,
and reconnects each with capped exponential backoff and jitter (:func:`gridcourier.mqtt.keep_connected`).
Messages to send wait in an outbox while the broker is away: events (QoS 1) are kept, up to a
bound, and delivered once it is back; telemetry is dropped (only the newest matters).
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import ssl
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

import aiomqtt

from gridcourier.errors import ConfigError
from gridcourier.fileio import atomic_write_text
from gridcourier.mqtt import (
    Backoff,
    connection,
    failover_window,
    keep_connected,
    publish,
    serve_both,
    subscribe,
)
from gridcourier.mqtt import client as mqtt_client
from gridcourier.mqtt_url import BrokerAddress, Brokers
from gridcourier.protocol import topic
from gridcourier.runtime.link.discovery import discovery_messages, removal_messages
from gridcourier.untrusted import read_bounded

log = logging.getLogger(__name__)

#: A main session shorter than this (seconds) counts towards suspecting a duplicate client id.
SHORT_SESSION_S = 5.0
#: Short sessions in a row after which a second runtime with this robot id is reported.
DUPLICATE_AFTER = 3
#: After a failover to another broker (node), the retained plan and job are asked for again this
#: long after connecting, and again this much later (seconds).
REFRESH_AFTER_S = (5.0, 10.0)


@dataclass(frozen=True)
class Outgoing:
    """A message waiting to be published."""

    name: str
    payload: str
    qos: int = 0
    retain: bool = False


#: ``(topic name, payload, retained)``: retained is the broker's flag (a message kept from before
#: this connection, handed out again at every reconnect).
Handler = Callable[[str, bytes, bool], Awaitable[None]]

#: Random hex digits in a client id: another broker login cannot guess it and take the session over.
CLIENT_ID_HEX = 24


def client_id_for(robot_id: str, state_file: str | None) -> str:
    """The robot's MQTT client id: ``gridcourier-<robot_id>-<random hex>``, kept beside the state
    file (``<state_file>.client-id``) so it stays the same across restarts.

    A fixed, public id let any login on the broker take the robot's command session over (the
    broker hands a client id to its newest holder) again and again, and the e-stops sent meanwhile
    were lost. Without a state file a new random id is made for each run.
    """
    prefix = f"gridcourier-{robot_id}-"
    path = Path(state_file + ".client-id") if state_file else None
    if path is not None:
        try:  # through the bounded reader: a FIFO or a huge file there is no id, never a hang
            kept = read_bounded(path, "client id", 256, ConfigError).decode("ascii").strip()
        except (ConfigError, UnicodeDecodeError):
            kept = ""
        tail = kept[len(prefix):]
        if kept.startswith(prefix) and len(tail) == CLIENT_ID_HEX and set(tail) <= set("0123456789abcdef"):
            return kept
    made = prefix + secrets.token_hex(CLIENT_ID_HEX // 2)
    if path is not None:
        try:
            atomic_write_text(path, made + "\n", private=True)
        except OSError as exc:
            log.warning("cannot keep the MQTT client id in %s (%s): a new one is made each run", path, exc)
    return made


class MqttLink:
    """Keeps one robot connected to its broker; ``run()`` until cancelled.

    Two connections, each reconnecting on its own::

        main      last will, online, discovery, plan / job / release in, telemetry / state / events out
        commands  ``cmd`` in, nothing else

    A broker keeps one queue of messages per connection, so on a single connection an e-stop
    sent after megabytes of plans would reach the robot after them. On its own connection it
    never waits behind a plan.

    ``on_message(name, payload)`` gets each message of the robot's ``plan`` and ``cmd`` topics;
    :meth:`publish` is the sink for what the robot reports (the service's ``publish``).
    """

    def __init__(self, url: str, robot_id: str, on_message: Handler, *,
                 tls_context: ssl.SSLContext | None = None, backoff: Backoff | None = None,
                 max_kept: int = 1000, previous_id: str | None = None, password: str | None = None,
                 client_id: str | None = None,
                 on_commands: Callable[[bool], None] | None = None,
                 on_connected: Callable[[], None] | None = None) -> None:
        """``client_id``: the main connection's (``-cmd`` is added for the commands'), by default
        :func:`client_id_for` without a state file; ``on_commands(up)`` hears each change of the
        commands' connection (the service stops a robot that cannot be e-stopped)."""
        self.address = Brokers.parse(url)
        if password is not None:  # from a file of its own (a systemd credential), not the URL
            self.address = self.address.with_password(password)
        self.robot_id = robot_id
        self.on_message = on_message
        self.tls_context = tls_context or self.address.tls_context()
        self.backoff = backoff or Backoff(initial_s=0.5, max_s=30.0)
        self._kept: deque[Outgoing] = deque(maxlen=max_kept)
        self._wake = asyncio.Event()
        self.connected = False
        """Whether the main connection is up."""
        self.subscribed = asyncio.Event()
        """Set while both connections have the robot's topics subscribed."""
        self._up = {"main": False, "commands": False}
        self.failures = 0
        """Connections lost or refused so far (either of the two)."""
        self.client_id = client_id or client_id_for(robot_id, None)
        """The main connection's MQTT client id (``-cmd`` added for the commands'): unguessable, and
        kept across restarts, so a second runtime with this robot id is noticed."""
        self.on_commands = on_commands or (lambda up: None)
        self.on_connected = on_connected or (lambda: None)
        """Told each time the main connection is up again (the service sends its state anew: the
        broker it is on now may not have it retained, a cluster's other node or a restarted one)."""
        self.duplicate_suspected = False
        self._last_broker: BrokerAddress | None = None
        """The broker of the last main session (a new one elsewhere: a failover)."""
        self.refreshes = 0
        """Times the retained plan and job were asked for again after a failover."""
        """Set once the main connection was closed soon after opening, again and again: the mark
        of another client with the same id (the broker hands the session to the newest)."""
        self._short_sessions = 0
        self._up_since: float | None = None
        self.previous_id = previous_id
        """The robot id this robot had before (its state file says so): its retained topics are
        cleared once connected, so the old name leaves the dashboards."""
        self.said_offline = False
        """Whether ``offline`` went out at the end: on the main connection as the link was stopped,
        else on one of its own (:meth:`goodbye`)."""

    def send(self, message: Outgoing) -> None:
        """Queue ``message``; QoS 0 messages are dropped while the broker is away."""
        if message.qos == 0 and not self.connected:
            return
        self._kept.append(message)
        self._wake.set()

    def publish(self, name: str, payload: str, qos: int, retain: bool) -> None:
        """Queue ``payload`` for the robot's topic ``name`` (the service's publish sink)."""
        self.send(Outgoing(name, payload, qos, retain))

    async def run(self) -> None:
        """Connect both, serve, and reconnect each with backoff and jitter, until cancelled."""

        def lost(which: str) -> Callable[[Exception, float], None]:
            def report(exc: Exception, wait_s: float) -> None:
                if which == "main":
                    self.connected = False
                    self._note_session_end(exc)
                self._mark(which, False)
                self.failures += 1
                log.warning("MQTT %s link to %s lost: %s; retrying in %.1fs", which, self.address, exc,
                            wait_s)
            return report

        async with asyncio.TaskGroup() as tg:
            tg.create_task(keep_connected(self._session, backoff=self.backoff, on_lost=lost("main"),
                                          failover_s=failover_window(self.address)))
            tg.create_task(keep_connected(self._command_session, backoff=self.backoff,
                                          on_lost=lost("commands"), failover_s=failover_window(self.address)))

    def _mark(self, which: str, up: bool) -> None:
        self._up[which] = up
        if all(self._up.values()):
            self.subscribed.set()
        else:
            self.subscribed.clear()

    async def _session(self) -> None:
        will = aiomqtt.Will(topic(self.robot_id, "availability"), b"offline", qos=1, retain=True)
        async with connection(self.address, self.tls_context, logger=log, will=will, keepalive=10,
                              identifier=self.client_id) as client:
            await self._serve(client)

    def _note_session_end(self, why: Exception) -> None:
        """Count main sessions the broker closed within ``SHORT_SESSION_S`` of opening; report a
        likely second runtime with this robot id once ``DUPLICATE_AFTER`` come in a row. One that
        this side gave up on (a broker that stopped answering: a cluster electing new leaders
        after a node died) says nothing of that and is not counted."""
        up, self._up_since = self._up_since, None
        if up is None or "timed out" in str(why):  # aiomqtt's words for an answer that never came
            return
        if time.monotonic() - up >= SHORT_SESSION_S:
            self._short_sessions = 0
            return
        self._short_sessions += 1
        if self._short_sessions >= DUPLICATE_AFTER and not self.duplicate_suspected:
            self.duplicate_suspected = True
            log.error("another client seems to use MQTT client id %s (robot id %s): the broker closed "
                      "this connection %d times in a row within %.0f s of opening it. Two runtimes "
                      "with one robot id would fight over its plans; give each robot its own id",
                      self.client_id, self.robot_id, self._short_sessions, SHORT_SESSION_S)

    async def _command_session(self) -> None:
        async with connection(self.address, self.tls_context, logger=log, keepalive=10,
                              identifier=f"{self.client_id}-cmd") as client:
            await subscribe(client, topic(self.robot_id, "cmd"), qos=1)
            self._mark("commands", True)
            self.on_commands(True)
            try:
                await self._receive(client, {topic(self.robot_id, "cmd"): "cmd"})
            finally:
                self._mark("commands", False)
                self.on_commands(False)

    async def _serve(self, client: aiomqtt.Client) -> None:
        """Announce, subscribe, then receive and transmit until the connection fails."""
        self.connected = True
        self._up_since = time.monotonic()
        log.info("MQTT connected to %s as %s (client id %s)", self.address, self.robot_id, self.client_id)
        # subscribed before it says online: a plan sent once it is online reaches it live, never as
        # a retained one (which a robot without a state file refuses)
        await subscribe(client, topic(self.robot_id, "plan"), qos=1)
        await subscribe(client, topic(self.robot_id, "job"), qos=1)
        await subscribe(client, topic(self.robot_id, "release"), qos=1)
        await publish(client, topic(self.robot_id, "availability"), b"online", qos=1, retain=True)
        for config_topic, payload in discovery_messages(self.robot_id):
            await publish(client, config_topic, payload.encode(), qos=1, retain=True)
        if self.previous_id is not None:
            for old_topic, empty in removal_messages(self.previous_id):
                await publish(client, old_topic, empty.encode(), qos=1, retain=True)
            log.info("robot id changed from %s to %s: the old id's retained topics are cleared",
                     self.previous_id, self.robot_id)
            self.previous_id = None
        self._mark("main", True)
        self.on_connected()
        mine = {topic(self.robot_id, "plan"): "plan", topic(self.robot_id, "job"): "job",
                topic(self.robot_id, "release"): "release"}
        try:
            # a clean exit says offline on this connection, before it closes (the last will only
            # fires on an unclean one), so a dashboard hears it in order after the last report
            failed_over = self._last_broker is not None and self._last_broker != self.address.current
            self._last_broker = self.address.current
            receive = self._receive_refreshing(client, mine) if failed_over else self._receive(client, mine)
            await serve_both(receive, self._transmit(client),
                             goodbye=lambda: self._say_offline(client))
        finally:
            self.connected = False
            self._mark("main", False)

    async def _receive_refreshing(self, client: aiomqtt.Client, mine: dict[str, str]) -> None:
        """:meth:`_receive`, asking again for the retained plan and job :data:`REFRESH_AFTER_S`
        after connecting to another node than last time: a cluster node that has just taken over
        from a dead one can miss, at the first subscription, a retained message another node
        acknowledged moments before; asking again catches it where the cluster kept it (on NATS,
        2 of 12 such plans were not kept at all: ``bench/bench_failover.py``). A plan or job taken
        already is known again by its id, as after any reconnect."""
        refresh = asyncio.create_task(self._refresh(client))
        try:
            await self._receive(client, mine)
        finally:
            refresh.cancel()
            await asyncio.gather(refresh, return_exceptions=True)

    async def _refresh(self, client: aiomqtt.Client) -> None:
        for after_s in REFRESH_AFTER_S:
            await asyncio.sleep(after_s)
            try:
                for name in ("plan", "job"):
                    await subscribe(client, topic(self.robot_id, name), qos=1)
            except aiomqtt.MqttError as exc:  # the session's own loop hears of a dead connection
                log.debug("could not ask again for the retained plan and job: %s", exc)
                return
            self.refreshes += 1

    async def _receive(self, client: aiomqtt.Client, mine: dict[str, str]) -> None:
        async for msg in client.messages:
            # only this robot's own topics: some brokers (amqtt 0.12) also hand a new session the
            # retained messages of topics it never subscribed to, such as other robots' plans
            name = mine.get(str(msg.topic))
            if name is None:
                log.debug("ignored a message on %s", msg.topic)
                continue
            payload = msg.payload if isinstance(msg.payload, bytes) else str(msg.payload).encode()
            await self.on_message(name, payload, bool(msg.retain))

    async def _transmit(self, client: aiomqtt.Client) -> None:
        while True:
            while self._kept:
                item = self._kept[0]
                # a cancel that lands as the PUBACK arrives is lost inside aiomqtt; publish() raises it
                await publish(client, topic(self.robot_id, item.name), item.payload.encode(),
                              qos=item.qos, retain=item.retain)
                self._kept.popleft()
            self._wake.clear()
            await self._wake.wait()

    async def _say_offline(self, client: aiomqtt.Client) -> None:
        """Publish the retained ``offline`` on ``client`` and wait for the broker's ack (2 s at most)."""
        try:
            await asyncio.wait_for(asyncio.shield(client.publish(
                topic(self.robot_id, "availability"), b"offline", qos=1, retain=True)), 2.0)
        except (aiomqtt.MqttError, TimeoutError, OSError, asyncio.CancelledError) as exc:
            log.info("could not announce offline on the main connection: %r", exc)
            return
        self.said_offline = True

    async def goodbye(self) -> None:
        """Publish ``offline`` on a clean exit, unless the main connection already did (best effort,
        on a connection of its own: the main one was down when the robot stopped)."""
        if self.said_offline:
            return
        try:
            # the plain client, not connection(): this runs while the service's own cancel is
            # being handled, and connection() would take that cancel for a new one
            async with asyncio.timeout(2.0), mqtt_client(self.address.current, self.tls_context,
                                                         logger=log) as client:
                await self._say_offline(client)
        except (aiomqtt.MqttError, TimeoutError, OSError) as exc:
            log.info("could not announce offline: %s", exc)
